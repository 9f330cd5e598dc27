"""robolethe.ros.dds: ROS 2's names and types on DDS, CDR byte for byte as rosbags writes it,
type hashes in the user data, and real DDS between two processes on the loopback interface."""

from __future__ import annotations

import os
import random
import re
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

pytest.importorskip("cyclonedds")

from robolethe.extras import MissingExtraError  # noqa: E402
from robolethe.io.types import ros2_typestore  # noqa: E402
from robolethe.ros import dds  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STORE = ros2_typestore()
T = STORE.types


# ------------------------------------------------------------------------------ names


@pytest.mark.parametrize(("ros", "wire"), [
    ("/camera/image_raw", "rt/camera/image_raw"),
    ("/tf", "rt/tf"),
    ("/robot_1/joint_states", "rt/robot_1/joint_states"),
])
def test_topic_names_round_trip(ros: str, wire: str) -> None:
    assert dds.dds_topic(ros) == wire
    assert dds.ros_topic(wire) == ros


def test_topic_names_edges() -> None:
    assert dds.dds_topic("chatter") == "rt/chatter"  # relative: the root namespace
    for bad in ("", "/", "/a/", "/a//b"):
        with pytest.raises(ValueError, match="not a ROS 2 topic name"):
            dds.dds_topic(bad)
    for not_ros in ("ros_discovery_info", "rq/add_two_intsRequest", "rr/add_two_intsReply",
                    "rt/", "rtx/a", "DCPSPublication", "camera/image_raw"):
        assert dds.ros_topic(not_ros) is None, not_ros


def test_type_names_round_trip_for_every_jazzy_type() -> None:
    assert dds.dds_type("sensor_msgs/msg/Image") == "sensor_msgs::msg::dds_::Image_"
    assert dds.dds_type("sensor_msgs/Image") == "sensor_msgs::msg::dds_::Image_"  # ROS 1
    for msgtype in STORE.fielddefs:
        assert dds.ros_type(dds.dds_type(msgtype)) == msgtype
    assert dds.ros_type("example_interfaces::srv::dds_::AddTwoInts_Request_") == \
        "example_interfaces/srv/AddTwoInts_Request"
    for not_ros in ("rmw_dds_common::msg::ParticipantEntitiesInfo", "HelloWorld",
                    "a::msg::dds_::", "a::msg::dds_::B", "::msg::dds_::B_", "a::b::c::dds_::D_"):
        assert dds.ros_type(not_ros) is None, not_ros
    with pytest.raises(ValueError, match="not a ROS message type"):
        dds.dds_type("Image")


def test_idl_classes_carry_the_dds_type_names_nested_too() -> None:
    image = dds.idl_class("sensor_msgs/msg/Image")
    assert image.__idl_typename__ == "sensor_msgs::msg::dds_::Image_"
    assert image is dds.idl_class("sensor_msgs/msg/Image")  # cached
    header = image.__annotations__["header"]
    assert header.__idl_typename__ == "std_msgs::msg::dds_::Header_"
    assert header.__annotations__["stamp"].__idl_typename__ == \
        "builtin_interfaces::msg::dds_::Time_"
    assert header is dds.idl_class("std_msgs/msg/Header")
    empty = dds.idl_class("std_msgs/msg/Empty")
    assert list(empty.__annotations__) == [dds.EMPTY_FIELD]
    # another typestore gets classes of its own
    assert dds.idl_class("sensor_msgs/msg/Image", get_typestore(Stores.ROS2_JAZZY)) is not image


def test_every_jazzy_type_builds_with_its_xtypes_information() -> None:
    for msgtype in STORE.fielddefs:
        cls = dds.idl_class(msgtype)
        cls.__idl__.fill_type_data()  # what creating a Topic does
        assert cls.__idl_typename__ == dds.dds_type(msgtype)
    with pytest.raises(ValueError, match="no definition"):
        dds.idl_class("my_pkg/msg/Unknown")


# ------------------------------------------------------------------------------ CDR


def _header(i: int = 3, frame: str = "camera_optical") -> Any:
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=1_700_000_000 + i, nanosec=123_456_789),
        frame_id=frame)


def _vec(x: float, y: float, z: float) -> Any:
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _quat(x: float, y: float, z: float, w: float) -> Any:
    return T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def _pose(k: float) -> Any:
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=1.5 * k, y=-2.25, z=0.125),
        orientation=_quat(0.0, 0.0, 0.38268343, 0.92387953))


