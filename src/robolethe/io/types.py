"""The ROS message types robolethe reads and writes, and the typestores that define them.

ROS 2 output uses the standard definitions of ROS 2 Jazzy (the current LTS), so the schemas
embedded in an exported MCAP are the ``ros2msg`` texts every ROS 2 tool and Foxglove expect.
ROS 1 output uses ROS Noetic's definitions. rosbags ships neither store with ``vision_msgs``;
both get the ROS 2 vision_msgs 4.x definitions (Humble, Jazzy) registered from their ``.msg``
text below, so detections are read from bags that lack their definition and written back.
"""

from __future__ import annotations

from functools import cache

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
IMU = "sensor_msgs/msg/Imu"
NAV_SAT_FIX = "sensor_msgs/msg/NavSatFix"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
DETECTION2D_ARRAY = "vision_msgs/msg/Detection2DArray"
DETECTION3D_ARRAY = "vision_msgs/msg/Detection3DArray"
STRING = "std_msgs/msg/String"

#: std_msgs scalar types (one field ``data``) and the snapshot kind of their value.
STD_SCALARS: dict[str, str] = {
    "std_msgs/msg/Bool": "bool",
    **{f"std_msgs/msg/{t}": "int" for t in ("Byte", "Char", "Int8", "Int16", "Int32", "Int64",
                                           "UInt8", "UInt16", "UInt32", "UInt64")},
    "std_msgs/msg/Float32": "float",
    "std_msgs/msg/Float64": "float",
    STRING: "str",
}

#: Message types ingest and filter understand (TF: the tree, and the map's frame pairs).
SUPPORTED = (IMAGE, COMPRESSED_IMAGE, CAMERA_INFO, JOINT_STATE, LASER_SCAN, POINT_CLOUD2, IMU,
             NAV_SAT_FIX, POSE_STAMPED, POSE_COV_STAMPED, ODOMETRY, TF_MESSAGE,
             DIAGNOSTIC_ARRAY, DETECTION2D_ARRAY, DETECTION3D_ARRAY, *STD_SCALARS)

#: ROS 1 Noetic ships tf2_msgs outside the core store rosbags carries; its definition is this.
_TF_MESSAGE_ROS1 = "geometry_msgs/TransformStamped[] transforms\n"

#: vision_msgs 4.x (ROS 2 Humble and Jazzy), field for field as its ``.msg`` files say.
VISION_MSGS: dict[str, str] = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": ("vision_msgs/Pose2D center\nfloat64 size_x\n"
                                      "float64 size_y\n"),
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": ("vision_msgs/ObjectHypothesis hypothesis\n"
                                                 "geometry_msgs/PoseWithCovariance pose\n"),
    "vision_msgs/msg/Detection2D": ("std_msgs/Header header\n"
                                    "vision_msgs/ObjectHypothesisWithPose[] results\n"
                                    "vision_msgs/BoundingBox2D bbox\nstring id\n"),
    "vision_msgs/msg/Detection3D": ("std_msgs/Header header\n"
                                    "vision_msgs/ObjectHypothesisWithPose[] results\n"
                                    "vision_msgs/BoundingBox3D bbox\nstring id\n"),
    DETECTION2D_ARRAY: "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
    DETECTION3D_ARRAY: "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n",
}


def normalize_type(msgtype: str) -> str:
    """``sensor_msgs/Image`` (ROS 1 spelling) → ``sensor_msgs/msg/Image``."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return msgtype


def register_vision_msgs(store: Typestore) -> Typestore:
    """Add the vision_msgs definitions a store lacks (returns the store)."""
    missing = {name: text for name, text in VISION_MSGS.items() if name not in store.types}
    if missing:
        types = {}
        for name, text in missing.items():
            types.update(get_types_from_msg(text, name))
        store.register(types)
    return store


@cache
def ros2_typestore() -> Typestore:
    """The ROS 2 (Jazzy) typestore used to write bags and to read bags lacking definitions,
    with vision_msgs added."""
    return register_vision_msgs(get_typestore(Stores.ROS2_JAZZY))


@cache
def ros1_typestore() -> Typestore:
    """The ROS 1 (Noetic) typestore, with ``tf2_msgs/msg/TFMessage`` and vision_msgs added."""
    store = get_typestore(Stores.ROS1_NOETIC)
    if TF_MESSAGE not in store.types:
        store.register(get_types_from_msg(_TF_MESSAGE_ROS1, TF_MESSAGE))
    return register_vision_msgs(store)
