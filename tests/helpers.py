"""Helpers shared by the test files: the builders of their test data, and :class:`Built`.

Test files import it as ``helpers`` (``from helpers import make_robot_bag``): pyproject.toml's
``pythonpath = ["tests"]`` puts this folder on ``sys.path``. tests/conftest.py turns the
builders that several files use into session-scoped fixtures (``tiny_episode``,
``robot_bag``, ``robot_raw_ltm``, ``viewer_memory``, ``tiny_encoder``, ``small_encoder``),
so the suite builds each of them once.

Heavy imports (torch, the offline pass) stay inside the functions that need them: importing
this module costs what the core costs.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Hashable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robolethe import Memory, open_ltm
from robolethe.episode import POSE_ID, VISION_ID
from robolethe.eval.detector import ObjectModel

S = 1_000_000_000  # ns per second


# --- built once, handed out as copies --------------------------------------------------------


class Built:
    """Test data built once (per key) into a folder of its own and handed out as copies.

    ``Built(root, build, name)(dest, *key)`` builds ``build(root/<n>/name, *key)`` the
    first time a key is asked for, then copies what it built to ``dest`` (a file with its
    sidecars, or a folder) and returns the copy's path (``build`` may return a path inside
    the folder it built: the same path inside ``dest`` is returned). Each caller gets files
    of its own, as when it built them itself: tests may write into them (detection caches,
    sleeps) without another file seeing it.
    """

    def __init__(self, root: Path, build: Callable[..., Path], name: str) -> None:
        self.root, self.build, self.name = root, build, name
        self.masters: dict[tuple[Hashable, ...], tuple[Path, Path]] = {}

    def __call__(self, dest: Path, *key: Hashable) -> Path:
        if key not in self.masters:
            made = self.root / str(len(self.masters)) / self.name
            made.parent.mkdir(parents=True)
            self.masters[key] = (made, Path(self.build(made, *key)))
        made, result = self.masters[key]
        dest.parent.mkdir(parents=True, exist_ok=True)
        if made.is_dir():
            shutil.copytree(made, dest)
        else:
            for part in made.parent.glob(f"{made.name}*"):  # an LTM's -wal/-shm, if any
                shutil.copy2(part, dest.with_name(dest.name + part.name[len(made.name):]))
        return dest / result.relative_to(made) if result != made else dest


# --- a tiny raw episode (eval.queries, eval.curves) ------------------------------------------

JOINTS = "RobotState/Proprioception/robot/joints"
MODELS = [ObjectModel("cup", (230, 23, 23), (23, 23, 230)),
          ObjectModel("box", (23, 200, 23), (242, 242, 242)),
          ObjectModel("toy", (23, 23, 230), (230, 230, 23))]


def write_episode(folder: Path, seed: int = 0, duration_s: float = 8.0) -> Path:
    """A tiny raw episode (``folder/raw.ltm``, no ground truth): a 10 Hz camera (64×48, a
    noisy grey room with :data:`MODELS` drawn as two-tone blocks), 20 Hz pose, 10 Hz joints.

    Each object is in view during its own windows (the robot looks around), shifted by
    ``0.4 * seed`` s for objects 0 and 2; the robot drives along x at 0.5 m/s (at
    ``y = 1 + 0.1 * seed``), so where it saw an object tells when. ``seed`` also seeds the
    noise.
    """
    folder.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    d = 0.4 * seed
    windows = {0: [(0.0, 2.0), (5.0 + d, 5.6 + d)], 1: [(1.0, 3.5)],
               2: [(3.0 + d, 4.0 + d), (6.5, 8.0)]}
    with Memory(folder / "raw.ltm", ledger=False) as mem:
        for i in range(round(duration_s * 20)):
            t = i * S // 20
            ts = t / S
            mem.commit(POSE_ID, t, {"pose": np.array([0.5 * ts, 1.0 + 0.1 * seed, 0.0])})
            if i % 2 == 0:
                mem.commit(JOINTS, t, {"q": np.array([np.sin(ts), np.cos(ts), 0.1 * ts])})
                img = np.full((48, 64, 3), (140, 130, 120), np.uint8)
                img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
                for k, ws in windows.items():
                    if any(a <= ts < b for a, b in ws):
                        m, x = MODELS[k], 4 + 20 * k + int(ts) % 3
                        cv2.rectangle(img, (x, 22), (x + 10, 36), m.primary_rgb, -1)
                        cv2.rectangle(img, (x, 18), (x + 10, 21), m.secondary_rgb, -1)
                mem.commit(VISION_ID, t, {"image": img})
    return folder


def write_frames_episode(folder: Path, frames: np.ndarray,
                         entity: str = "Vision/ImageRGB/head_camera/rgb",
                         field: str = "image") -> Path:
    """An episode folder with a raw.ltm that keeps every one of ``frames``, at 30 Hz."""
    folder.mkdir(parents=True)
    step = 33_333_333  # 30 Hz in ns
    with Memory(folder / "raw.ltm", policy="none", ledger=False) as mem:
        for i, f in enumerate(frames):
            mem.commit(entity, 10**18 + i * step, {field: f})
    return folder


# --- the robot bag (replay, sweep, fidelity) -------------------------------------------------
#
# Generated deterministically, the way a robot records one: a mono camera panning over a
# textured wall with sensor noise (30 Hz), a planar robot pose (PoseStamped, 20 Hz) that
# drives, stops and turns, and joint states (50 Hz).

T0 = 1_765_000_000_000_000_000
CAMERA = "Vision/ImageMono/camera/image_raw"
POSE_TOPIC = "/robot_pose"
JOINT_NAMES = ["pan", "tilt", "lift"]


def robot_pose(t_s: float) -> tuple[float, float, float]:
    """Drive 1 s, stand 1 s, turn on the spot 1 s (x, y, yaw)."""
    if t_s < 1.0:
        return 0.5 * t_s, 0.1 * t_s, 0.0
    if t_s < 2.0:
        return 0.5, 0.1, 0.0
    return 0.5, 0.1, 1.2 * (t_s - 2.0)


def camera_frame(t_s: float, rng: np.random.Generator, wall: np.ndarray) -> np.ndarray:
    """A 120×160 view of the wall: pans while the robot drives and turns, still between."""
    x, _, yaw = robot_pose(t_s)
    offset = int(round(200 * x + 150 * yaw))
    view = wall[20:140, offset:offset + 160].astype(np.int16)
    noise = rng.integers(-3, 4, view.shape, dtype=np.int16)  # sensor noise on every frame
    return np.clip(view + noise, 0, 255).astype(np.uint8)


def make_robot_bag(path: Path, seconds: float = 3.0, start_s: float = 0.0) -> Path:
    """The robot bag described above (MCAP, ROS 1 .bag or a ROS 2 folder by ``path``), its
    ``seconds`` from ``start_s`` on (a split recording is several such parts)."""
    from robolethe.io import BagWriter
    from robolethe.io import convert as C
    from robolethe.io import types as T

    rng = np.random.default_rng(18)
    wall = (rng.integers(0, 256, (40, 120), dtype=np.uint8))
    wall = np.kron(wall, np.ones((4, 4), dtype=np.uint8))  # blocks of 4 px: texture
    with BagWriter(path) as w:
        s = w.typestore
        cam = w.add_topic("/camera/image_raw", T.IMAGE)
        pose = w.add_topic(POSE_TOPIC, T.POSE_STAMPED)
        joints = w.add_topic("/joint_states", T.JOINT_STATE)
        events = sorted((i * 1e9 / hz, kind) for kind, hz in (("cam", 30), ("pose", 20),
                                                              ("joints", 50))
                        for i in range(round(start_s * hz), round((start_s + seconds) * hz)))
        for offset_ns, kind in events:
            t = T0 + int(offset_ns)
            t_s = offset_ns / 1e9
            if kind == "cam":
                w.write_msg(cam, t, C.image_msg(s, t, "camera", camera_frame(t_s, rng, wall)))
            elif kind == "pose":
                x, y, yaw = robot_pose(t_s)
                w.write_msg(pose, t, C.pose_stamped_msg(s, t, "map",
                                                        {"pose": np.array([x, y, yaw])}))
            else:
                q = np.array([0.3 * np.sin(t_s), 0.1, 0.2 if t_s < 1.5 else 0.25])
                w.write_msg(joints, t, s.types[T.JOINT_STATE](
                    header=C.header(s, t, ""), name=JOINT_NAMES, position=q,
                    velocity=np.zeros(3), effort=np.zeros(0)))
    return path


def ingest_raw(bag: Path, out: Path) -> Path:
    """``bag`` ingested with policy none (everything kept) into ``out``."""
    from robolethe.io import ingest

    ingest([bag], out, policy="none")
    return out


# --- the viewer's memory (viewer API and browser tests) --------------------------------------
#
# A head camera that sees coloured two-tone objects (so the episode's "where did I last see
# X?" has answers), a hand camera kept only as latents, robot poses, online forgetting
# (frequency, similarity) and two sleeps (decay, encoding).

HEAD = "Vision/ImageRGB/head_camera/rgb"
HAND = "Vision/ImageRGB/hand_camera/rgb"
POSE = "RobotState/Localization/tiago/global_pose"
OBJECTS = [("red_cup", (230, 23, 23), (23, 23, 230)),
           ("red_box", (230, 23, 23), (242, 242, 242)),
           ("blue_toy", (23, 23, 230), (230, 230, 23))]
FRAME_NS = 100_000_000  # 10 Hz
N_FRAMES = 60

#: A camera rule's online filters in the test policies: frequency, then similarity.
_FREQUENCY_SIMILARITY = """[rule.online.frequency]
delta_wait_ms = 150
[rule.online.similarity]
distance = "mse"
d_min = 2.0
n = 1
"""

ONLINE = f"""
name = "viewer-test"
[[rule]]
match = "Vision/ImageRGB/head_camera"
{_FREQUENCY_SIMILARITY}[[rule]]
match = "RobotState"
[rule.online.frequency]
delta_wait_ms = 150
"""
OFFLINE = """
name = "viewer-test-sleep"
[[rule]]
match = "Vision/ImageRGB/hand_camera"
[rule.offline]
keep_raw = false
[rule.offline.encoding]
encoder = "wae"
[[rule]]
match = "RobotState"
[rule.offline.decay]
mode = "normalized"
function = "exponential"
a_min = 1.3
"""


def objects_in(i: int) -> list[tuple[str, int, int]]:
    """Which objects frame ``i`` shows, and where."""
    out = []
    if i < 30:
        out.append(("red_cup", 20, 40))
    if i >= 25:
        out.append(("blue_toy", 100, 60))
    if i == 10:
        out.append(("red_box", 60, 40))
    return out


def head_frame(i: int) -> np.ndarray:
    img = np.full((120, 160, 3), (140, 130, 120), np.uint8)
    colours = {name: (p, s) for name, p, s in OBJECTS}
    for name, x, y in objects_in(i):
        p, s = colours[name]
        cv2.rectangle(img, (x, y), (x + 14, y + 20), p, -1)
        cv2.rectangle(img, (x, y - 5), (x + 14, y - 1), s, -1)
    x = 4 * ((i // 6) % 30)  # the view changes every 0.6 s: similar frames in between
    cv2.rectangle(img, (x, 100), (x + 8, 108), (250, 250, 250), -1)
    return img


def pose(i: int) -> np.ndarray:
    return np.array([0.1 * i - 3.0, 0.05 * i - 1.0, 0.01 * i])


def build_episode(root: Path, encoder: Any) -> Path:
    """An episode-like folder (episode.json with objects, ground truth) and a forgetful LTM
    of it (``root/forgetful.ltm``, returned), recorded in two sessions with a sleep after
    each; ``encoder`` (a TrainedEncoder) encodes the hand camera."""
    from robolethe.offline.sleep import sleep
    from robolethe.policy import Policy

    root.mkdir(parents=True, exist_ok=True)
    meta = {"seed": 5, "duration_s": N_FRAMES * FRAME_NS / 1e9, "profile": "test",
            "room": {"x_m": [-4.0, 4.0], "y_m": [-3.0, 3.0]},
            "places": {"table": {"kind": "table", "stations": [[-2.0, 0.5, 0.0]]}},
            "objects": [{"name": n, "primary_rgb": list(p), "secondary_rgb": list(s)}
                        for n, p, s in OBJECTS]}
    (root / "episode.json").write_text(json.dumps(meta))
    names = [n for n, _, _ in OBJECTS]
    visible = np.zeros((N_FRAMES, len(names)), np.int32)
    for i in range(N_FRAMES):
        for name, _, _ in objects_in(i):
            visible[i, names.index(name)] = 300
    poses = np.stack([pose(i) for i in range(N_FRAMES)])
    object_poses = np.zeros((N_FRAMES, len(names), 7))
    object_poses[:, :, 0] = np.arange(len(names))
    np.savez(root / "ground_truth.npz", frame_times_ns=np.arange(N_FRAMES) * FRAME_NS,
             visible_pixels=visible, robot_pose=poses, object_poses=object_poses,
             object_names=np.array(names))
    ltm = root / "forgetful.ltm"
    policy = Policy.from_toml(ONLINE)
    rng = np.random.default_rng(4)
    for lo, hi in ((0, N_FRAMES // 2), (N_FRAMES // 2, N_FRAMES)):
        with Memory(ltm, policy=policy, capacity=4) as mem:
            for i in range(lo, hi):
                t = i * FRAME_NS
                mem.commit(HEAD, t, {"image": head_frame(i)})
                mem.commit(POSE, t, {"pose": pose(i)})
                if i % 5 == 0:
                    mem.commit(HAND, t, {"image": rng.integers(0, 255, (32, 32, 3), np.uint8)})
        sleep(ltm, Policy.from_toml(OFFLINE), encoder=encoder, progress=False)
    return ltm


def expected_counts(ltm: Path) -> dict[str, tuple[int, int]]:
    """(stored, forgotten) per entity, straight from the reader and its ledger."""
    with open_ltm(ltm) as r:
        return {str(e): (r.count(e), len({row.time_ns for row in r.ledger(e) if not row.kept}))
                for e in r.entities()}


# --- a real robot's memory: epoch times (the viewer on real recordings) ---------------------
#
# Times ≈ 1.77·10¹⁸ ns with odd nanoseconds (no float64 holds them), a camera whose frames
# name what they show (sightings), a frequency + similarity policy so that frames are
# forgotten, and a planar pose: what a bag of a real robot ingests into.

EPOCH_T0 = 1_765_432_109_876_543_211
EPOCH_CAMERA = "Vision/ImageRGB/cam/rgb"
EPOCH_POSE = "RobotState/Localization/robot/pose"
EPOCH_POLICY = f"""
name = "epoch-test"
[[rule]]
match = "Vision"
{_FREQUENCY_SIMILARITY}[rule.sightings]
min_interval_s = 1.0
pose = "RobotState/Localization/robot/pose"
"""


def epoch_labels(i: int) -> str:
    """What frame ``i`` of the epoch memory shows: a cup for 2 s, then a plate."""
    return "cup" if i < 20 else "plate" if i >= 30 else ""


def build_epoch_memory(path: Path, frames: int = 40) -> Path:
    """The epoch memory: ``frames`` camera frames at 10 Hz from :data:`EPOCH_T0` (the view
    changes every 0.4 s), the pose at 20 Hz (driving along x at 0.5 m/s)."""
    from robolethe.policy import Policy

    rng = np.random.default_rng(7)
    with Memory(path, policy=Policy.from_toml(EPOCH_POLICY), capacity=2) as mem:
        for i in range(2 * frames):
            t = EPOCH_T0 + i * 50_000_000
            mem.commit(EPOCH_POSE, t, {"pose": np.array([0.025 * i, 1.0, 0.0])})
            if i % 2 == 0:
                k = i // 2
                img = np.full((48, 64, 3), 40 * ((k // 4) % 6), np.uint8)
                img[:, :, 2] = rng.integers(0, 3, (48, 64), dtype=np.uint8)
                mem.commit(EPOCH_CAMERA, t, {"image": img, "labels": epoch_labels(k)})
    return path


# --- a robot's other streams (the viewer's rendering of each) --------------------------------
#
# One bag with every stream type docs/guide/streams.md lists that the viewer draws, at 5 Hz
# for 2 s from EPOCH_T0: a camera, a laser scan (a room's walls: a box 4 m × 3 m around the
# robot, three invalid beams), a point cloud (a wall of points 1.5 m ahead), its calibration,
# IMU, GNSS, 2D detections, diagnostics, a std_msgs scalar and /tf.

STREAMS_STEPS = 10
STREAMS_PERIOD = 200_000_000
SCAN = "Sensor/LaserScan/ros/scan"
CLOUD = "Sensor/PointCloud/ros/points"
CAMERA_INFO = "Sensor/CameraInfo/cam/camera_info"


def wall_ranges(angles: np.ndarray) -> np.ndarray:
    """Ranges from the centre of a 4 m × 3 m room (x ±2 m, y ±1.5 m) to its walls."""
    with np.errstate(divide="ignore"):
        to_x = np.where(np.cos(angles) != 0, 2.0 / np.abs(np.cos(angles)), np.inf)
        to_y = np.where(np.sin(angles) != 0, 1.5 / np.abs(np.sin(angles)), np.inf)
    return np.minimum(to_x, to_y)


def build_streams_bag(path: Path) -> Path:
    """The bag described above (MCAP)."""
    import math

    from robolethe.io import BagWriter
    from robolethe.io import convert as C
    from robolethe.io import types as T

    rng = np.random.default_rng(11)
    with BagWriter(path) as w:
        s = w.typestore
        ty = s.types
        topics = {"/cam/image_raw": T.IMAGE, "/cam/camera_info": T.CAMERA_INFO,
                  "/scan": T.LASER_SCAN, "/points": T.POINT_CLOUD2, "/imu": T.IMU,
                  "/gps/fix": T.NAV_SAT_FIX, "/detections": T.DETECTION2D_ARRAY,
                  "/diagnostics": T.DIAGNOSTIC_ARRAY, "/battery": "std_msgs/msg/Float64",
                  "/tf": T.TF_MESSAGE}
        conns = {t: w.add_topic(t, m) for t, m in topics.items()}
        vec = ty["geometry_msgs/msg/Vector3"]
        quat = ty["geometry_msgs/msg/Quaternion"]
        angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
        for i in range(STREAMS_STEPS):
            t = EPOCH_T0 + i * STREAMS_PERIOD

            def head(frame: str, t: int = t) -> Any:
                return C.header(s, t, frame)

            w.write_msg(conns["/cam/image_raw"], t, C.image_msg(
                s, t, "cam", np.full((24, 32, 3), 20 * i, np.uint8)))
            info = {"height": 24, "width": 32, "distortion_model": "plumb_bob",
                    "d": np.array([0.1, -0.05, 0.0, 0.0, 0.0]),
                    "k": np.array([30.0, 0, 16, 0, 30.0, 12, 0, 0, 1]),
                    "r": np.eye(3).reshape(-1), "p": np.array([30.0, 0, 16, 0, 0, 30.0, 12, 0,
                                                               0, 0, 1, 0])}
            names = ty[T.CAMERA_INFO].__dataclass_fields__
            w.write_msg(conns["/cam/camera_info"], t, ty[T.CAMERA_INFO](
                header=head("cam"), binning_x=0, binning_y=0,
                roi=ty["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                           width=0, do_rectify=False),
                **{(k if k in names else k.upper()): v for k, v in info.items()}))
            ranges = wall_ranges(angles).astype(np.float32)
            ranges[10], ranges[20], ranges[30] = np.inf, np.nan, 0.01
            w.write_msg(conns["/scan"], t, ty[T.LASER_SCAN](
                header=head("laser"), angle_min=-math.pi, angle_max=math.pi - 2 * math.pi / 360,
                angle_increment=2 * math.pi / 360, time_increment=0.0, scan_time=0.2,
                range_min=0.1, range_max=12.0, ranges=ranges,
                intensities=np.linspace(0, 1, 360).astype(np.float32)))
            pf = ty["sensor_msgs/msg/PointField"]
            n = 200
            pts = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
            pts["x"] = 1.5
            pts["y"] = rng.uniform(-1, 1, n)
            pts["z"] = rng.uniform(0, 1.5, n)
            w.write_msg(conns["/points"], t, ty[T.POINT_CLOUD2](
                header=head("laser"), height=1, width=n, is_bigendian=False, point_step=12,
                row_step=12 * n, is_dense=True, data=pts.view(np.uint8).reshape(-1),
                fields=[pf(name=c, offset=4 * k, datatype=7, count=1)
                        for k, c in enumerate("xyz")]))
            w.write_msg(conns["/imu"], t, ty[T.IMU](
                header=head("imu"), orientation=quat(x=0.0, y=0.0, z=math.sin(0.25),
                                                     w=math.cos(0.25)),
                orientation_covariance=np.full(9, 0.0004),
                angular_velocity=vec(x=0.0, y=0.0, z=0.1), angular_velocity_covariance=np.zeros(9),
                linear_acceleration=vec(x=0.0, y=0.0, z=9.81),
                linear_acceleration_covariance=np.zeros(9)))
            w.write_msg(conns["/gps/fix"], t, ty[T.NAV_SAT_FIX](
                header=head("gps"), status=ty["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                latitude=48.137, longitude=11.575, altitude=520.0,
                position_covariance=np.diag([4.0, 4.0, 9.0]).reshape(-1),
                position_covariance_type=2))
            hyp = ty["vision_msgs/msg/ObjectHypothesisWithPose"](
                hypothesis=ty["vision_msgs/msg/ObjectHypothesis"](class_id="cup", score=0.9),
                pose=ty["geometry_msgs/msg/PoseWithCovariance"](
                    pose=ty["geometry_msgs/msg/Pose"](position=ty["geometry_msgs/msg/Point"](
                        x=0.0, y=0.0, z=0.0), orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0)),
                    covariance=np.zeros(36)))
            w.write_msg(conns["/detections"], t, ty[T.DETECTION2D_ARRAY](
                header=head("cam"), detections=[ty["vision_msgs/msg/Detection2D"](
                    header=head("cam"), results=[hyp], id="cup1",
                    bbox=ty["vision_msgs/msg/BoundingBox2D"](
                        center=ty["vision_msgs/msg/Pose2D"](
                            position=ty["vision_msgs/msg/Point2D"](x=10.0, y=12.0), theta=0.0),
                        size_x=6.0, size_y=8.0))]))
            w.write_msg(conns["/diagnostics"], t, ty[T.DIAGNOSTIC_ARRAY](
                header=head(""), status=[ty["diagnostic_msgs/msg/DiagnosticStatus"](
                    level=1 if i >= 5 else 0, name="battery", message="low" if i >= 5 else "ok",
                    hardware_id="bms0", values=[ty["diagnostic_msgs/msg/KeyValue"](
                        key="voltage", value=f"{24.0 - 0.2 * i:.1f}")])]))
            w.write_msg(conns["/battery"], t, ty["std_msgs/msg/Float64"](data=24.0 - 0.2 * i))
            w.write_msg(conns["/tf"], t, C.tf_msg(
                s, t, "map", "base_link", {"position": np.array([0.1 * i, 0.0, 0.0]),
                                           "orientation": np.array([0.0, 0.0, 0.0, 1.0])}))
    return path
