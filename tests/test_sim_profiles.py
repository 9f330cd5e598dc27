"""Episode profiles (issue 13): ``household`` unchanged, ``glimpses`` gives brief last
sightings; and the last-sighting measure itself."""

from __future__ import annotations

import hashlib
import json
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import click
import numpy as np
import pytest

from robolethe.sim import SimError, TaskRequest, load_episode_meta, simulate
from robolethe.sim.robot import J
from robolethe.sim.sightings import (
    LastSighting,
    episode_last_sightings,
    last_sightings,
    seen_moves,
    summarize,
)
from robolethe.sim.tasks import (
    CAMERA_HALF_FOV,
    PROFILES,
    UNSEEN_MARGIN,
    Plan,
    plan_episode,
    plan_events,
)

NS = 1_000_000_000

# --- planning (no rendering) ----------------------------------------------------------------


class Room:
    """A built scene for planning: models, layout, objects, TIAGo and the person."""

    def __init__(self, work: Path, n_objects: int) -> None:
        import pybullet as pb

        from robolethe.sim.assets import prepare_models
        from robolethe.sim.robot import Person, Tiago
        from robolethe.sim.scene import build_scene, object_catalogue, room_layout

        self.pb = pb
        self.layout, self.specs = room_layout(), object_catalogue(n_objects)
        self.scene = build_scene(prepare_models(work), self.layout, self.specs)
        self.tiago = Tiago(pb, self.scene.client, self.scene.robot)
        self.person = Person(pb, self.scene.client, self.scene.person)

    def plan(self, seed: int, duration: float, script: tuple[TaskRequest, ...] = (),
             profile: str = "household") -> Plan:
        return plan_episode(self.tiago, self.person, self.layout, self.specs, seed, duration,
                            script, profile=profile)

    def close(self) -> None:
        self.pb.disconnect(physicsClientId=self.scene.client)


@pytest.fixture(scope="module")
def rooms() -> Iterator[dict[int, Room]]:
    with tempfile.TemporaryDirectory() as work:
        built = {n: Room(Path(work), n) for n in (40, 23)}
        try:
            yield built
        finally:
            for room in built.values():
                room.close()


def _fingerprint(plan: Plan) -> str:
    """Digest of everything the kinematics pass reads from a plan, numbers to 1e-6."""
    digest = hashlib.sha256()

    def numbers(values: Any) -> None:
        digest.update((np.round(np.asarray(values, dtype=np.float64), 6) + 0.0).tobytes())

    digest.update(json.dumps([t.to_json() for t in plan.tasks], sort_keys=True).encode())
    numbers(plan.robot.times)
    numbers(np.stack(plan.robot.values))
    numbers(plan.person.times)
    numbers(np.stack(plan.person.values))
    for name in sorted(plan.phases):
        for phase in plan.phases[name]:
            end = "-" if phase.end is None else f"{phase.end:.6f}"
            digest.update(f"{name}:{phase.kind}:{phase.start:.6f}:{end}".encode())
            for pose in (phase.pose, phase.to_pose):
                if pose is not None:
                    numbers(pose)
            if phase.offset is not None:
                numbers(phase.offset.pos)
                numbers(phase.offset.rot)
    for name in sorted(plan.initial):
        digest.update(plan.initial[name][0].encode())
        numbers(plan.initial[name][1])
    station = plan.handover_station
    numbers([station.x, station.y, station.yaw])
    return digest.hexdigest()[:16]


#: Fingerprints of household plans computed with the planner as it was before profiles
#: existed (commit 405ebbd): (objects, seed, seconds, script) → digest.
HOUSEHOLD_BEFORE_PROFILES = [
    (40, 1, 10.0, (), "0ab8e180cd2f3291"),
    (40, 2, 120.0, (), "a60fe3b3c949a2f9"),
    (40, 1, 30.0, (TaskRequest("hand_over"),), "1254e6bf3b46f6e5"),
    (23, 3, 30.0, (TaskRequest("fetch"),), "c222628124e8db58"),
]


@pytest.mark.parametrize("n_objects, seed, duration, script, expected", HOUSEHOLD_BEFORE_PROFILES)
def test_household_plans_are_unchanged(rooms: dict[int, Room], n_objects: int, seed: int,
                                       duration: float, script: tuple[TaskRequest, ...],
                                       expected: str) -> None:
    room = rooms[n_objects]
    default = room.plan(seed, duration, script)
    assert default.profile == "household" and default.relocations == []
    assert _fingerprint(default) == expected
    assert _fingerprint(room.plan(seed, duration, script, profile="household")) == expected


