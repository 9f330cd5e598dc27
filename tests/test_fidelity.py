"""`robolethe fidelity`: for each forgotten snapshot, its distance to the kept stand-in.

Checked against the plain NumPy definitions on recordings whose answers are known, and end
to end on the generated robot bag through `replay --fidelity`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from helpers import CAMERA, Built
from robolethe import Memory, open_ltm
from robolethe.cli import cli
from robolethe.filters.distance import reference_distance
from robolethe.io import BagError
from robolethe.judge.fidelity import fidelity
from robolethe.judge.replay import replay

T0 = 1_765_000_000_000_000_000
IMG = "Vision/ImageMono/cam/image"
POSE = "RobotState/Localization/robot/pose"
FULL = "RobotState/Localization/robot/pose3d"
STEP = 100_000_000  # 10 Hz


def _frames() -> list[np.ndarray]:
    rng = np.random.default_rng(5)
    base = rng.integers(0, 200, (16, 16), dtype=np.uint8)
    return [(base + 5 * i).astype(np.uint8) for i in range(10)]


def _pose(i: int) -> np.ndarray:
    return np.array([0.1 * i, 0.05 * i, wrap(0.4 * i)])  # straight line, turning


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _write(path: Path, keep: set[int]) -> None:
    with Memory(path) as mem:
        for i, img in enumerate(_frames()):
            if i in keep:
                mem.commit(IMG, T0 + i * STEP, {"image": img})
        for i in range(10):
            if i in keep:
                mem.commit(POSE, T0 + i * STEP, {"pose": _pose(i)})
                yaw = 0.4 * i
                mem.commit(FULL, T0 + i * STEP, {
                    "position": np.array([0.1 * i, 0.0, 0.2]),
                    "orientation": np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])})


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("fid")
    _write(folder / "raw.ltm", set(range(10)))
    _write(folder / "kept.ltm", {2, 5, 9})  # 0 and 1 have no stand-in
    return folder / "raw.ltm", folder / "kept.ltm"


def test_image_distances_are_those_to_the_kept_frame_at_or_before(pair: tuple[Path, Path]
                                                                  ) -> None:
    report = fidelity(*pair)
    cam = report.entity(IMG)
    assert (cam.kind, cam.recorded, cam.kept, cam.forgotten, cam.no_standin) == (
        "image", 10, 3, 7, 2)
    frames = _frames()
    standin = {3: 2, 4: 2, 6: 5, 7: 5, 8: 5}
    mse = [reference_distance("mse", frames[i], frames[j]) for i, j in standin.items()]
    cos = [reference_distance("cosine", frames[i], frames[j]) for i, j in standin.items()]
    assert cam.standin["mse"].count == 5
    assert cam.standin["mse"].median == pytest.approx(np.median(mse))
    assert cam.standin["mse"].p95 == pytest.approx(np.percentile(mse, 95))
    assert cam.standin["mse"].max == pytest.approx(max(mse))
    assert cam.standin["cosine"].max == pytest.approx(max(cos), abs=1e-9)
    # how stale the answer is: 3 and 4 get frame 2 (0.1 s, 0.2 s), 6, 7, 8 get frame 5
    ages = [0.1, 0.2, 0.1, 0.2, 0.3]
    assert cam.standin["age"].max == pytest.approx(max(ages))
    assert cam.standin["age"].median == pytest.approx(np.median(ages))


def test_pose_errors_and_the_interpolated_trajectory(pair: tuple[Path, Path]) -> None:
    report = fidelity(*pair)
    pose = report.entity(POSE)
    assert pose.kind == "pose" and pose.forgotten == 7
    standin = {3: 2, 4: 2, 6: 5, 7: 5, 8: 5}
    pos = [math.hypot(*(_pose(i)[:2] - _pose(j)[:2])) for i, j in standin.items()]
    yaw = [abs(wrap(0.4 * (i - j))) for i, j in standin.items()]
    assert pose.standin["position"].max == pytest.approx(max(pos))
    assert pose.standin["yaw"].median == pytest.approx(np.median(yaw))
    # the robot drives a straight line: kept poses interpolated are exact from 2 on, and
    # 0 and 1 are held at the first kept pose
    hold = [math.hypot(*(_pose(i)[:2] - _pose(2)[:2])) for i in (0, 1)]
    assert pose.trajectory["position"].count == 10
    assert pose.trajectory["position"].max == pytest.approx(max(hold))
    assert np.isclose(pose.trajectory["position"].median, 0.0, atol=1e-12)
    # yaw turns 0.4 rad per step: interpolated on the circle, exact between kept poses
    assert pose.trajectory["yaw"].median == pytest.approx(0.0, abs=1e-9)
    # the full layout (position + quaternion): yaw from the quaternion
    full = report.entity(FULL)
    assert full.kind == "pose"
    assert full.standin["yaw"].max == pytest.approx(max(yaw))
    assert full.standin["position"].max == pytest.approx(0.3)  # frame 8 against frame 5


def test_nothing_forgotten_means_no_distances(pair: tuple[Path, Path]) -> None:
    raw, _ = pair
    report = fidelity(raw, raw)
    assert all(e.forgotten == 0 and not e.standin for e in report.entities)
    assert "nothing forgotten" in report.summary()


def _kept_is_an_ltm(path: Path) -> bool:
    with open_ltm(path) as store:
        return store.count(IMG) == 3


def test_replay_with_fidelity_on_a_bag(robot_bag: Built, tmp_path: Path) -> None:
    bag = robot_bag(tmp_path / "robot.mcap")
    report = replay(bag, tmp_path / "kept.ltm", "table1-6", fidelity=True)
    assert report.fidelity is not None
    cam = report.fidelity.entity(CAMERA)
    stored = next(e.stored for e in report.entities if e.entity == CAMERA)
    assert (cam.recorded, cam.kept, cam.forgotten) == (90, stored, 90 - stored)
    assert cam.standin["mse"].count == cam.forgotten  # the first frame is always kept
    assert 0 < cam.standin["mse"].median <= cam.standin["mse"].p95 <= cam.standin["mse"].max
    pose = report.fidelity.entity("RobotState/Localization/ros/robot_pose")
    assert pose.trajectory["position"].p95 is not None
    # fidelity of the same files from the command line gives the same numbers
    again = fidelity(bag, tmp_path / "kept.ltm")
    assert again.entity(CAMERA).standin == cam.standin
    # with a bag decoded once, the recorded bytes are exact
    assert all(e.exact for e in report.entities)


def test_cli_fidelity_json_and_errors(pair: tuple[Path, Path], tmp_path: Path) -> None:
    raw, kept = pair
    runner = CliRunner()
    result = runner.invoke(cli, ["fidelity", str(raw), str(kept), "--json",
                                 str(tmp_path / "f.json"), "-q"])
    assert result.exit_code == 0, result.output
    assert result.exception is None
    assert "position (m)" in result.output and "no stand-in" in result.output
    doc = json.loads((tmp_path / "f.json").read_text())
    entry = next(e for e in doc["entities"] if e["entity"] == IMG)
    assert entry["forgotten"] == 7 and entry["units"]["mse"].startswith("pixel value²")
    only = runner.invoke(cli, ["fidelity", str(raw), str(kept), "--entity", "RobotState", "-q"])
    assert only.exit_code == 0 and IMG not in only.output and POSE in only.output
    other = tmp_path / "other.ltm"
    with Memory(other) as mem:
        mem.commit("Vision/ImageRGB/x/y", T0, {"image": np.zeros((8, 8, 3), np.uint8)})
    for args in ([str(raw), str(other)], [str(raw), str(tmp_path / "missing.ltm")],
                 [str(raw), str(kept), "--entity", "Nothing"],
                 [str(raw), str(kept), "--json", str(kept)]):  # never over an input
        bad = runner.invoke(cli, ["fidelity", *args, "-q"])
        assert bad.exit_code == 2, bad.output
        assert isinstance(bad.exception, SystemExit)
        assert bad.output.startswith("error:") and bad.output.count("\n") == 1
    assert _kept_is_an_ltm(kept)
    with pytest.raises(BagError, match="none of the entities"):
        fidelity(raw, other)


def test_raw_messages_get_only_the_stand_in_age(tmp_path: Path) -> None:
    raw = "Raw/Unknown/ros/battery_level"
    for name, keep in (("all.ltm", range(6)), ("some.ltm", (0, 3))):
        with Memory(tmp_path / name) as mem:
            for i in keep:
                mem.commit(raw, T0 + i * STEP, {"raw": f"AAAA{i}", "nbytes": 5})
    report = fidelity(tmp_path / "all.ltm", tmp_path / "some.ltm")
    e = report.entity(raw)
    assert e.kind == "other" and e.forgotten == 4
    assert list(e.standin) == ["age"]
    assert e.standin["age"].max == pytest.approx(0.2)  # 1, 2 answered by 0; 4, 5 by 3


def test_kept_frames_stored_lossy_are_measured_against_the_recording(robot_bag: Built,
                                                                   tmp_path: Path) -> None:
    bag = robot_bag(tmp_path / "robot.mcap")
    policy = tmp_path / "lossy.toml"
    policy.write_text('name = "lossy"\n[[rule]]\nmatch = "Vision"\n'
                      "[rule.online.similarity]\nd_min = 50\nn = 1\n"
                      '[rule.offline.tiers]\nlossy_after = "1 s"\ncodec = "jpeg"\n'
                      "quality = 30\n")
    report = replay(bag, tmp_path / "kept.ltm", policy, fidelity=True)
    assert report.fidelity is not None
    cam = report.fidelity.entity(CAMERA)
    lossy = cam.not_as_recorded["mse"]
    # frames older than 1 s at the end (2 of the 3 s) are JPEG q30: not what was recorded
    assert 0 < lossy.count < cam.kept
    assert lossy.median is not None and lossy.median > 0
    assert "kept lossy/latent MSE" in report.fidelity.summary()


def test_fidelity_of_what_filter_wrote(robot_bag: Built, tmp_path: Path) -> None:
    from robolethe.io import filter_bag

    bag = robot_bag(tmp_path / "robot.mcap")
    done = filter_bag(bag, tmp_path / "small.mcap", "table1-6")
    report = fidelity(bag, tmp_path / "small.mcap")
    cam = report.entity(CAMERA)
    assert cam.kept == done.topics["/camera/image_raw"].written
    assert cam.forgotten == 90 - cam.kept and cam.standin["mse"].count == cam.forgotten
