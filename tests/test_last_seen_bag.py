"""Where did I last see X, on a real bag: ViSP's real camera frames (Debian's
visp-images-data, ``mbt/cube``) with a detector's vision_msgs/Detection2DArray topic, a second
camera the detections are not about, and the robot's pose on /tf. ``sightings-budget-1pct``,
unchanged, names the frames from the detections at ingest (robolethe.io.detections), keeps
the newest view of each name through the budget, and ``last-seen`` answers from it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from robolethe import Policy, PolicyError, open_ltm
from robolethe.cli import cli
from robolethe.filters.sightings import labels_of
from robolethe.io import BagWriter, ingest
from robolethe.io import convert as C
from robolethe.io import types as T
from robolethe.io.detections import DetectionTimes, is_detections
from robolethe.offline.evict import BudgetWarning
from robolethe.offline.sleep import sleep
from robolethe.recall import last_seen, seen_names

CUBE = Path("/usr/share/visp-images-data/ViSP-images/mbt/cube")
CAMERA = "Vision/ImageMono/camera/image_raw"
CAMERA2 = "Vision/ImageMono/camera2/image_raw"
TF_POSE = "RobotState/Localization/tf/base_link_in_map"
T0 = 1_765_432_100_123_456_789
PERIOD = 33_333_333  # 30 Hz
FRAMES = 75
LATENCY = 40_000_000  # the detector publishes 40 ms after the frame, stamped with the frame

pytestmark = pytest.mark.skipif(
    not CUBE.is_dir(), reason="needs Debian's visp-images-data (apt-get install "
    "visp-images-data; `make test` installs it as root)")


def seen_in(i: int) -> list[str]:
    """What the detector finds in frame ``i``: the cube throughout the first 2 s, a mug in a
    glimpse of 5 frames (1/6 s), a book near the end."""
    names = []
    if i < 60:
        names.append("cube")
    if 20 <= i < 25:
        names.append("mug")
    if 66 <= i < 69:
        names.append("book")
    return names


def robot_x(t_ns: int) -> float:
    return 0.4 * (t_ns - T0) / 1e9  # 0.4 m/s along the map's x


def detections(store: Any, stamp: int, frame: str, names: list[str]) -> Any:
    """A vision_msgs/Detection2DArray: each name a detection with two hypotheses, the name
    the higher-scoring one."""
    types = store.types
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
        orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))

    def hypothesis(name: str, score: float) -> Any:
        return types["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=types["vision_msgs/msg/ObjectHypothesis"](class_id=name, score=score),
            pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                              covariance=np.zeros(36)))

    dets = [types["vision_msgs/msg/Detection2D"](
        header=C.header(store, stamp, frame),
        results=[hypothesis("clutter", 0.2), hypothesis(name, 0.9)],
        bbox=types["vision_msgs/msg/BoundingBox2D"](
            center=types["vision_msgs/msg/Pose2D"](
                position=types["vision_msgs/msg/Point2D"](x=320.0, y=240.0), theta=0.0),
            size_x=40.0, size_y=30.0), id=str(k))
        for k, name in enumerate(names)]
    return types[T.DETECTION2D_ARRAY](header=C.header(store, stamp, frame), detections=dets)


def tf(store: Any, t: int) -> Any:
    return C.tf_msg(store, t, "map", "base_link",
                    {"position": np.array([robot_x(t), 2.0, 0.0]),
                     "orientation": np.array([0.0, 0.0, 0.0, 1.0])})


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    paths = sorted(CUBE.glob("image*.pgm"))[:FRAMES]
    return [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths]


@pytest.fixture(scope="module")
def bag(frames: list[np.ndarray], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The recording: the camera at 30 Hz, its detections 40 ms later (stamped with the
    frame; every 10th one 3 ms off, as a re-stamping node would), a second camera at 10 Hz
    (flipped frames, frame_id camera2) nobody detects on, and /tf at 50 Hz."""
    path = tmp_path_factory.mktemp("last-seen-bag") / "cube.mcap"
    with BagWriter(path) as w:
        s = w.typestore
        cam = w.add_topic("/camera/image_raw", T.IMAGE)
        cam2 = w.add_topic("/camera2/image_raw", T.IMAGE)
        det = w.add_topic("/detector/detections", T.DETECTION2D_ARRAY)
        tfs = w.add_topic("/tf", T.TF_MESSAGE)
        events: list[tuple[int, int, Any]] = []
        for i, img in enumerate(frames):
            t = T0 + i * PERIOD
            events.append((t, cam, C.image_msg(s, t, "camera", img)))
            stamp = t + (3_000_000 if i % 10 == 5 else 0)
            events.append((t + LATENCY, det, detections(s, stamp, "camera", seen_in(i))))
            if i % 3 == 0:
                events.append((t, cam2, C.image_msg(s, t, "camera2", img[::-1].copy())))
        for k in range(FRAMES * 5 // 3 + 5):
            t = T0 + k * 20_000_000
            events.append((t, tfs, tf(s, t)))
        for t, conn, msg in sorted(events, key=lambda e: e[0]):
            w.write_msg(conn, t, msg)
    return path


@pytest.fixture(scope="module")
def ltm(bag: Path) -> Path:
    out = bag.with_suffix(".ltm")
    report = ingest([bag], out, policy="sightings-budget-1pct")
    assert not [w for w in report.warnings if "detection" in w], report.warnings
    return out


def test_every_kept_frame_carries_the_names_of_its_detection(ltm: Path) -> None:
    with open_ltm(ltm) as r:
        stored = r.range(CAMERA, 0, 2**63 - 1)
        assert 0 < len(stored) < FRAMES  # the budget forgot frames
        for snap in stored:
            i = (snap.time_ns - T0) // PERIOD
            assert labels_of(snap["labels"]) == set(seen_in(i)), i
        # the other camera's frames: nothing detected on them (the detections are camera's)
        assert all(s["labels"] == "" for s in r.range(CAMERA2, 0, 2**63 - 1))


def test_the_detections_entity_says_the_same_names(ltm: Path) -> None:
    """The detections topic is also ingested as an entity whose labels field (the io
    layer's) names what the join gave the frames."""
    with open_ltm(ltm) as r:
        entity = next(e for e in r.entities() if e.memory == "Perception")
        for snap in r.range(entity, 0, 2**63 - 1):
            i = round((snap.time_ns - T0) / PERIOD)
            assert labels_of(snap["labels"]) == set(seen_in(i)), i


def test_last_seen_finds_the_glimpse_and_where_the_robot_was(ltm: Path) -> None:
    with open_ltm(ltm) as r:
        mug = last_seen(r, "mug")
        assert mug is not None and str(mug.camera) == CAMERA
        assert 20 <= (mug.time_ns - T0) // PERIOD < 25  # sightings kept a frame of it
        assert str(mug.pose.id) == TF_POSE  # from /tf: the map's frame pair
        assert mug.pose.time_ns <= mug.time_ns
        assert mug.position == pytest.approx((robot_x(mug.pose.time_ns), 2.0, 0.0))
        # as of before the book was seen, the cube's newest view; the book only later
        before_book = T0 + 65 * PERIOD
        cube = last_seen(r, "cube", before_book)
        assert cube is not None and 50 <= (cube.time_ns - T0) // PERIOD < 60
        assert last_seen(r, "book", before_book) is None
        assert list(seen_names(r)) == ["book", "cube", "mug"]


def test_sleep_keeps_the_newest_view_of_each_name(ltm: Path, tmp_path: Path) -> None:
    """The budget forgets most frames at sleep but never the newest one of each name."""
    import shutil

    copy = tmp_path / "slept.ltm"
    shutil.copy(ltm, copy)
    with open_ltm(copy) as r:
        before = {n: last_seen(r, n).time_ns for n in ("book", "cube", "mug")}
    # 1 % of this short bag is less than the three protected frames: the budget says so
    with pytest.warns(BudgetWarning, match="kept for sightings"):
        sleep(copy, Policy.preset("sightings-budget-1pct"), progress=False)
    with open_ltm(copy) as r:
        assert {n: last_seen(r, n).time_ns for n in before} == before
        assert r.count(CAMERA) <= len(before) + 3


def test_the_command_on_the_real_bag(ltm: Path) -> None:
    with open_ltm(ltm) as r:
        want = last_seen(r, "mug")
    out = CliRunner().invoke(cli, ["last-seen", str(ltm), "mug", "--json"])
    assert out.exit_code == 0, out.output
    got = json.loads(out.output)
    assert got["frame"] == f"{CAMERA}@{want.time_ns}" and got["pose"]["entity"] == TF_POSE
    words = CliRunner().invoke(cli, ["last-seen", str(ltm), "mug"])
    assert "2025-12-11" in words.output and "UTC" in words.output


def test_the_pose_from_the_kept_tf_tree(bag: Path, ltm: Path, tmp_path: Path) -> None:
    """Asked for frames, the pose is composed from the kept TF tree at the frame's time; a
    map without the default frame pair leaves only the tree, which is then used by itself."""
    with open_ltm(ltm) as r:
        mug = last_seen(r, "mug", tf=("map", "base_link"))
        edges = r.range("RobotState/TF/map/base_link", 0, mug.time_ns, with_data=False)
    assert mug.pose is None and mug.tf == ("map", "base_link")
    assert mug.position == pytest.approx((robot_x(edges[-1].time_ns), 2.0, 0.0))
    assert mug.to_json()["pose"]["tf"] == ["map", "base_link"]
    tree_only = tmp_path / "tree.ltm"
    topic_map = tmp_path / "map.toml"
    topic_map.write_text("tf = []\n")
    ingest([bag], tree_only, policy="sightings-budget-1pct", topic_map=topic_map)
    with open_ltm(tree_only) as r:
        assert not any(e.core_segment == "Localization" for e in r.entities())
        got = last_seen(r, "mug")
    assert got.tf == ("map", "base_link") and got.position[1] == pytest.approx(2.0)
    out = CliRunner().invoke(cli, ["last-seen", str(tree_only), "mug"])
    assert out.exit_code == 0 and "TF base_link in map at the frame's time" in out.output
    bad = CliRunner().invoke(cli, ["last-seen", str(tree_only), "mug", "--tf", "map", "nope"])
    assert bad.exit_code == 2 and "no TF frame 'nope'" in bad.output


def test_a_labels_string_topic_is_matched_by_receive_time(frames: list[np.ndarray],
                                                         tmp_path: Path) -> None:
    """A std_msgs/String of names has no header: its receive time is matched, within the
    rule's tolerance_s (here 30 ms for a detector 10 ms late)."""
    bag = tmp_path / "labels.mcap"
    with BagWriter(bag) as w:
        s = w.typestore
        cam = w.add_topic("/camera/image_raw", T.IMAGE)
        labels = w.add_topic("/camera/labels", T.STRING)
        for i, img in enumerate(frames[:30]):
            t = T0 + i * PERIOD
            w.write_msg(cam, t, C.image_msg(s, t, "camera", img))
            w.write_msg(labels, t + 10_000_000, C.string_msg(s, ",".join(seen_in(i + 10))))
    policy = tmp_path / "p.toml"
    policy.write_text('name = "p"\n[[rule]]\nmatch = "Vision"\n[rule.online.frequency]\n'
                      'delta_wait_ms = 1000\n[rule.sightings]\nmin_interval_s = 0.2\n'
                      'detections = "/camera/labels"\ntolerance_s = 0.03\n')
    ingest([bag], tmp_path / "labels.ltm", policy=policy)
    with open_ltm(tmp_path / "labels.ltm") as r:
        for snap in r.range(CAMERA, 0, 2**63 - 1):
            i = (snap.time_ns - T0) // PERIOD
            assert labels_of(snap["labels"]) == set(seen_in(i + 10))
        mug = last_seen(r, "mug")
        assert mug is not None and 10 <= (mug.time_ns - T0) // PERIOD < 15
        assert mug.pose is None  # this bag has no pose


def test_a_detection_too_far_from_every_frame_names_nothing(frames: list[np.ndarray],
                                                           tmp_path: Path) -> None:
    bag = tmp_path / "late.mcap"
    with BagWriter(bag) as w:
        s = w.typestore
        cam = w.add_topic("/camera/image_raw", T.IMAGE)
        det = w.add_topic("/detections", T.DETECTION2D_ARRAY)
        for i, img in enumerate(frames[:6]):
            t = T0 + i * 100_000_000
            w.write_msg(cam, t, C.image_msg(s, t, "camera", img))
            w.write_msg(det, t + 50_000_000, detections(s, t + 50_000_000, "camera", ["cup"]))
    report = ingest([bag], tmp_path / "late.ltm", policy="sightings-budget-1pct")
    assert any("none of the 6 camera frames (Vision/ImageMono/camera/image_raw) matched a "
               "detection" in w for w in report.warnings), report.warnings
    with open_ltm(tmp_path / "late.ltm") as r:
        assert last_seen(r, "cup") is None


def test_nearest_detection_of_the_right_camera() -> None:
    found = DetectionTimes.of([(100, frozenset({"a"}), "cam"), (103, frozenset({"b"}), "cam2"),
                               (104, frozenset({"c"}), ""), (104, frozenset({"d"}), "cam")])
    cams = frozenset({"cam", "cam2"})
    assert found.names_at(105, 10, "cam", cams) == {"c", "d"}  # the nearest stamp, together
    assert found.names_at(103, 0, "cam2", cams) == {"b"}
    assert found.names_at(100, 2, "cam2", cams) is None  # cam's detection is not cam2's
    assert found.names_at(200, 10, "cam", cams) is None
    assert is_detections("/det", T.DETECTION3D_ARRAY) and is_detections("/a/labels", T.STRING)
    assert not is_detections("/chatter", T.STRING)


@pytest.mark.parametrize("table,message", [
    ('detections = "detections"', "topic name"),
    ("detections = []", "topic name"),
    ("detections = 3", "topic name"),
    ("tolerance_s = -1", "tolerance_s"),
])
def test_bad_detections_keys_are_refused(table: str, message: str) -> None:
    text = f'name = "x"\n[[rule]]\nmatch = "Vision"\n[rule.sightings]\n{table}\n'
    with pytest.raises(PolicyError, match=message):
        Policy.from_toml(text)
