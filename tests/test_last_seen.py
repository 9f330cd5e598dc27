"""Where did I last see X? (robolethe.recall.last_seen, `robolethe last-seen`): the newest kept
camera frame whose names include X, at or before a time, and where the robot was then, from
any memory whose frames carry names."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from helpers import EPOCH_CAMERA, EPOCH_POSE, EPOCH_T0, build_epoch_memory, epoch_labels
from robolethe import Memory, open_ltm
from robolethe.cli import cli
from robolethe.filters.sightings import labels_of
from robolethe.recall import last_seen, pose_entity, seen_names

S = 1_000_000_000
SIM_CAMERA = "Vision/ImageRGB/head_camera/rgb"
SIM_POSE = "RobotState/Localization/tiago/global_pose"


@pytest.fixture(scope="module")
def epoch_ltm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_epoch_memory(tmp_path_factory.mktemp("last-seen") / "epoch.ltm")


def brute_force(ltm: Path, name: str, at_ns: int) -> int | None:
    """The answer read the long way: every kept frame, with its data."""
    with open_ltm(ltm) as r:
        hits = [s.time_ns for s in r.range(EPOCH_CAMERA, 0, at_ns)
                if name in labels_of(s["labels"])]
    return hits[-1] if hits else None


@pytest.mark.parametrize("name", ["cup", "plate"])
@pytest.mark.parametrize("after_s", [0.0, 0.95, 1.5, 2.5, 3.2, 10.0])
def test_the_newest_kept_frame_naming_it_at_or_before_t(epoch_ltm: Path, name: str,
                                                       after_s: float) -> None:
    at = EPOCH_T0 + round(after_s * S)
    want = brute_force(epoch_ltm, name, at)
    with open_ltm(epoch_ltm) as r:
        got = last_seen(r, name, at)
    if want is None:
        assert got is None
        return
    assert got is not None and got.time_ns == want and str(got.camera) == EPOCH_CAMERA
    assert name in got.names
    # where the robot was: the pose at that time (driving along x at 0.5 m/s)
    assert got.pose is not None and str(got.pose.id) == EPOCH_POSE
    assert got.pose.time_ns == want  # the pose is stored at the frame's own time
    assert got.position == pytest.approx((0.5 * (want - EPOCH_T0) / S, 1.0, 0.0))
    assert got.orientation == pytest.approx((0.0, 0.0, 0.0, 1.0))


def test_names_are_kept_by_sightings_where_the_filters_forget(epoch_ltm: Path) -> None:
    """The cup is last offered at frame 19 (1.9 s); sightings keeps a view of it at most
    min_interval_s = 1 s older than that, though the frames barely change."""
    with open_ltm(epoch_ltm) as r:
        got = last_seen(r, "cup")
        kept_for_sightings = [row for row in r.ledger(EPOCH_CAMERA)
                              if row.mechanism == "sightings"]
    assert got is not None and EPOCH_T0 + 19 * S // 10 - got.time_ns <= S
    assert kept_for_sightings  # the ledger says which frames sightings kept


def test_seen_names_and_the_pose_entity(epoch_ltm: Path) -> None:
    with open_ltm(epoch_ltm) as r:
        names = seen_names(r)
        assert list(names) == ["cup", "plate"]
        assert names["plate"] == r.latest(EPOCH_CAMERA, with_data=False).time_ns
        assert seen_names(r, EPOCH_T0 + S) == {"cup": last_seen(r, "cup", EPOCH_T0 + S).time_ns}
        assert str(pose_entity(r)) == EPOCH_POSE
        assert last_seen(r, "cup", pose=None).pose is None
        with_data = last_seen(r, "cup", with_data=True)
        assert with_data.frame["image"].shape == (48, 64, 3)
        assert with_data.frame["labels"] == "cup"


def test_a_live_memory_answers_from_working_memory_and_the_ltm(tmp_path: Path) -> None:
    """A Memory's frames still in working memory are searched too, before the LTM's."""
    with Memory(tmp_path / "live.ltm", policy="none", capacity=10) as mem:
        for i in range(30):
            t = EPOCH_T0 + i * S // 10
            mem.commit(EPOCH_CAMERA, t, {"image": np.full((8, 8), i, np.uint8),
                                         "labels": epoch_labels(i) if i != 25 else "cup"})
            mem.commit(EPOCH_POSE, t, {"pose": np.array([float(i), 0.0, 0.0])})
        got = last_seen(mem, "cup")
        assert got is not None and got.time_ns == EPOCH_T0 + 25 * S // 10  # in working memory
        assert got.position == pytest.approx((25.0, 0.0, 0.0))
        older = last_seen(mem, "cup", EPOCH_T0 + 2 * S)
        assert older is not None and older.time_ns == EPOCH_T0 + 19 * S // 10  # in the LTM
        assert last_seen(mem, "plate", EPOCH_T0 + 2 * S) is None


def test_a_simulated_episode_replayed_with_the_sightings_preset_carries_names(
        tmp_path: Path) -> None:
    """The simulator's layout (the evaluation replays frames with their detector's names
    through sightings-budget-1pct): the global pose is found by itself."""
    with Memory(tmp_path / "sim.ltm", policy="sightings-budget-1pct") as mem:
        for i in range(60):
            t = i * S // 30
            mem.commit(SIM_POSE, t, {"pose": np.array([0.01 * i, 2.0, 0.5])})
            img = np.full((24, 32, 3), 100, np.uint8)
            mem.commit(SIM_CAMERA, t, {"image": img,
                                       "labels": "red_cup" if 10 <= i < 12 else ""})
    with open_ltm(tmp_path / "sim.ltm") as r:
        got = last_seen(r, "red_cup")
        assert got is not None and got.time_ns in (10 * S // 30, 11 * S // 30)
        assert str(got.pose.id) == SIM_POSE
        kept = r.at_or_before(SIM_POSE, got.time_ns)  # the newest pose the policy kept
        assert got.pose.time_ns == kept.time_ns
        assert got.position == pytest.approx((kept["pose"][0], 2.0, 0.0))


# --- the command ------------------------------------------------------------------------------


def run(*args: str) -> object:
    return CliRunner().invoke(cli, ["last-seen", *args])


def test_the_command_answers_in_words_and_json(epoch_ltm: Path) -> None:
    with open_ltm(epoch_ltm) as r:
        want = last_seen(r, "cup", EPOCH_T0 + 3 * S // 2)
    assert want is not None
    out = run(str(epoch_ltm), "cup", "--at", "+1.5s")
    assert out.exit_code == 0, out.output
    assert f"{EPOCH_CAMERA}@{want.time_ns}" in out.output
    assert "UTC" in out.output and f"{EPOCH_POSE}@{want.pose.time_ns}" in out.output
    got = json.loads(run(str(epoch_ltm), "cup", "--at", "+1.5s", "--json").output)
    assert got == want.to_json()
    assert got["time_ns"] == want.time_ns and got["pose"]["position"][1] == 1.0


def test_the_command_says_what_the_frames_name_when_nothing_matches(epoch_ltm: Path) -> None:
    out = run(str(epoch_ltm), "fork")
    assert out.exit_code == 1
    assert "fork: no kept frame names it; the frames name: cup, plate" in out.output
    early = run(str(epoch_ltm), "plate", "--at", "+0.5s")
    assert early.exit_code == 1 and "the frames name: cup" in early.output


def test_the_command_refuses_an_entity_the_ltm_lacks(epoch_ltm: Path) -> None:
    out = run(str(epoch_ltm), "cup", "--camera", "Vision/ImageRGB/nope/rgb")
    assert out.exit_code == 2 and "holds no entity Vision/ImageRGB/nope/rgb" in out.output
    out = run(str(epoch_ltm), "cup", "--pose", "RobotState/Localization/nope/pose")
    assert out.exit_code == 2 and out.output.startswith("error: ")