def test_unknown_profiles_are_refused_naming_the_known_ones(rooms: dict[int, Room],
                                                            tmp_path: Path) -> None:
    assert PROFILES == ("household", "glimpses")
    for bad in ("glimpse", "", "Household", None):
        with pytest.raises(SimError, match="unknown episode profile.*household, glimpses"):
            rooms[40].plan(1, 5.0, profile=bad)  # type: ignore[arg-type]
    out = tmp_path / "ep"
    with pytest.raises(SimError, match="unknown episode profile 'busy'; expected one of "
                                       "household, glimpses"):
        simulate(1.0, 1, 5, out, resolution=(32, 24), progress=False, workers=1,
                 profile="busy")
    assert not out.exists()      # refused before anything was written


def test_glimpses_plans_turn_the_head_and_move_objects_more_often(rooms: dict[int, Room]
                                                                  ) -> None:
    room = rooms[40]
    for seed in (1, 2):
        household = plan_events(room.plan(seed, 60.0))
        glimpses = plan_events(room.plan(seed, 60.0, profile="glimpses"))
        assert household.saccades == 0 and household.moves_per_min == 0
        assert glimpses.head_turns_per_min >= 2 * household.head_turns_per_min
        assert glimpses.saccades_per_min >= 10
        assert glimpses.moves_per_min > household.moves_per_min
        assert glimpses.other_moves >= 2


def test_glimpses_plans_are_reproducible_and_place_objects_as_household(rooms: dict[int, Room]
                                                                        ) -> None:
    room = rooms[40]
    a, b = (room.plan(3, 60.0, profile="glimpses") for _ in range(2))
    assert _fingerprint(a) == _fingerprint(b)
    assert [r.to_json() for r in a.relocations] == [r.to_json() for r in b.relocations]
    household = room.plan(3, 10.0)
    for name, (surface, pose) in household.initial.items():
        assert a.initial[name][0] == surface
        np.testing.assert_array_equal(a.initial[name][1], pose)
    kinds = {t.kind for t in a.tasks}
    assert {"glance", "sweep"} <= kinds
    assert kinds <= {"idle", "glance", "sweep", "fetch", "hand_over"}


def test_glimpses_relocations_happen_out_of_view_and_stick(rooms: dict[int, Room]) -> None:
    """Each move by someone: a new resting pose on the destination surface from its time,
    the robot standing still then, neither end within the camera's view."""
    room = rooms[40]
    plan = room.plan(2, 90.0, profile="glimpses")
    moves = [r for r in plan.relocations if r.by == "someone"]
    assert len(moves) >= 3
    surfaces = room.layout.surfaces
    times = np.asarray(plan.robot.times)
    for move in moves:
        assert move.from_place != move.to_place
        assert surfaces[move.to_surface].place == move.to_place
        phases = plan.phases[move.object]
        arrived = [p for p in phases if p.start == move.time_s]
        assert arrived and arrived[-1].kind == "rest" and arrived[-1].pose is not None
        pose = arrived[-1].pose
        assert abs(pose[2] - surfaces[move.to_surface].z) < 1e-9
        # The robot is at a keyframe then (standing still), and it can see neither end.
        assert np.min(np.abs(times - move.time_s)) < 1e-6
        state = plan.robot.sample(np.array([move.time_s]))[0]
        room.tiago.set_state(state[:3], state[3:])
        camera = room.tiago.camera_frame()
        before = [p for p in phases if p.start < move.time_s][-1]
        assert before.kind == "rest" and before.pose is not None
        for point in (before.pose[:3], pose[:3]):
            local = camera.rot.T @ (point - camera.pos)
            outside = local[2] <= 0 or \
                abs(np.arctan2(local[0], local[2])) > CAMERA_HALF_FOV[0] + UNSEEN_MARGIN / 2 or \
                abs(np.arctan2(local[1], local[2])) > CAMERA_HALF_FOV[1] + UNSEEN_MARGIN / 2
            assert outside, (move, point)


def test_glimpses_saccades_stay_within_the_head_limits(rooms: dict[int, Room]) -> None:
    room = rooms[40]
    plan = room.plan(1, 60.0, profile="glimpses")
    values = np.stack(plan.robot.values)
    times = np.asarray(plan.robot.times)
    for joint in ("head_1_joint", "head_2_joint"):
        j = J[joint]
        q = values[:, 3 + j]
        assert (q >= room.tiago.lower[j] - 1e-9).all() and (q <= room.tiago.upper[j] + 1e-9).all()
        # Minimum-jerk peak speed per keyframe step: at most the URDF's 3 rad/s (times are
        # rounded to 0.1 ms, hence the tolerance).
        span = np.diff(times)
        moving = span > 0
        peak = 1.875 * np.abs(np.diff(q))[moving] / span[moving]
        assert 2.9 < peak.max() <= 3.0 * 1.001


# --- the last-sighting measure ----------------------------------------------------------------


