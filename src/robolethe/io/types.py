"""The ROS message types robolethe reads and writes, and the typestores that define them.

ROS 2 output uses the standard definitions of ROS 2 Jazzy (the current LTS), so the schemas
embedded in an exported MCAP are the ``ros2msg`` texts every ROS 2 tool and Foxglove expect.
ROS 1 output uses ROS Noetic's definitions.
"""

from __future__ import annotations

from functools import cache

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"

#: Message types ingest and filter understand (TF only through a frame pair of the map).
SUPPORTED = (IMAGE, COMPRESSED_IMAGE, JOINT_STATE, POSE_STAMPED, POSE_COV_STAMPED, ODOMETRY)

#: ROS 1 Noetic ships tf2_msgs outside the core store rosbags carries; its definition is this.
_TF_MESSAGE_ROS1 = "geometry_msgs/TransformStamped[] transforms\n"


def normalize_type(msgtype: str) -> str:
    """``sensor_msgs/Image`` (ROS 1 spelling) → ``sensor_msgs/msg/Image``."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return msgtype


@cache
def ros2_typestore() -> Typestore:
    """The ROS 2 (Jazzy) typestore used to write bags and to read bags lacking definitions."""
    return get_typestore(Stores.ROS2_JAZZY)


@cache
def ros1_typestore() -> Typestore:
    """The ROS 1 (Noetic) typestore, with ``tf2_msgs/msg/TFMessage`` added."""
    store = get_typestore(Stores.ROS1_NOETIC)
    if TF_MESSAGE not in store.types:
        store.register(get_types_from_msg(_TF_MESSAGE_ROS1, TF_MESSAGE))
    return store
