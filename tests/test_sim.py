"""The simulated household episode generator (issue 3)."""

from __future__ import annotations

import colorsys
import hashlib
import tempfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from robolethe import Policy, open_ltm
from robolethe.cli import cli
from robolethe.eval.experiment import replay_stream
from robolethe.sim import (
    JOINTS_ID,
    POSE_ID,
    VISION_ID,
    SimError,
    TaskRequest,
    iter_episode,
    load_episode_meta,
    load_ground_truth,
    simulate,
)
from robolethe.sim.kinematics import HELD_BY_ROBOT, run_kinematics
from robolethe.sim.robot import JOINT_NAMES, Frame, matrix_from_quaternion

DURATION = 8.0
RESOLUTION = (160, 120)
#: Drive from the dock to the coffee table and watch it: objects at several distances.
SCRIPT = [TaskRequest("observe", place="coffee_table", seconds=2.0)]


def _frame_hashes(episode: Path) -> list[str]:
    with open_ltm(episode / "raw.ltm") as ltm:
        return [hashlib.sha256(s["image"].tobytes()).hexdigest()
                for s in ltm.iter_forward(VISION_ID)]


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("sim")
    out = {}
    for name, workers in (("two_workers", 2), ("one_worker", 1)):
        out[name] = simulate(DURATION, 7, 40, root / name, resolution=RESOLUTION,
                             progress=False, workers=workers, script=SCRIPT)
    return out


@pytest.fixture(scope="module")
def episode(episodes: dict[str, Path]) -> Path:
    return episodes["two_workers"]


def test_same_seed_gives_the_same_frames_whatever_the_workers(episodes: dict[str, Path]) -> None:
    a, b = (_frame_hashes(p) for p in episodes.values())
    assert len(a) == int(DURATION * 30)
    assert a == b
    gt_a, gt_b = (load_ground_truth(p) for p in episodes.values())
    for key in gt_a:
        np.testing.assert_array_equal(gt_a[key], gt_b[key], err_msg=key)
    # Not trivially equal: the robot moves, so frames change.
    assert len(set(a)) > len(a) // 4


def test_different_seeds_place_objects_differently(tmp_path: Path) -> None:
    a = simulate(0.1, 1, 40, tmp_path / "a", resolution=(32, 24), progress=False, workers=1,
                 contact_sheet=False)
    b = simulate(0.1, 2, 40, tmp_path / "b", resolution=(32, 24), progress=False, workers=1,
                 contact_sheet=False)
    poses_a = load_ground_truth(a)["object_poses"][0]
    poses_b = load_ground_truth(b)["object_poses"][0]
    assert np.abs(poses_a - poses_b).max() > 0.1


def test_rates_and_times(episode: Path) -> None:
    with open_ltm(episode / "raw.ltm") as ltm:
        assert sorted(str(e) for e in ltm.entities()) == sorted([VISION_ID, POSE_ID, JOINTS_ID])
        frames, poses, joints = (ltm.times(e) for e in (VISION_ID, POSE_ID, JOINTS_ID))
        first = next(ltm.iter_forward(JOINTS_ID))
        image = next(ltm.iter_forward(VISION_ID))["image"]
    assert frames[0] == poses[0] == 0
    assert len(frames) == 30 * DURATION and len(poses) == len(joints) == 100 * DURATION
    assert set(np.diff(frames)) <= {33_333_333, 33_333_334}
    assert set(np.diff(poses)) == {10_000_000}
    np.testing.assert_array_equal(poses, joints)
    assert image.shape == (RESOLUTION[1], RESOLUTION[0], 3) and image.dtype == np.uint8
    assert first["positions"].shape == (len(JOINT_NAMES),)
    assert first["positions"].dtype == np.float64
    meta = load_episode_meta(episode)
    assert meta["joint_names"] == list(JOINT_NAMES)
    assert meta["rates_hz"] == {VISION_ID: 30, POSE_ID: 100, JOINTS_ID: 100}
    assert meta["seed"] == 7 and meta["resolution"] == list(RESOLUTION)


def test_the_robot_drives_and_its_pose_is_recorded(episode: Path) -> None:
    with open_ltm(episode / "raw.ltm") as ltm:
        poses = np.stack([s["pose"] for s in ltm.iter_forward(POSE_ID)])
    meta = load_episode_meta(episode)
    dock = meta["places"]["dock"]["stations"][0]
    np.testing.assert_allclose(poses[0], dock, atol=1e-9)
    step = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
    assert step.max() < 0.6 * 0.01 + 1e-9       # never faster than 0.6 m/s
    assert np.linalg.norm(poses[-1, :2] - poses[0, :2]) > 0.5
    assert np.all(np.abs(poses[:, 2]) <= np.pi)