def _covariance(n: int, k: float) -> np.ndarray:
    return np.arange(n, dtype=np.float64) * k - 3.0


def _image() -> Any:
    rng = np.random.default_rng(7)
    return T["sensor_msgs/msg/Image"](
        header=_header(), height=5, width=7, encoding="rgb8", is_bigendian=0, step=21,
        data=rng.integers(0, 256, 5 * 21, dtype=np.uint8))


def _compressed() -> Any:
    return T["sensor_msgs/msg/CompressedImage"](
        header=_header(), format="jpeg",
        data=np.frombuffer(b"\xff\xd8\xff\xe0 not really a jpeg \xff\xd9", dtype=np.uint8))


def _camera_info() -> Any:
    return T["sensor_msgs/msg/CameraInfo"](
        header=_header(), height=480, width=640, distortion_model="plumb_bob",
        d=np.array([-0.28, 0.07, 0.0002, -0.0001, 0.0]),
        k=np.array([525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0]),
        r=np.eye(3).ravel(), p=np.arange(12, dtype=np.float64) / 7.0,
        binning_x=2, binning_y=1,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=10, y_offset=20, height=100,
                                                   width=200, do_rectify=True))


def _joint_state() -> Any:
    return T["sensor_msgs/msg/JointState"](
        header=_header(), name=["shoulder_pan", "shoulder_lift", "elbow", "wrist_1"],
        position=np.array([0.1, -1.2, 2.3, 1e-9]), velocity=np.array([0.0, 0.5, -0.5, 3.0]),
        effort=np.array([], dtype=np.float64))


def _imu() -> Any:
    return T["sensor_msgs/msg/Imu"](
        header=_header(frame="imu_link"), orientation=_quat(0.1, 0.2, 0.3, 0.9),
        orientation_covariance=_covariance(9, 0.01), angular_velocity=_vec(0.01, -0.02, 0.03),
        angular_velocity_covariance=_covariance(9, 0.001),
        linear_acceleration=_vec(0.0, 0.0, 9.81),
        linear_acceleration_covariance=_covariance(9, 0.1))


def _laser_scan() -> Any:
    return T["sensor_msgs/msg/LaserScan"](
        header=_header(frame="laser"), angle_min=-2.35, angle_max=2.35, angle_increment=0.0065,
        time_increment=1e-5, scan_time=0.025, range_min=0.05, range_max=30.0,
        ranges=np.linspace(0.5, 12.0, 17, dtype=np.float32),
        intensities=np.linspace(100, 200, 17, dtype=np.float32))


def _point_cloud() -> Any:
    field = T["sensor_msgs/msg/PointField"]
    fields = [field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
    points = np.arange(3 * 6, dtype=np.float32).tobytes()
    return T["sensor_msgs/msg/PointCloud2"](
        header=_header(frame="velodyne"), height=1, width=6, fields=fields, is_bigendian=False,
        point_step=12, row_step=72, data=np.frombuffer(points, dtype=np.uint8), is_dense=True)


def _pose_stamped() -> Any:
    return T["geometry_msgs/msg/PoseStamped"](header=_header(frame="map"), pose=_pose(1.0))


def _pose_cov() -> Any:
    return T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=_header(frame="map"),
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(2.0),
                                                       covariance=_covariance(36, 0.5)))


def _odometry() -> Any:
    return T["nav_msgs/msg/Odometry"](
        header=_header(frame="odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(3.0),
                                                       covariance=_covariance(36, 0.25)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=_vec(0.5, 0.0, 0.0),
                                               angular=_vec(0.0, 0.0, 0.1)),
            covariance=_covariance(36, 0.125)))


def _tf() -> Any:
    stamped = T["geometry_msgs/msg/TransformStamped"]
    transform = T["geometry_msgs/msg/Transform"]
    return T["tf2_msgs/msg/TFMessage"](transforms=[
        stamped(header=_header(i, "odom" if i else "map"), child_frame_id=child,
                transform=transform(translation=_vec(i, -i, 0.5),
                                    rotation=_quat(0.0, 0.0, 0.1 * i, 1.0)))
        for i, child in enumerate(("odom", "base_link", "camera_link"))])


def _string() -> Any:
    return T["std_msgs/msg/String"](data="héllo wörld, ünïcode ✓")


