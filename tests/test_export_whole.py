"""Exports that Foxglove and ``ros2 bag`` accept whole (issue 32, item 2).

A multi-topic recording of every stream type robolethe reads (Image with its CameraInfo,
Odometry, JointState, the TF tree map → odom → base_link with static base_link → laser and
→ camera, LaserScan with invalid beams, PointCloud2 of changing size, Imu, NavSatFix,
vision_msgs detections, DiagnosticArray, std_msgs scalars) goes in through ingest (policy
none: everything kept) and out through export, as MCAP and as a ROS 1 bag. The export is read
back with rosbags and with the ``mcap`` + ``mcap-ros2-support`` readers and compared with the
input message by message, field by field: topics, types, log times, header stamps, frames,
sequence numbers.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robolethe import open_ltm
from robolethe.io import BagReader, BagWriter, export, ingest
from robolethe.io import convert as C
from robolethe.io import types as T
from robolethe.io.sensors import header as make_header

T0 = 1_765_000_000_000_000_000  # epoch times, as real recordings have
STEPS = 20
PERIOD = 100_000_000  # 10 Hz
LATENCY = 3_000_000   # log time = stamp + 3 ms (+ 1 µs per step)

TOPICS = {
    "/cam/image_raw": T.IMAGE, "/cam/camera_info": T.CAMERA_INFO, "/odom": T.ODOMETRY,
    "/joint_states": T.JOINT_STATE, "/tf": T.TF_MESSAGE, "/tf_static": T.TF_MESSAGE,
    "/scan": T.LASER_SCAN, "/points": T.POINT_CLOUD2, "/imu/data": T.IMU,
    "/gps/fix": T.NAV_SAT_FIX, "/detections": T.DETECTION2D_ARRAY,
    "/detections3d": T.DETECTION3D_ARRAY, "/diagnostics": T.DIAGNOSTIC_ARRAY,
    "/battery": "std_msgs/msg/Float64", "/mode": "std_msgs/msg/String",
    "/estop": "std_msgs/msg/Bool",
}


def _vec(s: Any, x: float, y: float, z: float) -> Any:
    return s.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _quat_yaw(s: Any, yaw: float) -> Any:
    return s.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                   w=math.cos(yaw / 2))


def _transform(s: Any, stamp: int, parent: str, child: str, xyz: tuple[float, float, float],
               yaw: float, seq: int) -> Any:
    return s.types["geometry_msgs/msg/TransformStamped"](
        header=make_header(s, stamp, parent, seq), child_frame_id=child,
        transform=s.types["geometry_msgs/msg/Transform"](translation=_vec(s, *xyz),
                                                         rotation=_quat_yaw(s, yaw)))


def _camera_info(s: Any, head: Any, fx: float) -> Any:
    names = s.types[T.CAMERA_INFO].__dataclass_fields__
    mats = {"d": np.array([0.1, -0.05, 0.001, 0.0, 0.002]),
            "k": np.array([fx, 0, 10, 0, fx, 8, 0, 0, 1], np.float64),
            "r": np.eye(3).reshape(-1), "p": np.array([fx, 0, 10, 0, 0, fx, 8, 0, 0, 0, 1, 0.0])}
    kw = {(k if k in names else k.upper()): v for k, v in mats.items()}
    return s.types[T.CAMERA_INFO](
        header=head, height=16, width=20, distortion_model="plumb_bob", **kw, binning_x=0,
        binning_y=0, roi=s.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def _cloud(s: Any, head: Any, n: int, rng: np.random.Generator) -> Any:
    pf = s.types["sensor_msgs/msg/PointField"]
    fields = [pf(name="x", offset=0, datatype=7, count=1), pf(name="y", offset=4, datatype=7,
                                                              count=1),
              pf(name="z", offset=8, datatype=7, count=1),
              pf(name="intensity", offset=12, datatype=7, count=1)]
    pts = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    pts["x"] = rng.uniform(-8, 8, n)
    pts["y"] = rng.uniform(-8, 8, n)
    pts["z"] = rng.uniform(-1, 3, n)
    pts["intensity"] = rng.uniform(0, 100, n)
    data = pts.view(np.uint8).reshape(-1)
    return s.types[T.POINT_CLOUD2](header=head, height=1, width=n, fields=fields,
                                   is_bigendian=False, point_step=16, row_step=16 * n,
                                   data=data, is_dense=True)


def _hyp(s: Any, cls: str, score: float, x: float) -> Any:
    types = s.types
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=x, y=0.5, z=2.0), orientation=_quat_yaw(s, 0.3))
    return types["vision_msgs/msg/ObjectHypothesisWithPose"](
        hypothesis=types["vision_msgs/msg/ObjectHypothesis"](class_id=cls, score=score),
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                            covariance=np.arange(36.0)))


def _detections(s: Any, head: Any, i: int, three: bool, seq: int) -> Any:
    types = s.types
    dets = []
    for k, (cls, other) in enumerate((("cup", "mug"), ("person", "chair"))):
        results = [_hyp(s, cls, 0.9 - 0.01 * i, 0.1 * i), _hyp(s, other, 0.2, -1.0)]
        dhead = make_header(s, (head.stamp.sec * 10**9 + head.stamp.nanosec), "cam_optical",
                            seq)
        if three:
            bbox = types["vision_msgs/msg/BoundingBox3D"](
                center=types["geometry_msgs/msg/Pose"](
                    position=types["geometry_msgs/msg/Point"](x=1.0 + k, y=0.1 * i, z=0.5),
                    orientation=_quat_yaw(s, 0.1 * k)), size=_vec(s, 0.3, 0.2, 0.1 * (k + 1)))
            dets.append(types["vision_msgs/msg/Detection3D"](header=dhead, results=results,
                                                             bbox=bbox, id=f"obj{k}"))
        else:
            bbox = types["vision_msgs/msg/BoundingBox2D"](
                center=types["vision_msgs/msg/Pose2D"](
                    position=types["vision_msgs/msg/Point2D"](x=5.0 + i, y=6.0 + k),
                    theta=0.0), size_x=3.0, size_y=4.5)
            dets.append(types["vision_msgs/msg/Detection2D"](header=dhead, results=results,
                                                             bbox=bbox, id=f"obj{k}"))
    msgtype = T.DETECTION3D_ARRAY if three else T.DETECTION2D_ARRAY
    return types[msgtype](header=head, detections=dets[: 1 + i % 2])


def _diagnostics(s: Any, head: Any, i: int) -> Any:
    types = s.types
    status = [types["diagnostic_msgs/msg/DiagnosticStatus"](
        level=(i // 7) % 3, name="battery", message="ok" if i < 7 else "low",
        hardware_id="bms0", values=[types["diagnostic_msgs/msg/KeyValue"](
            key="voltage", value=f"{24.0 - 0.1 * i:.1f}")]),
        types["diagnostic_msgs/msg/DiagnosticStatus"](
            level=0, name="motors", message="ok", hardware_id="", values=[])]
    return types[T.DIAGNOSTIC_ARRAY](header=head, status=status)


def make_multi_bag(path: Path) -> dict[str, list[tuple[int, int]]]:
    """The recording above; returns per topic its (log time, sequence) as written (MCAP
    sequences 1000, 1002, …; ROS 1 header.seq 500, 501, …)."""
    rng = np.random.default_rng(32)
    written: dict[str, list[tuple[int, int]]] = {t: [] for t in TOPICS}
    with BagWriter(path) as w:
        s = w.typestore
        conns = {t: w.add_topic(t, m, latching=t == "/tf_static") for t, m in TOPICS.items()}

        def put(topic: str, log: int, msg: Any, i: int) -> None:
            seq = 1000 + 2 * i
            w.write_msg(conns[topic], log, msg, sequence=seq)
            written[topic].append((log, seq))

        def head(stamp: int, frame: str, i: int) -> Any:
            return make_header(s, stamp, frame, 500 + i)

        static = [_transform(s, T0, "base_link", "laser", (0.2, 0.0, 0.3), 0.0, 500),
                  _transform(s, T0, "base_link", "cam_optical", (0.1, 0.0, 1.2), -1.57, 500)]
        put("/tf_static", T0 + LATENCY, s.types[T.TF_MESSAGE](transforms=static), 0)
        for i in range(STEPS):
            stamp = T0 + PERIOD * (i + 1)
            log = stamp + LATENCY + 1000 * i
            img = rng.integers(0, 256, (16, 20, 3), dtype=np.uint8)
            image = C.image_msg(s, stamp, "cam_optical", img)
            image.header = head(stamp, "cam_optical", i)  # a camera driver's one header
            put("/cam/image_raw", log, image, i)
            w_msg = _camera_info(s, head(stamp, "cam_optical", i), 500.0 if i < 10 else 520.0)
            put("/cam/camera_info", log, w_msg, i)
            put("/odom", log + 1, C.odometry_msg(
                s, stamp, "odom", "base_link", {"position": np.array([0.1 * i, 0.0, 0.0]),
                                                "orientation": np.array([0, 0, 0, 1.0]),
                                                "linear": np.array([1.0, 0, 0]),
                                                "angular": np.array([0, 0, 0.1])}), i)
            put("/joint_states", log + 2, s.types[T.JOINT_STATE](
                header=head(stamp, "", i), name=["a", "b"],
                position=np.array([0.1 * i, -0.2]), velocity=np.array([1.0, 0.0]),
                effort=np.zeros(0)), i)
            put("/tf", log + 3, s.types[T.TF_MESSAGE](transforms=[
                _transform(s, stamp, "map", "odom", (1.0, 0.01 * i, 0.0), 0.5, 500 + i),
                _transform(s, stamp, "odom", "base_link", (0.1 * i, 0.0, 0.0), 0.05 * i,
                           500 + i)]), i)
            ranges = rng.uniform(0.5, 9.0, 36).astype(np.float32)
            ranges[3], ranges[7], ranges[11] = np.inf, np.nan, 0.01  # no return, error, < min
            put("/scan", log + 4, s.types[T.LASER_SCAN](
                header=head(stamp, "laser", i), angle_min=-math.pi, angle_max=math.pi,
                angle_increment=2 * math.pi / 36, time_increment=1e-4, scan_time=0.1,
                range_min=0.1, range_max=10.0, ranges=ranges,
                intensities=rng.uniform(0, 1, 36).astype(np.float32)), i)
            put("/points", log + 5, _cloud(s, head(stamp, "laser", i), 50 + 3 * i, rng), i)
            put("/imu/data", log + 6, s.types[T.IMU](
                header=head(stamp, "imu_link", i), orientation=_quat_yaw(s, 0.01 * i),
                orientation_covariance=np.full(9, 0.01),
                angular_velocity=_vec(s, 0.0, 0.0, 0.1),
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=_vec(s, 0.02 * i, 0.0, 9.81),
                linear_acceleration_covariance=np.eye(3).reshape(-1)), i)
            put("/gps/fix", log + 7, s.types[T.NAV_SAT_FIX](
                header=head(stamp, "gps", i), status=s.types["sensor_msgs/msg/NavSatStatus"](
                    status=0, service=1), latitude=48.1 + 1e-6 * i, longitude=11.5,
                altitude=520.0, position_covariance=np.eye(3).reshape(-1) * 2.5,
                position_covariance_type=2), i)
            put("/detections", log + 8, _detections(s, head(stamp, "cam_optical", i), i, False,
                                                    500 + i), i)
            put("/detections3d", log + 9, _detections(s, head(stamp, "cam_optical", i), i,
                                                      True, 500 + i), i)
            put("/diagnostics", log + 10, _diagnostics(s, head(stamp, "", i), i), i)
            put("/battery", log + 11, s.types["std_msgs/msg/Float64"](data=24.0 - 0.1 * i), i)
            put("/mode", log + 12, s.types["std_msgs/msg/String"](
                data="explore" if i < 12 else "dock"), i)
            put("/estop", log + 13, s.types["std_msgs/msg/Bool"](data=i == 15), i)
            if i == 10:  # the same static transforms again: kept once
                put("/tf_static", log + 14, s.types[T.TF_MESSAGE](transforms=static), i)
    return written


# --- comparing messages ----------------------------------------------------------------------


def plain(value: Any) -> Any:
    """A message as nested lists and dicts, NaN as a string (so equal messages compare equal)."""
    if dataclasses.is_dataclass(value):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.name != "__msgtype__"}
    if isinstance(value, np.ndarray):
        return [plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, np.generic):
        return plain(value.item())
    return value


def read_all(path: Path) -> dict[str, list[tuple[int, str, Any]]]:
    """Per topic: (log time, type, message as plain data), in file order."""
    out: dict[str, list[tuple[int, str, Any]]] = {}
    with BagReader(path) as bag:
        for conn, t, data in bag.messages():
            msg = bag.deserialize(data, conn)
            out.setdefault(conn.topic, []).append((t, T.normalize_type(conn.msgtype),
                                                   plain(msg)))
    return out


def drop_seq(doc: Any) -> Any:
    """A plain message without ROS 1 header sequence numbers (compared separately)."""
    if isinstance(doc, dict):
        return {k: drop_seq(v) for k, v in doc.items() if k != "seq"}
    if isinstance(doc, list):
        return [drop_seq(v) for v in doc]
    return doc


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("whole")
    out: dict[str, Any] = {}
    for kind, name in (("mcap", "robot.mcap"), ("ros1", "robot.bag")):
        bag = root / name
        written = make_multi_bag(bag)
        ltm = root / f"{kind}.ltm"
        report = ingest([bag], ltm, policy="none")
        out[kind] = {"bag": bag, "ltm": ltm, "written": written, "report": report,
                     "root": root}
    return out


def _expected(topic: str, msgs: list[tuple[int, str, Any]]) -> list[tuple[int, str, Any]]:
    if topic == "/tf_static":
        return msgs[:1]  # static transforms are kept once: the repeat is not written again
    return msgs


@pytest.mark.parametrize("kind", ["mcap", "ros1"])
def test_every_type_ingests_into_its_entity(recording: dict[str, Any], kind: str) -> None:
    rec = recording[kind]
    report = rec["report"]
    assert all(st.skipped == {} or st.topic == "/cam/camera_info"
               for st in report.topics.values()), report.summary()
    assert report.topics["/cam/camera_info"].skipped == {
        "same calibration as the last kept one (CameraInfo is kept on change)": STEPS - 2}
    with open_ltm(rec["ltm"]) as store:
        counts = {str(e): store.count(e) for e in store.entities()}
    assert counts == {
        "Vision/ImageRGB/cam/image_raw": STEPS, "Sensor/CameraInfo/cam/camera_info": 2,
        "RobotState/Odometry/ros/odom": STEPS, "RobotState/Proprioception/ros/joint_states": STEPS,
        "RobotState/TF/map/odom": STEPS, "RobotState/TF/odom/base_link": STEPS,
        "RobotState/TFStatic/base_link/laser": 1, "RobotState/TFStatic/base_link/cam_optical": 1,
        "RobotState/Localization/tf/base_link_in_map": STEPS,
        "Sensor/LaserScan/ros/scan": STEPS, "Sensor/PointCloud/ros/points": STEPS,
        "RobotState/Imu/imu/data": STEPS, "Sensor/GNSS/gps/fix": STEPS,
        "Perception/Detections2D/ros/detections": STEPS,
        "Perception/Detections3D/ros/detections3d": STEPS,
        "Sensor/Diagnostics/ros/diagnostics": STEPS, "Signal/Float64/ros/battery": STEPS,
        "Signal/String/ros/mode": STEPS, "Signal/Bool/ros/estop": STEPS}


@pytest.mark.parametrize(("kind", "suffix"), [("mcap", ".mcap"), ("ros1", ".bag")])
def test_export_reads_back_with_rosbags_field_for_field(recording: dict[str, Any], kind: str,
                                                        suffix: str) -> None:
    rec = recording[kind]
    out = rec["root"] / f"back-{kind}{suffix}"
    export(rec["ltm"], out)
    want, got = read_all(rec["bag"]), read_all(out)
    assert set(got) == set(TOPICS) | {"/robolethe/map"}
    for topic, msgtype in TOPICS.items():
        expected = _expected(topic, want[topic])
        assert [m for _, m, _ in got[topic]] == [msgtype] * len(expected), topic
        assert [t for t, _, _ in got[topic]] == [t for t, _, _ in expected], topic  # log times
        for (_, _, a), (_, _, b) in zip(expected, got[topic], strict=True):
            if kind == "ros1":
                assert a == b, topic  # header.seq included
            else:
                assert drop_seq(a) == drop_seq(b), topic


def test_mcap_export_reads_back_with_the_mcap_readers(recording: dict[str, Any]) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rec = recording["mcap"]
    out = rec["root"] / "foxglove.mcap"
    export(rec["ltm"], out)
    with open(rec["bag"], "rb") as f:
        src = [(ch.topic, m.log_time, m.sequence)
               for _, ch, m in make_reader(f).iter_messages(log_time_order=True)]
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        got = []
        stamps = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages(
                log_time_order=True):
            got.append((channel.topic, message.log_time, message.sequence))
            assert schema.name == TOPICS.get(channel.topic, T.STRING)
            assert message.publish_time == message.log_time
            if hasattr(decoded, "header"):
                stamps.setdefault(channel.topic, []).append(
                    decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec)
        meta = [r for r in reader.iter_metadata() if r.name == "rosbag2"]
    static_repeat = [x for x in src if x[0] == "/tf_static"][1:]
    assert sorted(x for x in got if x[0] != "/robolethe/map") == sorted(
        x for x in src if x not in static_repeat)  # topics, log times and sequence numbers
    assert stamps["/cam/image_raw"] == [T0 + PERIOD * (i + 1) for i in range(STEPS)]
    assert stamps["/cam/camera_info"] == stamps["/cam/image_raw"]  # beside its images
    info = meta[0].metadata["serialized_metadata"]
    assert "relative_file_paths:\n- foxglove.mcap" in info and "bag.mcap" not in info


def test_camera_info_beside_images_carries_the_calibration_in_force(
        recording: dict[str, Any]) -> None:
    rec = recording["mcap"]
    out = rec["root"] / "calib.mcap"
    export(rec["ltm"], out, entities=["Vision", "Sensor/CameraInfo"])
    got = read_all(out)
    assert len(got["/cam/camera_info"]) == len(got["/cam/image_raw"]) == STEPS
    fx = [m["k"][0] for _, _, m in got["/cam/camera_info"]]
    assert fx == [500.0] * 10 + [520.0] * 10
    for (t1, _, img), (t2, _, cam) in zip(got["/cam/image_raw"], got["/cam/camera_info"],
                                          strict=True):
        assert t1 == t2 and img["header"] == cam["header"]


def test_export_to_a_ros2_folder_names_its_file(recording: dict[str, Any]) -> None:
    rec = recording["mcap"]
    out = rec["root"] / "run_folder"
    export(rec["ltm"], out, entities=["Signal"])
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", "run_folder.mcap"]
    assert "run_folder.mcap" in (out / "metadata.yaml").read_text()
    with BagReader(out) as bag:
        assert {c.topic for c in bag.connections} >= {"/battery", "/mode", "/estop"}


def test_exported_bag_ingests_back_into_the_same_snapshots(recording: dict[str, Any]) -> None:
    rec = recording["mcap"]
    out = rec["root"] / "again.mcap"
    export(rec["ltm"], out)
    again = rec["root"] / "again.ltm"
    ingest([out], again)
    with open_ltm(rec["ltm"]) as a, open_ltm(again) as b:
        assert set(map(str, a.entities())) == set(map(str, b.entities()))
        for eid in a.entities():
            if eid.core_segment == "CameraInfo":
                continue  # re-emitted beside each image: its first snapshot moves to the image
            xs = list(a.iter_forward(eid, with_data=True))
            ys = list(b.iter_forward(eid, with_data=True))
            assert [x.time_ns for x in xs] == [y.time_ns for y in ys], eid
            for x, y in zip(xs, ys, strict=True):
                assert set(x.fields) == set(y.fields), eid
                for k, v in x.fields.items():
                    if isinstance(v, np.ndarray):
                        np.testing.assert_array_equal(v, y.fields[k])
                    else:
                        assert v == y.fields[k], (eid, k)


def test_ros_field_says_what_the_message_carried(recording: dict[str, Any]) -> None:
    rec = recording["mcap"]
    with open_ltm(rec["ltm"]) as store:
        scan = next(store.iter_forward("Sensor/LaserScan/ros/scan", with_data=True))
        battery = next(store.iter_forward("Signal/Float64/ros/battery", with_data=True))
    assert scan.time_ns == T0 + PERIOD  # the header stamp
    assert json.loads(scan["ros"]) == {"log": T0 + PERIOD + LATENCY + 4, "seq": 1000}
    assert battery.time_ns == T0 + PERIOD + LATENCY + 11  # no header: the log time
    assert json.loads(battery["ros"]) == {"seq": 1000}
    assert np.isinf(scan["ranges"][3]) and np.isnan(scan["ranges"][7])  # as recorded


def test_filter_copies_kept_messages_with_their_sequence_numbers(recording: dict[str, Any]
                                                                 ) -> None:
    from mcap.reader import make_reader

    from robolethe.io import filter_bag

    rec = recording["mcap"]
    out = rec["root"] / "filtered.mcap"
    filter_bag(rec["bag"], out, "table1-6")
    with open(rec["bag"], "rb") as f:
        src = {(ch.topic, m.log_time): m.sequence for _, ch, m in make_reader(f).iter_messages()}
    with open(out, "rb") as f:
        got = {(ch.topic, m.log_time): m.sequence for _, ch, m in make_reader(f).iter_messages()}
    assert got and all(src[key] == seq for key, seq in got.items())
    assert {seq for key, seq in got.items() if key[0] == "/scan"} == {
        1000 + 2 * i for i in range(0, STEPS, 2)}
