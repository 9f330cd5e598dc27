"""The stream types of docs/guide/streams.md: their fields, their content filters, what the
default policies do with them, and what ingest --dry-run says of them."""

from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from robolethe import Policy, open_ltm
from robolethe.cli import cli
from robolethe.filters.scan import ScanSimilarityFilter, clean_ranges
from robolethe.io import BagWriter, cloud, ingest
from robolethe.io import types as T
from robolethe.io.sensors import header
from robolethe.io.topicmap import TopicMap, default_entity
from test_export_whole import make_multi_bag

DOC = Path(__file__).resolve().parents[1] / "docs" / "guide" / "streams.md"


@pytest.fixture(scope="module")
def multi(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("streams")
    make_multi_bag(root / "robot.mcap")
    return root / "robot.mcap"


# --- entities and fields, as the guide says ---------------------------------------------------


def test_the_guide_names_every_default_entity_and_field(multi: Path, tmp_path: Path) -> None:
    text = DOC.read_text()
    ingest([multi], tmp_path / "r.ltm")
    with open_ltm(tmp_path / "r.ltm") as store:
        schemas = {e: store.schema(e) for e in store.entities()}
    for eid, schema in schemas.items():
        if eid.core_segment in ("ImageRGB", "Proprioception", "Odometry", "Localization"):
            continue  # the older types: docs/guide/real_bags.md
        core = "<Type>" if eid.memory == "Signal" else eid.core_segment
        assert f"`{eid.memory}/{core}" in text, eid
        for name in schema:
            assert f"`{name}`" in text, (eid, name)
    for msgtype, prefix in ((T.LASER_SCAN, "Sensor/LaserScan"), (T.IMU, "RobotState/Imu"),
                            (T.POINT_CLOUD2, "Sensor/PointCloud"),
                            (T.CAMERA_INFO, "Sensor/CameraInfo"), (T.NAV_SAT_FIX, "Sensor/GNSS"),
                            (T.DIAGNOSTIC_ARRAY, "Sensor/Diagnostics"),
                            (T.DETECTION2D_ARRAY, "Perception/Detections2D"),
                            (T.DETECTION3D_ARRAY, "Perception/Detections3D"),
                            ("std_msgs/msg/UInt16", "Signal/UInt16")):
        assert str(default_entity("/a/b", msgtype)) == f"{prefix}/a/b"


def test_detections_fields_give_labels_boxes_and_scores(multi: Path, tmp_path: Path) -> None:
    ingest([multi], tmp_path / "r.ltm")
    with open_ltm(tmp_path / "r.ltm") as store:
        two = list(store.iter_forward("Perception/Detections2D/ros/detections", with_data=True))
        three = next(store.iter_forward("Perception/Detections3D/ros/detections3d",
                                        with_data=True))
    assert [s["labels"] for s in two[:3]] == ["cup", "cup,person", "cup"]  # top class each
    assert [s["count"] for s in two[:3]] == [1, 2, 1]
    first = json.loads(two[1]["detections"])
    assert [d["id"] for d in first] == ["obj0", "obj1"]
    assert first[0]["bbox"] == [6.0, 6.0, 0.0, 3.0, 4.5]  # cx, cy, theta, sx, sy
    assert [(r["class_id"], r["score"]) for r in first[0]["results"]] == [("cup", 0.89),
                                                                          ("mug", 0.2)]
    assert len(first[0]["results"][0]["covariance"]) == 36
    box = json.loads(three["detections"])[0]["bbox"]
    assert len(box) == 10 and box[7:] == [0.3, 0.2, 0.1]  # pose (7), then size


def test_vision_msgs_are_registered_from_their_msg_text() -> None:
    for store in (T.ros2_typestore(), T.ros1_typestore()):
        assert T.DETECTION2D_ARRAY in store.types and T.DETECTION3D_ARRAY in store.types
    text, _ = T.ros2_typestore().generate_msgdef(T.DETECTION2D_ARRAY, ros_version=2)
    assert "MSG: vision_msgs/BoundingBox2D\nvision_msgs/Pose2D center" in text


# --- laser scans ------------------------------------------------------------------------------


def _scan(ranges: list[float]) -> dict[str, np.ndarray]:
    params = np.array([-1.0, 1.0, 0.1, 0.0, 0.1, 0.1, 10.0])
    return {"ranges": np.array(ranges, np.float32), "params": params}


def test_scan_similarity_counts_every_invalid_beam_as_no_return() -> None:
    np.testing.assert_array_equal(clean_ranges([np.nan, np.inf, -np.inf, 0.05, 11.0, 3.0],
                                               0.1, 10.0), [10, 10, 10, 10, 10, 3.0])
    f = ScanSimilarityFilter(d_min=0.01)
    state = f.new_state()
    first = _scan([1.0, 2.0, np.inf, 4.0])
    assert f.evaluate(state, 1, first).kept  # the first is always kept
    f.accept(state, 1, first)
    # the same scene with "no return" written differently: nothing new
    same = f.evaluate(state, 2, _scan([1.0, 2.0, np.nan, 4.0]))
    assert same.score == 0.0 and not same.kept
    moved = f.evaluate(state, 3, _scan([1.0, 2.0, 3.0, 4.0]))  # an obstacle appears
    assert moved.kept and moved.score == pytest.approx((10 - 3) ** 2 / 4)
    assert f.evaluate(state, 4, _scan([1.0, 2.0])).kept  # another beam count: kept
    with pytest.raises(ValueError, match="distance"):
        ScanSimilarityFilter(d_min=1.0, distance="cosine")


def test_a_scan_rule_loads_reads_in_policy_show_and_filters_on_ingest(multi: Path,
                                                                      tmp_path: Path) -> None:
    path = tmp_path / "scan.toml"
    path.write_text('name = "scans"\n[[rule]]\nmatch = "Sensor/LaserScan"\n'
                    "[rule.online.scan]\nd_min = 1000.0\nn = 2\n")
    policy = Policy.load(path)
    assert policy.describe() == ("Sensor/LaserScan: scan mse d_min=1000 n=2 on ranges (invalid "
                                 "beams as range_max)")
    report = ingest([multi], tmp_path / "s.ltm", policy=path)
    assert report.kept["Sensor/LaserScan/ros/scan"] == 1  # nothing differs by 1000 m²
    assert report.kept["Sensor/PointCloud/ros/points"] == 20  # other entities: kept


# --- point clouds -----------------------------------------------------------------------------


def _cloud_msg(n: int, row_pad: int = 0, big: bool = False) -> SimpleNamespace:
    rng = np.random.default_rng(n)
    order = ">" if big else "<"
    dt = np.dtype({"names": ["x", "y", "z", "rgb"], "formats": [order + "f4"] * 3 + [order + "u4"],
                   "offsets": [0, 4, 8, 16], "itemsize": 24})  # 4 padding bytes, as drivers do
    pts = np.zeros(n, dt)
    for c in "xyz":
        pts[c] = rng.normal(0, 3, n)
    pts["rgb"] = rng.integers(0, 2**24, n)
    rows = pts.view(np.uint8).reshape(2, -1) if n % 2 == 0 else pts.view(np.uint8).reshape(1, -1)
    rows = np.concatenate([rows, np.full((rows.shape[0], row_pad), 7, np.uint8)], axis=1)
    pf = [SimpleNamespace(name=k, offset=o, datatype=d, count=1)
          for k, o, d in (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 16, 6))]
    return SimpleNamespace(fields=pf, point_step=24, is_bigendian=big, height=rows.shape[0],
                           width=n // rows.shape[0], row_step=rows.shape[1],
                           data=rows.reshape(-1), is_dense=True), pts