def _diagnostics() -> Any:
    status = T["diagnostic_msgs/msg/DiagnosticStatus"]
    kv = T["diagnostic_msgs/msg/KeyValue"]
    return T["diagnostic_msgs/msg/DiagnosticArray"](header=_header(), status=[
        status(level=0, name="camera: driver", message="ok", hardware_id="cam0",
               values=[kv(key="fps", value="30.0"), kv(key="dropped", value="0")]),
        status(level=2, name="lidar", message="no data", hardware_id="", values=[]),
        status(level=3, name="imu", message="stale", hardware_id="imu0",
               values=[kv(key="", value="")])])


CASES: list[tuple[str, Callable[[], Any]]] = [
    ("sensor_msgs/msg/Image", _image),
    ("sensor_msgs/msg/CompressedImage", _compressed),
    ("sensor_msgs/msg/CameraInfo", _camera_info),
    ("sensor_msgs/msg/JointState", _joint_state),
    ("sensor_msgs/msg/Imu", _imu),
    ("sensor_msgs/msg/LaserScan", _laser_scan),
    ("sensor_msgs/msg/PointCloud2", _point_cloud),
    ("geometry_msgs/msg/PoseStamped", _pose_stamped),
    ("geometry_msgs/msg/PoseWithCovarianceStamped", _pose_cov),
    ("nav_msgs/msg/Odometry", _odometry),
    ("tf2_msgs/msg/TFMessage", _tf),
    ("std_msgs/msg/String", _string),
    ("diagnostic_msgs/msg/DiagnosticArray", _diagnostics),
]