@pytest.mark.slow
def test_a_carried_object_moves_with_the_hand() -> None:
    """Plan a fetch (kinematics only, no rendering) and follow the object."""
    import pybullet as pb

    from robolethe.sim.assets import prepare_models
    from robolethe.sim.robot import Person, Tiago
    from robolethe.sim.scene import build_scene, object_catalogue, room_layout
    from robolethe.sim.tasks import plan_episode

    specs, layout = object_catalogue(23), room_layout()
    with tempfile.TemporaryDirectory() as work:
        scene = build_scene(prepare_models(Path(work)), layout, specs)
        try:
            tiago = Tiago(pb, scene.client, scene.robot)
            person = Person(pb, scene.client, scene.person)
            plan = plan_episode(tiago, person, layout, specs, seed=3, duration=90.0,
                                script=[TaskRequest("fetch")])
            names = [s.name for s in specs]
            fetch = plan.tasks[0]
            assert fetch.kind == "fetch" and fetch.from_place != fetch.to_place
            kin = run_kinematics(plan, tiago, person, names)
            k = names.index(fetch.object)
            held = np.flatnonzero(kin.holder[:, k] == HELD_BY_ROBOT)
            assert len(held) > 30
            start, end = kin.object_poses[0, k, :3], kin.object_poses[held[-1] + 1, k, :3]
            assert np.linalg.norm(end - start) > 0.5
            # While carried the object keeps its place in the hand: a rigid grasp.
            offsets = []
            for f in held[:: max(1, len(held) // 20)]:
                tiago.set_state(kin.frame_pose[f], kin.frame_joints[f])
                hand = tiago.grasp_frame()
                obj = Frame(kin.object_poses[f, k, :3],
                            matrix_from_quaternion(kin.object_poses[f, k, 3:]))
                offsets.append(hand.inverse().compose(obj).pos)
            assert np.ptp(np.array(offsets), axis=0).max() < 1e-6
            # Put down upright on the destination surface, and it stays there.
            after = kin.object_poses[held[-1] + 1:, k]
            assert np.allclose(after, after[0])
            np.testing.assert_allclose(after[0, 3:5], 0.0, atol=1e-9)
            surface_z = {s.z for s in layout.surfaces.values()
                         if s.place == fetch.to_place}
            assert min(abs(after[0, 2] - z) for z in surface_z) < 1e-9
        finally:
            pb.disconnect(physicsClientId=scene.client)


def test_visibility_is_consistent_with_object_poses(episode: Path) -> None:
    gt = load_ground_truth(episode)
    meta = load_episode_meta(episode)
    heights = np.array([o["height_m"] for o in meta["objects"]])
    radii = np.array([o["footprint_radius_m"] for o in meta["objects"]])
    K = gt["intrinsics"]
    width, height = meta["resolution"]
    visible = gt["visible_pixels"]
    assert visible.shape == (int(DURATION * 30), 40)
    assert (visible > 0).any(axis=0).sum() >= 5          # several objects seen
    for f in range(0, len(visible), 3):
        cam = gt["camera_poses"][f]
        rot = matrix_from_quaternion(cam[3:])
        centres = gt["object_poses"][f, :, :3] + np.c_[np.zeros((40, 2)), heights / 2]
        local = (centres - cam[:3]) @ rot                 # camera frame: z forward
        u = K[0, 0] * local[:, 0] / local[:, 2] + K[0, 2]
        v = K[1, 1] * local[:, 1] / local[:, 2] + K[1, 2]
        extent = np.hypot(radii, heights / 2)             # bounding sphere radius
        margin = K[0, 0] * extent / np.maximum(local[:, 2], 1e-3) + 2
        for k in np.flatnonzero(visible[f]):
            assert local[k, 2] > 0, "visible objects are in front of the camera"
            x0, y0, x1, y1 = gt["bbox"][f, k]
            assert x0 - margin[k] <= u[k] <= x1 + margin[k]
            assert y0 - margin[k] <= v[k] <= y1 + margin[k]
        outside = (local[:, 2] < -extent) | (u < -margin) | (u > width - 1 + margin) | \
            (v < -margin) | (v > height - 1 + margin)
        assert not (visible[f][outside] > 0).any(), "objects out of view have no pixels"


def test_replay_yields_exactly_the_recorded_snapshots_in_time_order(episode: Path,
                                                                     tmp_path: Path) -> None:
    stream = list(iter_episode(episode))
    times = [s.time_ns for _, s in stream]
    assert times == sorted(times)
    with open_ltm(episode / "raw.ltm") as ltm:
        recorded = {str(e): [(s.time_ns, s.fields) for s in ltm.iter_forward(e)]
                    for e in ltm.entities()}
    assert len(stream) == sum(len(v) for v in recorded.values())
    by_entity: dict[str, list] = {}
    for eid, snap in stream:
        by_entity.setdefault(eid, []).append((snap.time_ns, snap.fields))
    for eid, snaps in recorded.items():
        assert [t for t, _ in by_entity[eid]] == [t for t, _ in snaps]
    seconds = replay_stream(iter_episode(episode), tmp_path / "replayed.ltm", Policy.load("none"))
    assert seconds >= 0
    with open_ltm(tmp_path / "replayed.ltm") as ltm:
        assert sum(ltm.count(e) for e in ltm.entities()) == len(stream)
        for eid, snaps in recorded.items():
            again = list(ltm.iter_forward(eid))
            assert [s.time_ns for s in again] == [t for t, _ in snaps]
            for s, (_, fields) in zip(again[:: 25], snaps[:: 25], strict=True):
                for name, value in fields.items():
                    np.testing.assert_array_equal(s[name], value)


def test_ground_truth_stays_outside_the_memory(episode: Path) -> None:
    # The memory holds what the robot senses, nothing more: object poses, visibility and
    # boxes live in ground_truth.npz only.
    with open_ltm(episode / "raw.ltm") as ltm:
        fields = {str(e): set(ltm.schema(e)) for e in ltm.entities()}
    assert fields == {"Vision/ImageRGB/head_camera/rgb": {"image"},
                      "RobotState/Localization/tiago/global_pose": {"pose"},
                      "RobotState/Proprioception/tiago/joints": {"positions"}}
    assert (episode / "ground_truth.npz").is_file()
    assert (episode / "contact_sheet.png").stat().st_size > 1000


def test_catalogue_objects_are_distinct_and_the_room_is_muted() -> None:
    from robolethe.sim.scene import object_catalogue, room_layout

    specs = object_catalogue(40)
    assert len({s.name for s in specs}) == 40
    assert len({frozenset((s.primary, s.secondary)) for s in specs}) == 40
    assert all(s.primary != s.secondary for s in specs)
    assert [s.name for s in object_catalogue(23)] == [s.name for s in specs[:23]]
    for s in specs:
        assert colorsys.rgb_to_hsv(*s.primary_rgba[:3])[1] > 0.8
        assert 0.05 <= s.height <= 0.3          # household size
    for block in room_layout().blocks:
        assert colorsys.rgb_to_hsv(*block.rgba[:3])[1] < 0.3


def test_bad_input_is_refused_clearly(tmp_path: Path) -> None:
    for kwargs in ({"n_objects": 0}, {"n_objects": 41}, {"duration_s": -1.0},
                   {"seed": -3}, {"resolution": (4, 4)}):
        args = {"duration_s": 1.0, "seed": 1, "n_objects": 40, "out_dir": tmp_path / "x"}
        args.update(kwargs)
        with pytest.raises(SimError):
            simulate(**args, progress=False)  # type: ignore[arg-type]
    for request in (TaskRequest("dance"), TaskRequest("observe", place="moon"),
                    TaskRequest("fetch", object="unicorn")):
        with pytest.raises(SimError, match="dance|moon|unicorn"):
            simulate(0.1, 1, 40, tmp_path / "s", resolution=(32, 24), progress=False,
                     workers=1, script=[request], force=True)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "something").write_text("x")
    with pytest.raises(SimError, match="not empty"):
        simulate(1.0, 1, 40, tmp_path / "full", progress=False)
    runner = CliRunner()
    result = runner.invoke(cli, ["simulate", "-o", str(tmp_path / "y"), "--objects", "41"])
    assert result.exit_code == 2 and "1<=x<=40" in result.output
    result = runner.invoke(cli, ["simulate", "-o", str(tmp_path / "full"), "-d", "1"])
    assert result.exit_code == 2 and "--force" in result.output
    result = runner.invoke(cli, ["preview", str(tmp_path / "full")])
    assert result.exit_code == 2 and "no episode" in result.output


def test_cli_simulate_and_preview(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "ep"
    result = runner.invoke(cli, ["simulate", "-d", "0.5", "-s", "4", "-n", "23", "-o", str(out),
                                 "-r", "48x36", "-j", "1", "-q", "--no-preview"])
    assert result.exit_code == 0, result.output
    assert not (out / "contact_sheet.png").exists()
    assert load_episode_meta(out)["n_objects"] == 23
    result = runner.invoke(cli, ["preview", str(out), "-n", "4", "-c", "2"])
    assert result.exit_code == 0, result.output
    assert (out / "contact_sheet.png").is_file()
    result = runner.invoke(cli, ["simulate", "-d", "0.2", "-o", str(out), "-r", "48x36",
                                 "-j", "1", "-q", "--force"])
    assert result.exit_code == 0, result.output