def _visibility() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """10 frames at 10 Hz, 4 objects: a in runs 0-2 and 6-8 (last: 3 frames), b in the last
    frame only, c in 1-4 with a one-frame hole at 2, d never."""
    pixels = np.zeros((10, 4), dtype=np.int32)
    pixels[[0, 1, 2, 6, 7, 8], 0] = 50
    pixels[9, 1] = 3
    pixels[[1, 3, 4], 2] = 7
    times = np.arange(10, dtype=np.int64) * (NS // 10)
    return pixels, times, ["a", "b", "c", "d"]


def test_last_sightings_of_a_hand_made_episode() -> None:
    pixels, times, names = _visibility()
    found = last_sightings(pixels, times, names)
    assert found == [
        LastSighting("a", 3, 0.3, 6 * NS // 10, 8 * NS // 10),
        LastSighting("b", 1, 0.1, 9 * NS // 10, 9 * NS // 10),
        LastSighting("c", 2, 0.2, 3 * NS // 10, 4 * NS // 10),
        LastSighting("d", 0, 0.0, None, None),
    ]
    # Before t = 0.7 s: a's last run is cut at frame 7; b and c as of then.
    cut = last_sightings(pixels, times, names, before_ns=7 * NS // 10)
    assert [(s.frames, s.last_ns) for s in cut] == [(2, 7 * NS // 10), (0, None),
                                                    (2, 4 * NS // 10), (0, None)]
    # Before the first frame nothing has been seen yet.
    assert all(not s.seen for s in last_sightings(pixels, times, names, before_ns=-1))
    # A pixel threshold: b (3 px) no longer counts; c's frames have 7 px.
    assert [s.frames for s in last_sightings(pixels, times, names, min_pixels=5)] == [3, 0, 2, 0]
    # Bridging a one-frame hole joins c's runs 1 and 3-4; a's 3-frame hole stays a gap.
    bridged = last_sightings(pixels, times, names, max_gap=1)
    assert [(s.frames, s.first_ns) for s in bridged][:3] == [(3, 6 * NS // 10),
                                                             (1, 9 * NS // 10),
                                                             (4, 1 * NS // 10)]
    assert last_sightings(pixels, times, names, max_gap=3)[0].frames == 9


def test_summary_of_last_sightings() -> None:
    pixels, times, names = _visibility()
    summary = summarize(last_sightings(pixels, times, names), short_s=0.25)
    # Seen: a 0.3 s, b 0.1 s, c 0.2 s.
    assert summary.objects == 4 and summary.seen == 3
    assert summary.median_s == pytest.approx(0.2)
    assert summary.p10_s == pytest.approx(0.12)
    assert summary.p90_s == pytest.approx(0.28)
    assert summary.share_short == pytest.approx(2 / 3)
    assert summary.median_frames == 2
    assert summarize([]).to_json()["median_s"] is None


def test_bad_visibility_input_is_refused() -> None:
    pixels, times, names = _visibility()
    with pytest.raises(SimError, match="shape"):
        last_sightings(pixels[:, :3], times, names)
    with pytest.raises(SimError, match="increasing"):
        last_sightings(pixels, times[::-1].copy(), names)
    with pytest.raises(SimError, match="min_pixels"):
        last_sightings(pixels, times, names, min_pixels=0)


def test_seen_moves_counts_sightings_somewhere_new() -> None:
    pixels, _, names = _visibility()
    poses = np.zeros((10, 4, 7))
    poses[5:, 0, 0] = 2.0          # a moves 2 m while unseen (frames 3-5), seen there at 6
    poses[4, 2, 1] = 0.3           # c shifts 0.3 m: under the 0.5 m threshold
    assert seen_moves(pixels, poses, names) == {"a": 1, "b": 0, "c": 0, "d": 0}


# --- one tiny render --------------------------------------------------------------------------


def test_a_glimpses_episode_records_its_profile(tmp_path: Path) -> None:
    out = simulate(3.0, 1, 12, tmp_path / "ep", resolution=(32, 24), progress=False,
                   workers=1, contact_sheet=False, profile="glimpses")
    meta = load_episode_meta(out)
    assert meta["profile"] == "glimpses"
    assert isinstance(meta["relocations"], list)
    assert meta["tasks"][0]["kind"] == "idle"
    found = episode_last_sightings(out)
    assert len(found) == 12
    assert all(s.frames * (NS // 30) / NS == pytest.approx(s.seconds, abs=1e-3) for s in found)


def test_cli_profile_choices_match_the_planner() -> None:
    from robolethe.sim.cli import simulate_cmd
    from robolethe.sim.tasks import PROFILES

    option = next(p for p in simulate_cmd.params if p.name == "profile")
    assert isinstance(option.type, click.Choice)
    assert tuple(option.type.choices) == tuple(PROFILES)