def _assert_same(a: Any, b: Any, path: str = "") -> None:
    """Two rosbags messages equal field by field (numpy arrays by value and dtype)."""
    if hasattr(a, "__dataclass_fields__"):
        assert type(a) is type(b), path
        for name in a.__dataclass_fields__:
            _assert_same(getattr(a, name), getattr(b, name), f"{path}.{name}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype, path
        np.testing.assert_array_equal(a, b, err_msg=path)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{path}[{i}]")
    else:
        assert a == b and type(a) is type(b), f"{path}: {a!r} != {b!r}"


def _check_byte_identity(msgtype: str, message: Any, store: Any) -> None:
    expected = bytes(store.serialize_cdr(message, msgtype, little_endian=True))
    sample = dds.to_sample(message, msgtype, store)
    assert type(sample) is dds.idl_class(msgtype, store)
    assert dds.to_cdr(sample) == expected
    # and back: the bytes as a sample, the sample as the message rosbags reads
    again = dds.from_cdr(msgtype, expected, store)
    assert dds.to_cdr(again) == expected
    _assert_same(dds.to_message(again), store.deserialize_cdr(expected, msgtype))
    # as it comes off the wire: padded to a multiple of 4
    padded = expected + b"\0" * (-len(expected) % 4)
    assert dds.to_cdr(dds.from_cdr(msgtype, padded, store)) == expected
    _assert_same(store.deserialize_cdr(padded, msgtype), store.deserialize_cdr(expected, msgtype))


@pytest.mark.parametrize(("msgtype", "build"), CASES, ids=[c[0] for c in CASES])
def test_cdr_is_byte_identical_to_rosbags(msgtype: str, build: Callable[[], Any]) -> None:
    _check_byte_identity(msgtype, build(), STORE)


CUSTOM = {
    "my_pkg/msg/Nothing": "",
    "my_pkg/msg/Kinds": textwrap.dedent("""\
        byte OK=0
        byte b
        char c
        bool flag
        int8 i8
        uint16 u16
        int64 from
        float32 f32
        byte[] bytes_seq
        byte[4] bytes_fixed
        char[3] chars
        bool[] flags
        bool[2] flags_fixed
        int8[3] i8_fixed
        uint8[5] u8_fixed
        uint64[<=4] bounded
        string<=8 short
        string<=4[<=3] shorts
        string[2] pair
        my_pkg/Nothing nothing
        my_pkg/Nothing[] nothings
        builtin_interfaces/Time[2] times
        """),
}


def _custom_store() -> Any:
    store = get_typestore(Stores.ROS2_JAZZY)
    for name, text in CUSTOM.items():
        store.register(get_types_from_msg(text, name))
    return store


def test_user_registered_types_every_field_kind() -> None:
    store = _custom_store()
    t = store.types
    nothing = t["my_pkg/msg/Nothing"]()
    time_cls = t["builtin_interfaces/msg/Time"]
    message = t["my_pkg/msg/Kinds"](
        b=-3, c=65, flag=True, i8=-128, u16=65535, from_=-(2**40), f32=1.5,
        bytes_seq=np.array([-1, 0, 127, -128], dtype=np.int8),
        bytes_fixed=np.array([1, -2, 3, -4], dtype=np.int8),
        chars=np.array([65, 66, 67], dtype=np.uint8), flags=np.array([True, False, True]),
        flags_fixed=np.array([False, True]), i8_fixed=np.array([-1, 2, -3], dtype=np.int8),
        u8_fixed=np.array([0, 1, 254, 255, 7], dtype=np.uint8),
        bounded=np.array([2**64 - 1, 0, 5], dtype=np.uint64), short="8 chars!",
        shorts=["ab", "cdef"], pair=["", "x"], nothing=nothing, nothings=[nothing, nothing],
        times=[time_cls(sec=-1, nanosec=999_999_999), time_cls(sec=2, nanosec=0)])
    _check_byte_identity("my_pkg/msg/Kinds", message, store)
    _check_byte_identity("my_pkg/msg/Nothing", nothing, store)

    cls = dds.idl_class("my_pkg/msg/Kinds", store)
    hints = {k: repr(v) for k, v in cls.__annotations__.items()}
    assert "from_" in hints  # a Python keyword, named as rosbags names it
    assert "bounded_str[8]" in hints["short"]
    assert "sequence[bounded_str[4], 3]" in hints["shorts"]
    assert "sequence[" in hints["bounded"] and ", 4]" in hints["bounded"]
    assert dds.idl_class("my_pkg/msg/Nothing", store).__idl_typename__ == \
        "my_pkg::msg::dds_::Nothing_"
    assert list(dds.idl_class("my_pkg/msg/Nothing", store).__annotations__) == [dds.EMPTY_FIELD]


def test_to_message_and_to_sample_refuse_strangers() -> None:
    with pytest.raises(TypeError, match="not a rosbags message"):
        dds.to_sample(object())
    with pytest.raises(TypeError, match="idl_class"):
        dds.to_message(object())


# ------------------------------------------------------------------------------ hashes, QoS


def test_type_hash_and_user_data() -> None:
    # std_msgs/msg/String's hash in Iron and Jazzy, as other DDS-level ROS 2 tools quote it
    assert dds.type_hash("std_msgs/msg/String") == \
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    for msgtype, _ in CASES:
        digest = dds.type_hash(msgtype)
        assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", digest), msgtype
        assert dds.user_data(msgtype) == f"typehash={digest};".encode()
    assert dds.type_hash("sensor_msgs/msg/Image") != \
        dds.type_hash("sensor_msgs/msg/CompressedImage")
    store = _custom_store()
    assert dds.type_hash("my_pkg/msg/Kinds", store).startswith("RIHS01_")
    with pytest.raises(ValueError, match="no definition"):
        dds.type_hash("my_pkg/msg/Kinds")


def test_qos_profiles() -> None:
    from cyclonedds.qos import Policy

    reader = dds.reader_qos(msgtype="sensor_msgs/msg/Image")
    assert reader[Policy.Reliability] == Policy.Reliability.BestEffort
    assert reader[Policy.Durability] == Policy.Durability.Volatile
    assert reader[Policy.History] == Policy.History.KeepLast(100)
    assert reader[Policy.Userdata] == Policy.Userdata(dds.user_data("sensor_msgs/msg/Image"))
    assert reader[Policy.DataRepresentation] == Policy.DataRepresentation(
        use_cdrv0_representation=True)
    assert dds.reader_qos()[Policy.Userdata] is None
    assert isinstance(dds.reader_qos(reliable=True)[Policy.Reliability],
                      Policy.Reliability.Reliable)

    writer = dds.writer_qos(msgtype="std_msgs/msg/String")
    assert isinstance(writer[Policy.Reliability], Policy.Reliability.Reliable)
    assert writer[Policy.Durability] == Policy.Durability.Volatile
    assert writer[Policy.History] == Policy.History.KeepLast(10)
    assert writer[Policy.WriterDataLifecycle] == Policy.WriterDataLifecycle(autodispose=False)
    assert writer[Policy.Userdata] == Policy.Userdata(dds.user_data("std_msgs/msg/String"))
    latched = dds.writer_qos(transient_local=True, depth=1, msgtype="tf2_msgs/msg/TFMessage")
    assert latched[Policy.Durability] == Policy.Durability.TransientLocal
    assert latched[Policy.DurabilityService].history == Policy.History.KeepLast(1)
    assert dds.writer_qos(reliable=False)[Policy.Reliability] == Policy.Reliability.BestEffort
    with pytest.raises(ValueError, match="depth"):
        dds.reader_qos(depth=0)


def test_loopback_config() -> None:
    root = ET.fromstring(dds.loopback_config())
    domain = root.find("Domain")
    assert domain is not None and domain.get("Id") == "any"
    assert root.findtext("Domain/General/AllowMulticast") == "false"
    iface = root.find("Domain/General/Interfaces/NetworkInterface")
    assert iface is not None and iface.get("address") == "127.0.0.1"
    assert root.findtext("Domain/Discovery/ParticipantIndex") == "auto"
    assert int(root.findtext("Domain/Discovery/MaxAutoParticipantIndex") or 0) >= 10
    peer = root.find("Domain/Discovery/Peers/Peer")
    assert peer is not None and peer.get("address") == "127.0.0.1"
    seven = ET.fromstring(dds.loopback_config(7)).find("Domain")
    assert seven is not None and seven.get("Id") == "7"


def test_domain_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    assert dds.domain_id() == 0
    monkeypatch.setenv("ROS_DOMAIN_ID", " 42 ")
    assert dds.domain_id() == 42
    monkeypatch.setenv("ROS_DOMAIN_ID", "")
    assert dds.domain_id() == 0
    monkeypatch.setenv("ROS_DOMAIN_ID", "robot")
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID"):
        dds.domain_id()


def test_without_the_binding(monkeypatch: pytest.MonkeyPatch) -> None:
    import robolethe.extras

    monkeypatch.setattr(robolethe.extras, "is_installed", lambda extra: extra != "ros")
    monkeypatch.setattr(dds, "_MODULES", {})  # as if nothing had been imported yet
    with pytest.raises(MissingExtraError, match=r"robolethe\[ros\]"):
        dds.idl_class("std_msgs/msg/String", get_typestore(Stores.ROS2_JAZZY))
    with pytest.raises(MissingExtraError):
        dds.reader_qos()
    # the names need no binding
    assert dds.dds_topic("/a") == "rt/a"
    # and the module imports without it
    code = ("import sys; sys.modules['cyclonedds'] = None; import robolethe.ros, "
            "robolethe.ros.dds as d; print(d.dds_type('std_msgs/msg/String'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "std_msgs::msg::dds_::String_"


# ------------------------------------------------------------------------------ two processes

FRAMES = 20
WARMUP = "warmup"

#: Both processes build the frames with this code: frame i is a 6×8 rgb8 image.
FRAME_CODE = textwrap.dedent("""\
    import numpy as np
    from robolethe.io.types import ros2_typestore

    def frame(i, frame_id=None):
        t = ros2_typestore().types
        stamp = t["builtin_interfaces/msg/Time"](sec=1_700_000_000 + i, nanosec=1000 * i)
        data = ((np.arange(6 * 8 * 3) * (i + 1)) % 256).astype(np.uint8)
        return t["sensor_msgs/msg/Image"](
            header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id or f"camera_{i}"),
            height=6, width=8, encoding="rgb8", is_bigendian=0, step=24, data=data)
    """)

#: The "robot": publishes FRAMES frames on /camera/image_raw, reliable, ROS 2's default
#: publisher QoS. A reliable volatile reader delivers a writer's samples only from the
#: first one it sees after matching on (DDS's start-up race: `ros2 topic echo` misses a
#: talker's first messages the same way), so the publisher sends warm-up frames until the
#: test has seen one on each of its readers and says go.
PUBLISHER = FRAME_CODE + textwrap.dedent("""\
    import select, sys, time
    from cyclonedds.util import duration
    from robolethe.ros import dds

    IMAGE = "sensor_msgs/msg/Image"
    dp = dds.participant()  # on ROS_DOMAIN_ID
    writer = dds.open_writer(dp, "/camera/image_raw", IMAGE, reliable=True)
    deadline = time.monotonic() + 15
    while not select.select([sys.stdin], [], [], 0.05)[0]:
        if time.monotonic() > deadline:
            sys.exit("no go")
        if writer.get_matched_subscriptions():
            writer.write(dds.to_sample(frame(0, "WARMUP")))
    if sys.stdin.readline().strip() != "go":
        sys.exit("no go")
    for i in range(FRAMES):
        writer.write(dds.to_sample(frame(i)))
        time.sleep(0.002)
    if not writer.wait_for_acks(duration(seconds=10)):
        sys.exit("not acknowledged")
    print("published", flush=True)
    sys.stdin.read()  # stay in the graph until the test is done
    """).replace("FRAMES", str(FRAMES)).replace("WARMUP", WARMUP)


def test_two_processes_on_loopback(monkeypatch: pytest.MonkeyPatch) -> None:
    from cyclonedds.qos import Policy

    image = "sensor_msgs/msg/Image"
    domain = random.randint(100, 200)
    uri = dds.loopback_config()
    monkeypatch.setenv("CYCLONEDDS_URI", uri)  # read when this process joins the domain
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    scope: dict[str, Any] = {}
    exec(FRAME_CODE, scope)  # noqa: S102 - the test's own code
    expected = [scope["frame"](i) for i in range(FRAMES)]

    dp = dds.participant()
    reliable = dds.open_reader(dp, "/camera/image_raw", image, reliable=True)
    best_effort = dds.open_reader(dp, "/camera/image_raw", image)  # matches a reliable writer
    env = {**os.environ, "CYCLONEDDS_URI": uri, "ROS_DOMAIN_ID": str(domain),
           "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.Popen([sys.executable, "-c", PUBLISHER], env=env, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    got: list[Any] = []
    raw: list[Any] = []

    def receive() -> tuple[int, int]:
        """Take what both readers have; the warm-up frames seen on each."""
        samples = reliable.take(N=64)
        got.extend(s for s in samples if s.header.frame_id != WARMUP)
        messages = [STORE.deserialize_cdr(d, image) for d, _ in dds.take_cdr(best_effort)]
        raw.extend(m for m in messages if m.header.frame_id != WARMUP)
        return (sum(s.header.frame_id == WARMUP for s in samples),
                sum(m.header.frame_id == WARMUP for m in messages))

    try:
        assert proc.stdin is not None and proc.stdout is not None
        deadline = time.monotonic() + 15
        seen = [0, 0]
        while not all(seen):
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "no warm-up frame came across"
            seen = [a + b for a, b in zip(seen, receive(), strict=True)]
            time.sleep(0.01)
        assert not got and not raw
        proc.stdin.write("go\n")
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == "published", proc.communicate()[1]
        deadline = time.monotonic() + 5
        while len(got) < FRAMES and time.monotonic() < deadline:
            receive()
            time.sleep(0.01)
        time.sleep(0.1)
        receive()

        # reliable: every frame, in order, equal field by field and byte for byte
        assert len(got) == FRAMES, f"received {len(got)} of {FRAMES} on the reliable reader"
        for sample, message in zip(got, expected, strict=True):
            _assert_same(dds.to_message(sample), message)
            assert dds.to_cdr(sample) == bytes(STORE.serialize_cdr(message, image))
        # best effort, taken as raw CDR that rosbags reads directly (on loopback nothing
        # is lost, but best effort promises nothing: what came is right and came once)
        assert raw, "the best-effort reader received nothing"
        indices = [m.header.stamp.sec - 1_700_000_000 for m in raw]
        assert len(set(indices)) == len(indices)
        for i, message in zip(indices, raw, strict=True):
            _assert_same(message, expected[i])

        # the writer's type hash came across in its user data, its names ROS 2's
        (handle,) = reliable.get_matched_publications()
        remote = reliable.get_matched_publication_data(handle)
        assert remote.qos[Policy.Userdata].data == dds.user_data(image)
        assert remote.topic_name == "rt/camera/image_raw"
        assert remote.type_name == "sensor_msgs::msg::dds_::Image_"
        # and discovery lists the topic with its ROS type
        assert ("/camera/image_raw", image) in dds.discover(dp, 0.5)
    finally:
        out, err = proc.communicate(input="", timeout=20)
    assert proc.returncode == 0, err