@pytest.mark.parametrize(("n", "pad", "big"), [(40, 0, False), (41, 0, False), (40, 8, False),
                                               (40, 0, True)])
def test_clouds_pack_losslessly_and_decode_to_their_points(n: int, pad: int, big: bool) -> None:
    msg, pts = _cloud_msg(n, pad, big)
    layout = cloud.layout_of(msg)
    packed = cloud.pack(msg)
    assert cloud.unpack(packed, 24) == msg.data.tobytes()  # padding bytes included
    fields = {"points": packed, "width": msg.width, "height": msg.height}
    got = cloud.decode_points(fields, layout)
    for c in ("x", "y", "z", "rgb"):
        np.testing.assert_array_equal(got[c], pts[c].astype(pts[c].dtype.newbyteorder("=")))
    xyz = cloud.cloud_xyz(fields, layout)
    assert xyz.shape == (n, 3)


def test_shuffling_makes_a_float_cloud_smaller() -> None:
    import base64
    import zlib

    msg, _ = _cloud_msg(4000)
    packed = len(base64.b64decode(cloud.pack(msg)[3:]))
    plain = len(zlib.compress(msg.data.tobytes(), 6))
    assert packed < 0.9 * plain


def test_occupancy_counts_occupied_height_slices_per_cell() -> None:
    xyz = np.array([[0.1, 0.1, 0.0], [0.1, 0.1, 0.1], [0.1, 0.1, 1.0], [-7.9, 7.9, 5.9],
                    [50.0, 0.0, 0.0], [0.0, 0.0, 9.0], [np.nan, 0.0, 0.0]])
    occ = cloud.occupancy(xyz, 8.0)
    assert occ.dtype == np.uint8 and occ.shape == (64, 64)
    # (0.1, 0.1) → row 32, col 32: z 0.0 and 0.1 share a slice, 1.0 another: 2 of 16
    assert occ[32, 32] == round(255 * 2 / 16)
    assert occ[63, 0] == round(255 / 16)
    assert int(np.count_nonzero(occ)) == 2  # out of the square or the height range: none
    assert cloud.extent_of(xyz[:4]) == 8.0


# --- CameraInfo kept on change -----------------------------------------------------------------


def test_camera_info_is_kept_once_per_calibration(tmp_path: Path) -> None:
    bag = tmp_path / "cam.mcap"
    with BagWriter(bag) as w:
        s = w.typestore
        conn = w.add_topic("/cam/camera_info", T.CAMERA_INFO)
        for i, fx in enumerate([500.0] * 5 + [510.0] * 3 + [500.0] * 2):
            msg = s.types[T.CAMERA_INFO](
                header=header(s, 10**9 * (i + 1), "cam"), height=4, width=6,
                distortion_model="plumb_bob", d=np.zeros(5), k=np.array([fx, 0, 3, 0, fx, 2, 0,
                                                                         0, 1.0]),
                r=np.eye(3).reshape(-1), p=np.zeros(12), binning_x=0, binning_y=0,
                roi=s.types["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
            w.write_msg(conn, 10**9 * (i + 1), msg)
    report = ingest([bag], tmp_path / "c.ltm")
    with open_ltm(tmp_path / "c.ltm") as store:
        kept = list(store.iter_forward("Sensor/CameraInfo/cam/camera_info", with_data=True))
    assert [(s.time_ns // 10**9, s["k"][0]) for s in kept] == [(1, 500.0), (6, 510.0),
                                                               (9, 500.0)]
    assert json.loads(kept[0]["d"]) == [0.0] * 5
    assert sum(report.topics["/cam/camera_info"].skipped.values()) == 7


# --- ingest --dry-run and the default policies ---------------------------------------------------


def test_dry_run_says_where_tf_goes(multi: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["ingest", str(multi), "-o", str(tmp_path / "x.ltm"),
                                      "--dry-run"])
    assert result.exit_code == 0, result.output
    assert "image entity" not in result.output
    assert re.search(r"/tf \[tf2_msgs/msg/TFMessage\] → the TF tree \(RobotState/TF/<parent>/"
                     r"<child>\), RobotState/Localization/tf/base_link_in_map", result.output)
    assert "/tf_static [tf2_msgs/msg/TFMessage] → the TF tree (RobotState/TFStatic/" \
        in result.output
    assert "/scan [sensor_msgs/msg/LaserScan] → Sensor/LaserScan/ros/scan" in result.output
    tmap = TopicMap.from_toml(result.output)  # the printed map parses
    assert "/tf" not in {r.topic for r in tmap.topics}


@pytest.mark.parametrize("preset", ["none", "table1-6", "budget-1pct", "budget-0.1pct",
                                    "tiers-budget-1pct", "sightings-budget-1pct"])
def test_the_guide_quotes_what_the_default_policies_do(preset: str) -> None:
    text = DOC.read_text()
    policy = Policy.preset(preset)
    for entity in ("Sensor/LaserScan/ros/scan", "RobotState/Imu/imu/data",
                   "RobotState/TF/odom/base_link", "Perception/Detections2D/cam/detections",
                   "Signal/Float64/ros/battery"):
        rule = policy.rule_for(entity)
        match = "*" if rule.match is None else str(rule.match)
        line = next((ln for ln in policy.describe().splitlines()
                     if ln.startswith(f"{match}: ")), None)
        if line is None:  # no rule at all (none), or none of the rules matches
            assert rule.match is None and not rule.online
            continue
        words = line.split(": ", 1)[1].split(" (θ")[0]
        assert f"`{match}`: `{words}`" in text, (preset, entity, line)


def test_filter_judges_the_new_streams_and_passes_tf_through(multi: Path, tmp_path: Path) -> None:
    from robolethe.io import BagReader, filter_bag

    report = filter_bag(multi, tmp_path / "small.mcap", "table1-6")
    with BagReader(multi) as a, BagReader(tmp_path / "small.mcap") as b:
        before = {c.topic: c.msgcount for c in a.connections}
        after = {c.topic: c.msgcount for c in b.connections}
    assert after["/tf"] == before["/tf"] and after["/tf_static"] == before["/tf_static"]
    # `*`: frequency δ_wait = 200 ms on 10 Hz streams: every other message
    for topic in ("/scan", "/points", "/gps/fix", "/detections", "/battery"):
        assert after[topic] == before[topic] // 2, (topic, report.summary())
    # RobotState: that and MSE similarity d_min = 0.003: a slowly turning IMU, rarely
    assert 1 <= after["/imu/data"] < before["/imu/data"] // 2


def test_append_onto_an_ltm_from_before_the_ros_field(multi: Path, tmp_path: Path) -> None:
    from robolethe import Memory

    old = tmp_path / "old.ltm"
    with Memory(old, policy="none") as mem:  # as an older robolethe ingested it: no `ros`
        mem.commit("Signal/Float64/ros/battery", 1_000, {"data": 25.0})
    report = ingest([multi], old, append=True)
    assert report.topics["/battery"].skipped == {}
    with open_ltm(old) as store:
        assert set(store.schema("Signal/Float64/ros/battery")) == {"data"}
        assert store.count("Signal/Float64/ros/battery") == 21
        assert "ros" in store.schema("Sensor/LaserScan/ros/scan")  # new entities get it
