"""Scripted household tasks → a motion plan (robot and person keyframes, object phases).

The planner plays a household robot's day in fast-forward: it looks over the furniture,
fetches objects and puts them elsewhere, hands objects to a person, watches scenes and
idles at its dock. Every choice is drawn from the episode's seeded generator, and every
motion is computed with the same kinematic model the renderer uses, so an episode is a pure
function of (seed, duration, objects, script).

Motions are keyframes joined by minimum-jerk interpolation (smooth starts and stops, like a
real controller's trajectories). Objects are either resting, held (attached to TIAGo's
grasping frame or the person's palm with a fixed offset), or moving along a short arc (the
person putting something down).

Episode profiles (:data:`PROFILES`) choose the task mix after the scripted tasks:

``household`` (the default; the paper's episodes)
    a start-up pause, a slow tour that looks over every place, then mostly fetches, long
    observations and idling: an object's last sighting usually lasts seconds.
``glimpses``
    built so that the last sighting of an object is often a few frames: a short pause, a
    quick tour, then mostly *glances* (the robot stops beside a place, not facing it, and
    flicks its head at it for a fraction of a second, so objects show at the image's edge)
    and *sweeps* (one fast head stroke across a place, so objects pass through the view),
    at places it visited before (revisits) from any of their stations, with fetches in
    between. Between tasks, somebody else in the home (not rendered) often moves an object
    the camera cannot see at that moment to another place, and the person puts down what
    they hold: an object's last-seen place changes several times per episode. Both moves
    are listed in :attr:`Plan.relocations`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robolethe.geometry import wrap_angle
from robolethe.sim.errors import SimError
from robolethe.sim.navigation import NavGrid
from robolethe.sim.robot import (
    ARM,
    ARM_TUCKED,
    HAND,
    HAND_CLOSED,
    HAND_OPEN,
    JOINT_NAMES,
    PERSON_ARM,
    Frame,
    J,
    Person,
    Tiago,
    grasp_rotation,
    matrix_from_quaternion,
)
from robolethe.sim.scene import (
    Layout,
    ObjectSpec,
    Place,
    Station,
    Surface,
    free_spot,
    initial_placement,
    placed_on,
    upright_pose,
)

#: Task kinds, as recorded in the episode's task list (``glance`` and ``sweep``: the
#: ``glimpses`` profile's brief looks; any profile's script may ask for them).
TASK_KINDS = ("idle", "look_over", "observe", "fetch", "hand_over", "patrol", "glance",
              "sweep")
#: Episode profiles: the task mix after the scripted tasks (see the module's docstring).
PROFILES = ("household", "glimpses")
#: The mix of tasks after the initial tour: fetching dominates, as in the paper's episodes.
TASK_BAG = ("fetch", "fetch", "fetch", "hand_over", "observe", "observe", "idle", "look_over",
            "patrol")
#: The ``glimpses`` profile's mix after its quick tour: brief looks, an occasional fetch.
GLIMPSE_BAG = ("glance", "glance", "glance", "glance", "glance", "sweep", "sweep", "sweep",
               "fetch", "hand_over")

MAX_SPEED = 0.6         # m/s, peak of the minimum-jerk profile (TIAGo: up to 1 m/s)
MAX_TURN = 0.9          # rad/s, peak
#: Peak over mean speed of a minimum-jerk move: T = 1.875 · distance / peak speed.
MINJERK_PEAK = 1.875
#: Where a grasped object sits in TIAGo's base frame: ahead and to the right, where the arm
#: (mounted on the right of the torso) reaches best.
REACH_LATERAL = -0.18
REACH_FORWARD = (0.62, 0.55, 0.70, 0.48, 0.76)
TORSO_CHOICES = (0.30, 0.15, 0.35, 0.05, 0.0)
PITCH_CHOICES = (0.0, 0.35, 0.7)
#: IK accepted when the hand is this close to its target (metres, radians).
IK_POS_TOL = 0.004
IK_ROT_TOL = 0.03
HEAD_TILT_DRIVE = -0.35
#: Where the hand may hold an object while driving (base frame), nearest the body first.
CARRY_TARGETS = tuple(np.array(p) for p in ((0.50, -0.20, 0.75), (0.55, -0.20, 0.85),
                                            (0.55, -0.20, 0.70), (0.60, -0.18, 0.95),
                                            (0.62, -0.18, 0.80)))
HANDOVER_FORWARD = 0.60

# --- the glimpses profile -------------------------------------------------------------------
#: Peak head speed of a saccade, rad/s: the velocity limit of TIAGo's head joints (URDF).
SACCADE_SPEED = 3.0
#: Shortest saccade, seconds.
SACCADE_MIN_S = 0.15
#: How long a glance's gaze rests on its point, seconds (uniform in this range).
GLANCE_DWELL_S = (0.0, 0.12)
#: Where the robot stands for a glance or sweep: the place's centre this far from straight
#: ahead, radians (uniform), to its left or right. The head pans at most 1.31 rad and the
#: image spans about ±0.5 rad, so the place only shows while the head is turned towards it,
#: much of it at the image's edge.
GLANCE_BEARING = (1.25, 1.65)
#: Where the robot stands for a sweep: facing the place's centre to within this (radians,
#: uniform), so that one stroke from pan limit to pan limit crosses the place at full speed.
SWEEP_BEARING = (-0.2, 0.2)
#: Head tilt while driving in the glimpses profile, radians: the camera watches the floor
#: ahead (about 0.3 to 1.5 m in front), so only the head's flicks up show the furniture.
GLIMPSE_DRIVE_TILT = -0.95
#: Chance that the robot, stopped at a corner of its path, flicks its head at a place within
#: :data:`PASSING_RANGE_M` (metres) on its way.
PASSING_GLANCE_CHANCE = 0.7
PASSING_RANGE_M = 3.0
#: The glimpses profile's robot drives in legs of at most this length (metres), stopping
#: between them (where it may glance at a place it passes).
GLIMPSE_LEG_M = 2.0
#: Peak base speeds of the glimpses profile's brisker robot: m/s (TIAGo's top speed), rad/s.
GLIMPSE_MAX_SPEED = 1.0
GLIMPSE_MAX_TURN = 1.2
#: Share of the glimpses profile's brief looks that go to a place visited before.
REVISIT_SHARE = 0.7
#: Chance, whenever the glimpses profile's robot stops (after a task or a leg of its path),
#: that somebody moves an object; and then again that they move another (at most
#: :data:`RELOCATE_MAX` per stop).
RELOCATE_CHANCE = 0.6
RELOCATE_MAX = 3
#: Somebody prefers objects they moved before (things in use): an object's weight in the
#: draw is 1 + this times its moves so far.
RELOCATE_HABIT = 1.0
#: Chance, after each task of the glimpses profile, that the person puts down what they hold.
PERSON_PUT_DOWN_CHANCE = 0.5
#: Half the camera's field of view (45° vertical, 4:3), horizontal and vertical, radians.
CAMERA_HALF_FOV = (math.atan(math.tan(math.radians(22.5)) * 4 / 3), math.radians(22.5))
#: "The camera cannot see this point" when it lies this far (radians) outside the field of
#: view (occlusion ignored, so the test errs towards "seen"); and any point closer than
#: :data:`UNSEEN_NEAR_M` (metres) counts as seen.
UNSEEN_MARGIN = 0.3
UNSEEN_NEAR_M = 0.8


@dataclass
class Keyframes:
    """A trajectory as keyframes; values between are minimum-jerk interpolated.

    Attributes:
        times: seconds, non-decreasing.
        values: one array per keyframe, all the same shape.
    """

    times: list[float] = field(default_factory=list)
    values: list[np.ndarray] = field(default_factory=list)

    def add(self, t: float, value: np.ndarray) -> None:
        if self.times and t < self.times[-1] - 1e-9:
            raise ValueError(f"keyframe at {t} s before {self.times[-1]} s")
        self.times.append(float(t))
        self.values.append(np.asarray(value, dtype=np.float64).copy())

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Values at times ``t`` (seconds); before the first / after the last: held."""
        times = np.asarray(self.times)
        values = np.stack(self.values)
        t = np.asarray(t, dtype=np.float64)
        i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)
        j = np.minimum(i + 1, len(times) - 1)
        span = times[j] - times[i]
        tau = np.divide(t - times[i], span, out=np.zeros_like(t), where=span > 0)
        tau = np.clip(tau, 0.0, 1.0)
        s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
        shape = (-1,) + (1,) * (values.ndim - 1)
        out: np.ndarray = values[i] + s.reshape(shape) * (values[j] - values[i])
        return out


@dataclass
class ObjectPhase:
    """What an object does from ``start`` (seconds) until its next phase.

    Attributes:
        start: seconds.
        kind: ``rest`` (pose fixed), ``robot`` (held in TIAGo's hand), ``person`` (held by
            the person) or ``move`` (an arc from ``pose`` to ``to_pose`` until ``end``).
        pose: [x, y, z, qx, qy, qz, qw] for ``rest`` and the start of ``move``.
        offset: object frame in the holder's frame, for ``robot`` and ``person``.
        to_pose: end pose of ``move``.
        end: end time of ``move``.
    """

    start: float
    kind: str
    pose: np.ndarray | None = None
    offset: Frame | None = None
    to_pose: np.ndarray | None = None
    end: float | None = None


@dataclass
class TaskRecord:
    """One task as it appears in ``episode.json``."""

    kind: str
    start_s: float
    end_s: float
    place: str | None = None
    object: str | None = None
    from_place: str | None = None
    to_place: str | None = None
    note: str = ""

    def to_json(self) -> dict[str, Any]:
        out = {"kind": self.kind, "start_s": round(self.start_s, 3), "end_s": round(self.end_s, 3)}
        for key in ("place", "object", "from_place", "to_place"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.note:
            out["note"] = self.note
        return out


@dataclass
class Relocation:
    """An object moved between two places by someone other than the robot.

    Attributes:
        time_s: when, seconds (instantaneous for ``someone``: the camera sees neither end;
            the person's put-down takes 2 s from here).
        object: the object's name.
        from_surface: where it stood.
        to_surface: where it stands now.
        from_place: the place of ``from_surface`` (``handover`` if the person held it).
        to_place: the place of ``to_surface``.
        by: ``someone`` (not rendered, out of the camera's view) or ``person``.
    """

    time_s: float
    object: str
    from_surface: str
    to_surface: str
    from_place: str
    to_place: str
    by: str

    def to_json(self) -> dict[str, Any]:
        return {"time_s": round(float(self.time_s), 3), "object": self.object,
                "from_surface": self.from_surface, "to_surface": self.to_surface,
                "from_place": self.from_place, "to_place": self.to_place, "by": self.by}


@dataclass
class Plan:
    """Everything the kinematics pass needs to reproduce the episode.

    Attributes:
        duration: seconds.
        robot: keyframes of [x, y, yaw(unwrapped), q...] (3 + len(JOINT_NAMES)); the wheel
            entries are filled in later from the base motion.
        person: keyframes of the person's right arm (shoulder, elbow).
        phases: per object name, its phases in time order.
        tasks: the task list.
        initial: per object name, (surface, initial pose).
        handover_station: where TIAGo stands for hand-overs.
        profile: the episode profile (one of :data:`PROFILES`).
        relocations: objects moved by others than the robot, in time order.
    """

    duration: float
    robot: Keyframes
    person: Keyframes
    phases: dict[str, list[ObjectPhase]]
    tasks: list[TaskRecord]
    initial: dict[str, tuple[str, np.ndarray]]
    handover_station: Station
    profile: str = "household"
    relocations: list[Relocation] = field(default_factory=list)


@dataclass(frozen=True)
class TaskRequest:
    """A scripted task; unset fields are drawn at random.

    Attributes:
        kind: one of :data:`TASK_KINDS`.
        place: where (``look_over``, ``observe``, ``patrol``, ``glance``, ``sweep``; for
            ``fetch``, the destination).
        object: which object (``fetch``, ``hand_over``).
        seconds: how long to observe or idle.
    """

    kind: str
    place: str | None = None
    object: str | None = None
    seconds: float | None = None


class EpisodeOver(Exception):
    """Raised inside the planner once the episode's duration is filled."""


class Planner:
    """Builds a :class:`Plan` task by task.

    Args:
        tiago: kinematic model (in the planning process's pybullet client).
        person: the person's kinematic model.
        layout: the room.
        specs: the objects.
        rng: the episode's generator.
        duration: seconds to fill.
        profile: the task mix after the scripted tasks, one of :data:`PROFILES`.
    """

    def __init__(self, tiago: Tiago, person: Person, layout: Layout, specs: list[ObjectSpec],
                 rng: np.random.Generator, duration: float, profile: str = "household"
                 ) -> None:
        check_profile(profile)
        self.profile = profile
        self.tiago, self.person, self.layout, self.specs = tiago, person, layout, specs
        self.spec = {s.name: s for s in specs}
        self.rng, self.duration = rng, duration
        self.nav = NavGrid(layout)
        self.initial = initial_placement(specs, layout, rng)
        # Where each object is, for planning: surface name (or holder) and pose.
        self.where: dict[str, tuple[str, np.ndarray]] = {k: (s, p.copy()) for k, (s, p)
                                                         in self.initial.items()}
        self.phases = {s.name: [ObjectPhase(0.0, "rest", pose=self.initial[s.name][1])]
                       for s in specs}
        self.robot = Keyframes()
        self.person_kf = Keyframes()
        self.tasks: list[TaskRecord] = []
        self.t = 0.0
        dock = layout.places["dock"].stations[0]
        self.base = dock.pose()
        self.q = np.zeros(len(JOINT_NAMES))
        self.q[ARM] = ARM_TUCKED
        self.q[J["torso_lift_joint"]] = 0.15
        self.q[J["head_2_joint"]] = -0.25
        self.robot.add(0.0, self._state())
        self.person_arm = np.array(PERSON_ARM["rest"])
        self.person_kf.add(0.0, self.person_arm)
        self.person_holds: str | None = None
        self.handover_station, self._handover_target = self._handover_geometry()
        self._seen_places: set[str] = set()
        self._held_pitch = 0.0
        self._bag: list[str] = []
        # The glimpses profile: places in the order of visits, and others' moves.
        self._visits: list[str] = []
        self.relocations: list[Relocation] = []
        # Nobody moves objects while the robot fetches (its target and drop spot are set).
        self._fetching = False
        glimpses = profile == "glimpses"
        self._drive_tilt = GLIMPSE_DRIVE_TILT if glimpses else HEAD_TILT_DRIVE
        self._max_speed = GLIMPSE_MAX_SPEED if glimpses else MAX_SPEED
        self._max_turn = GLIMPSE_MAX_TURN if glimpses else MAX_TURN

    # --- low-level motion -----------------------------------------------------------------

    def _state(self) -> np.ndarray:
        return np.concatenate([self.base, self.q])

    def _advance(self, seconds: float) -> None:
        self.t = round(self.t + max(seconds, 0.0), 4)
        self.robot.add(self.t, self._state())
        if self.t >= self.duration:
            raise EpisodeOver

    def move(self, seconds: float, base: np.ndarray | None = None,
             q: np.ndarray | None = None) -> None:
        """Move smoothly to ``base`` / ``q`` over ``seconds``."""
        if base is not None:
            self.base = np.asarray(base, dtype=np.float64).copy()
        if q is not None:
            self.q = np.clip(q, self.tiago.lower, self.tiago.upper)
        self._advance(seconds)

    def hold(self, seconds: float) -> None:
        """Stay still (the camera keeps seeing the same scene)."""
        self._advance(seconds)

    def joint_time(self, q: np.ndarray, minimum: float = 0.6) -> float:
        """Duration of a joint move peaking at 1 rad/s (torso: 0.07 m/s, its limit)."""
        speed = np.full(len(JOINT_NAMES), 1.0)
        speed[J["torso_lift_joint"]] = 0.07
        delta = np.abs(q - self.q)
        delta[:2] = 0.0
        return max(minimum, float((MINJERK_PEAK * delta / speed).max()))

    def move_joints(self, q: np.ndarray, minimum: float = 0.6) -> None:
        self.move(self.joint_time(q, minimum), q=q)

    def look_at(self, target: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
        """Joints ``q`` (default: the current ones) with the head aimed at a world point.

        Only computes; the caller moves there (often together with the torso).
        """
        q = self.q if q is None else q
        aimed: np.ndarray = self.tiago.aim_head(self.base, q, np.asarray(target, dtype=np.float64))
        return aimed

    def drive(self, goal: np.ndarray) -> None:
        """Drive the base to ``goal`` [x, y, yaw]: turn, go straight, per path segment."""
        q = self.q.copy()
        q[J["head_1_joint"]], q[J["head_2_joint"]] = 0.0, self._drive_tilt
        if np.abs(q - self.q).max() > 1e-3:
            self.move_joints(q, minimum=0.5)
        path = self.nav.plan(self.base[:2], goal[:2])
        if self.profile == "glimpses":
            path = _legs(path, GLIMPSE_LEG_M)
        for k, (a, b) in enumerate(zip(path[:-1], path[1:], strict=False)):
            dist = float(np.linalg.norm(b - a))
            if dist < 1e-3:
                continue
            if k > 0 and self.profile == "glimpses":
                self._others_move()
                self._passing_glance()
            heading = math.atan2(b[1] - a[1], b[0] - a[0])
            self._turn_to(heading)
            base = np.array([b[0], b[1], self.base[2]])
            self.move(MINJERK_PEAK * dist / self._max_speed, base=base)
        self._turn_to(float(goal[2]))

    def _turn_to(self, yaw: float) -> None:
        delta = wrap_angle(yaw - self.base[2])
        if abs(delta) < 1e-3:
            return
        base = self.base.copy()
        base[2] += delta       # unwrapped, so interpolation turns the short way
        self.move(max(0.4, MINJERK_PEAK * abs(delta) / self._max_turn), base=base)

    # --- geometry -------------------------------------------------------------------------

    def _base_frame(self, base: np.ndarray) -> Frame:
        c, s = math.cos(base[2]), math.sin(base[2])
        return Frame(np.array([base[0], base[1], 0.0]),
                     np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]))

    def _surface_stations(self, surface: Surface) -> tuple[Station, ...]:
        return self.layout.places[surface.place].stations

    def _grasp_point(self, name: str, pose: np.ndarray) -> np.ndarray:
        spec = self.spec[name]
        point: np.ndarray = pose[:3] + np.array([0.0, 0.0, min(0.6 * spec.height, 0.12)])
        return point

    def _reach_solution(self, point: np.ndarray, yaws: Iterable[float],
                        pitches: Iterable[float] = PITCH_CHOICES,
                        ) -> tuple[np.ndarray, np.ndarray, float] | None:
        """A base pose and joints that put TIAGo's hand at ``point`` for a side grasp.

        Tries hand pitches (a level hand first), base positions that place the point
        ahead-right of the robot, and torso heights, until the arm's IK converges.

        Returns:
            (base, q, pitch), or None if the point is out of reach.
        """
        yaws = list(yaws)
        for pitch in pitches:
            for yaw in yaws:
                c, s = math.cos(yaw), math.sin(yaw)
                for forward in REACH_FORWARD:
                    bx = point[0] - (c * forward - s * REACH_LATERAL)
                    by = point[1] - (s * forward + c * REACH_LATERAL)
                    if self.nav.clearance_at(np.array([bx, by])) < 0.28:
                        continue
                    base = np.array([bx, by, self.base[2] + wrap_angle(yaw - self.base[2])])
                    for torso in TORSO_CHOICES:
                        q = self.q.copy()
                        q[J["torso_lift_joint"]] = torso
                        q[ARM] = ARM_TUCKED
                        target = Frame(point, grasp_rotation(yaw, pitch))
                        q1, pe, re = self.tiago.solve_arm(base, q, target)
                        if pe > IK_POS_TOL or re > IK_ROT_TOL:
                            continue
                        pre = Frame(point - 0.12 * target.rot[:, 0] + np.array([0, 0, 0.04]),
                                    target.rot)
                        _, pe2, re2 = self.tiago.solve_arm(base, q1, pre, rest=q1[ARM])
                        if pe2 > 2 * IK_POS_TOL or re2 > 2 * IK_ROT_TOL:
                            continue
                        return base, q1, pitch
        return None

    def _station_yaws(self, surface: Surface) -> list[float]:
        return [st.yaw for st in self._surface_stations(surface)]

    def _arm_to(self, base: np.ndarray, q: np.ndarray, target: Frame) -> np.ndarray:
        solved, _, _ = self.tiago.solve_arm(base, q, target, rest=q[ARM])
        return solved

    def _handover_geometry(self) -> tuple[Station, np.ndarray]:
        """Where the robot stands and holds an object out so the person's palm meets it."""
        self.person.set_arm(np.array(PERSON_ARM["reach"]))
        palm = self.person.palm_frame().pos
        px, py, pyaw = self.layout.person_xy_yaw
        yaw = wrap_angle(pyaw + math.pi)
        # The object hangs between the two hands: 6 cm in front of the palm, a bit lower.
        point = palm + np.array([math.cos(pyaw), math.sin(pyaw), 0.0]) * 0.06
        point[2] -= 0.03
        c, s = math.cos(yaw), math.sin(yaw)
        bx = point[0] - (c * HANDOVER_FORWARD - s * REACH_LATERAL)
        by = point[1] - (s * HANDOVER_FORWARD + c * REACH_LATERAL)
        self.person.set_arm(np.array(PERSON_ARM["rest"]))
        return Station(round(bx, 3), round(by, 3), yaw), point

    # --- object bookkeeping -----------------------------------------------------------------

    def _attach_robot(self, name: str) -> None:
        self.tiago.set_state(self.base, self.q)
        hand = self.tiago.grasp_frame()
        pose = self.where[name][1]
        obj = Frame(pose[:3], matrix_from_quaternion(pose[3:]))
        self.phases[name].append(ObjectPhase(self.t, "robot", offset=hand.inverse().compose(obj)))
        self.where[name] = ("robot", pose)

    def _object_in_hand(self, name: str) -> np.ndarray:
        self.tiago.set_state(self.base, self.q)
        frame = self.tiago.grasp_frame().compose(self.phases[name][-1].offset)  # type: ignore[arg-type]
        return frame.pose7()

    def _release(self, name: str, surface: Surface) -> None:
        pose = self._object_in_hand(name)
        # Set it down upright on the surface (the IK leaves at most millimetres to close).
        rest = upright_pose(np.array([pose[0], pose[1], surface.z]), _yaw_of(pose))
        self.phases[name].append(ObjectPhase(self.t, "rest", pose=rest))
        self.where[name] = (surface.name, rest)

    def _reachable_objects(self) -> list[str]:
        return [name for name, (where, _) in self.where.items() if where in self.layout.surfaces]

    # --- tasks ------------------------------------------------------------------------------

    def _record(self, kind: str, start: float, **kw: Any) -> TaskRecord:
        rec = TaskRecord(kind, start, start, **kw)
        self.tasks.append(rec)
        return rec

    def run(self, requests: Iterable[TaskRequest], progress: Callable[[float], None] | None = None
            ) -> None:
        """Plan the requested tasks, then random ones until the duration is filled."""
        try:
            for request in requests:
                self._do(request)
                self._between_tasks()
                if progress:
                    progress(self.t)
            while True:
                self._do(self._random_request())
                self._between_tasks()
                if progress:
                    progress(self.t)
        except EpisodeOver:
            pass
        finally:
            if self.tasks:
                self.tasks[-1].end_s = min(self.t, self.duration)
                if self.t > self.duration:
                    self.tasks[-1].note = (self.tasks[-1].note
                                           + " truncated at the episode's end").strip()
            self.t = min(self.t, self.duration)

    def _random_request(self) -> TaskRequest:
        """The next task: a start-up pause, a tour of every place (so that every object is
        seen early on), then tasks drawn from a shuffled bag, refilled when empty, so that
        every kind occurs in an episode of a few minutes."""
        if self.profile == "glimpses":
            return self._glimpses_request()
        if not self.tasks:
            return TaskRequest("idle", seconds=float(self.rng.uniform(4.0, 8.0)))
        unseen = [p for p in self._look_places() if p not in self._seen_places]
        if unseen:
            return TaskRequest("look_over", place=unseen[int(self.rng.integers(len(unseen)))])
        if not self._bag:
            self._bag = [TASK_BAG[i] for i in self.rng.permutation(len(TASK_BAG))]
        return TaskRequest(self._bag.pop())

    def _look_places(self) -> list[str]:
        return [n for n, p in self.layout.places.items() if p.surfaces]

    def _do(self, request: TaskRequest) -> None:
        start = self.t
        kind = request.kind
        if kind == "idle":
            rec = self._record("idle", start, place="dock")
            try:
                self._idle(request.seconds)
            finally:
                rec.end_s = self.t
        elif kind in ("look_over", "observe", "patrol"):
            place = request.place or self._look_places()[
                int(self.rng.integers(len(self._look_places())))]
            rec = self._record(kind, start, place=place)
            self._visits.append(place)
            try:
                if kind == "look_over":
                    self._look_over(place)
                    self._seen_places.add(place)
                elif kind == "observe":
                    self._observe(place, request.seconds)
                else:
                    self._patrol(place)
            finally:
                rec.end_s = self.t
        elif kind in ("fetch", "hand_over"):
            self._fetch(request, hand_over=kind == "hand_over")
        elif kind in ("glance", "sweep"):
            place = request.place or self._look_places()[
                int(self.rng.integers(len(self._look_places())))]
            rec = self._record(kind, start, place=place)
            self._visits.append(place)
            try:
                if kind == "glance":
                    self._glance(place)
                else:
                    self._sweep(place)
                self._seen_places.add(place)
            finally:
                rec.end_s = self.t
        else:
            raise ValueError(f"unknown task kind {kind!r}; expected one of {TASK_KINDS}")

    def _drive_to_station(self, station: Station) -> None:
        self.drive(station.pose())

    def _pick_station(self, place: Place) -> Station:
        return place.stations[int(self.rng.integers(len(place.stations)))]

    def _idle(self, seconds: float | None) -> None:
        dock = self.layout.places["dock"].stations[0]
        self._drive_to_station(dock)
        q = self.q.copy()
        q[J["head_1_joint"]], q[J["head_2_joint"]] = 0.0, -0.2
        q[J["torso_lift_joint"]] = 0.05
        self.move_joints(q, minimum=1.0)
        self.hold(seconds if seconds is not None else float(self.rng.uniform(15.0, 35.0)))

    def _surface_views(self, surface: Surface, station: Station) -> list[np.ndarray]:
        """Points along a surface, left to right as seen from the station."""
        x0, x1, y0, y1 = surface.rect
        c, s = math.cos(station.yaw), math.sin(station.yaw)
        lateral = np.array([-s, c])
        centre = surface.centre[:2]
        extent = abs(lateral[0]) * (x1 - x0) / 2 + abs(lateral[1]) * (y1 - y0) / 2
        offsets = [0.0] if extent < 0.35 else [0.6 * extent, 0.0, -0.6 * extent]
        return [np.array([*(centre + o * lateral), surface.z + 0.08]) for o in offsets]

    def _look_over(self, place_name: str) -> None:
        place = self.layout.places[place_name]
        station = self._pick_station(place)
        self._drive_to_station(station)
        q = self.q.copy()
        q[J["torso_lift_joint"]] = 0.30
        for surface_name in place.surfaces:
            for point in self._surface_views(self.layout.surfaces[surface_name], station):
                q = self.look_at(point, q=q)
                self.move_joints(q, minimum=0.9)
                self.hold(float(self.rng.uniform(1.2, 2.5)))

    def _observe(self, place_name: str, seconds: float | None) -> None:
        place = self.layout.places[place_name]
        station = self._pick_station(place)
        self._drive_to_station(station)
        surface = self.layout.surfaces[place.surfaces[int(self.rng.integers(len(place.surfaces)))]]
        q = self.q.copy()
        q[J["torso_lift_joint"]] = 0.25
        q = self.look_at(surface.centre + np.array([0, 0, 0.08]), q=q)
        self.move_joints(q, minimum=1.0)
        self.hold(seconds if seconds is not None else float(self.rng.uniform(10.0, 25.0)))

    def _patrol(self, place_name: str) -> None:
        station = self._pick_station(self.layout.places[place_name])
        self._drive_to_station(station)
        q = self.q.copy()
        for pan in (-0.9, 0.9, 0.0):
            q[J["head_1_joint"]], q[J["head_2_joint"]] = pan, -0.15
            self.move(2.5, q=q)
            self.hold(0.8)

    def _choose_object(self, name: str | None
                       ) -> tuple[str, tuple[np.ndarray, np.ndarray, float]] | None:
        """An object the arm can reach, with its pick solution."""
        if name is not None:
            candidates = [name]
        else:
            candidates = self._reachable_objects()
            order = self.rng.permutation(len(candidates))
            candidates = [candidates[i] for i in order]
        for candidate in candidates[:12]:
            where, pose = self.where[candidate]
            if where not in self.layout.surfaces:
                continue
            surface = self.layout.surfaces[where]
            solution = self._reach_solution(self._grasp_point(candidate, pose),
                                            self._station_yaws(surface))
            if solution is not None:
                return candidate, solution
        return None

    def _choose_drop(self, name: str, exclude_place: str, place_name: str | None,
                     pitch: float
                     ) -> tuple[Surface, np.ndarray, tuple[np.ndarray, np.ndarray, float]] | None:
        """A free, reachable spot on another place's surface, with its place solution.

        The hand should have the pitch it grasped with, so that the object comes down as
        upright as it was picked up; other pitches only if no spot allows that.
        """
        surfaces = [s for s in self.layout.surfaces.values()
                    if s.place != exclude_place and (place_name is None or s.place == place_name)]
        order = self.rng.permutation(len(surfaces))
        for pitches in ((pitch,), PITCH_CHOICES):
            for index in order:
                surface = surfaces[int(index)]
                occupied = placed_on(self.where, surface.name, self.specs)
                for _ in range(4):
                    spot = free_spot(surface, self.spec[name].radius, occupied, self.rng)
                    if spot is None:
                        continue
                    pose = upright_pose(spot, 0.0)
                    solution = self._reach_solution(self._grasp_point(name, pose),
                                                    self._station_yaws(surface), pitches)
                    if solution is not None:
                        return surface, spot, solution
        return None

    def _fetch(self, request: TaskRequest, hand_over: bool) -> None:
        start = self.t
        choice = self._choose_object(request.object)
        if choice is None:
            # Nothing reachable (rare): look around instead, so time still passes sensibly.
            self._do(TaskRequest("look_over"))
            return
        name, (base, q_grasp, pitch) = choice
        from_surface = self.where[name][0]
        from_place = self.layout.surfaces[from_surface].place
        drop = None
        if not hand_over:
            drop = self._choose_drop(name, from_place, request.place, pitch)
            if drop is None:
                hand_over = True
        rec = self._record("hand_over" if hand_over else "fetch", start, object=name,
                           from_place=from_place,
                           to_place="handover" if hand_over else drop[0].place)  # type: ignore[index]
        self._held_pitch = pitch
        self._fetching = True
        try:
            self._pick(name, base, q_grasp)
            if hand_over:
                self._hand_over(name)
            else:
                assert drop is not None
                self._place(name, *drop)
        finally:
            rec.end_s = self.t
            self._fetching = False

    def _pick(self, name: str, base: np.ndarray, q_grasp: np.ndarray) -> None:
        pose = self.where[name][1]
        self.drive(base)
        grasp = self._grasp_point(name, pose)
        q = self.q.copy()
        q[J["torso_lift_joint"]] = q_grasp[J["torso_lift_joint"]]
        q = self.look_at(grasp, q=q)
        self.move_joints(q, minimum=1.0)
        self.hold(float(self.rng.uniform(0.8, 1.5)))
        q_final = q.copy()
        q_final[ARM] = q_grasp[ARM]
        self.tiago.set_state(self.base, q_final)
        hand = self.tiago.grasp_frame()
        pre = Frame(hand.pos - 0.12 * hand.rot[:, 0] + np.array([0, 0, 0.04]), hand.rot)
        q_pre = self._arm_to(self.base, q_final, pre)
        self.move(2.5, q=q_pre)
        self.move(1.2, q=q_final)
        q_closed = q_final.copy()
        q_closed[HAND] = HAND_CLOSED
        self.move(0.8, q=q_closed)
        self._attach_robot(name)
        lift = Frame(hand.pos + np.array([0, 0, 0.06]), hand.rot)
        self.move(1.0, q=self._arm_to(self.base, q_closed, lift))
        self._to_carry()

    def _to_carry(self) -> None:
        """Bring the hand in towards the body for driving, keeping the grasp's pitch (so
        the object stays as upright as it was); stay in the lift pose if none is reachable."""
        frame = self._base_frame(self.base)
        rot = grasp_rotation(float(self.base[2]), self._held_pitch)
        for local in CARRY_TARGETS:
            q, pos_err, rot_err = self.tiago.solve_arm(
                self.base, self.q, Frame(frame.pos + frame.rot @ local, rot), rest=self.q[ARM])
            if pos_err < IK_POS_TOL and rot_err < IK_ROT_TOL:
                self.move_joints(q, minimum=1.8)
                return

    def _place(self, name: str, surface: Surface, spot: np.ndarray,
               solution: tuple[np.ndarray, np.ndarray, float]) -> None:
        base, q_place, _ = solution
        self.drive(base)
        point = self._grasp_point(name, upright_pose(spot, 0.0))
        q = self.q.copy()
        q[J["torso_lift_joint"]] = q_place[J["torso_lift_joint"]]
        q = self.look_at(point, q=q)
        self.move_joints(q, minimum=1.0)
        q_final = q.copy()
        q_final[ARM] = q_place[ARM]
        q_final[HAND] = HAND_CLOSED
        self.tiago.set_state(self.base, q_final)
        hand = self.tiago.grasp_frame()
        above = Frame(hand.pos + np.array([0, 0, 0.06]), hand.rot)
        self.move(2.2, q=self._arm_to(self.base, q_final, above))
        self.move(1.2, q=q_final)
        self._release(name, surface)
        q_open = q_final.copy()
        q_open[HAND] = HAND_OPEN
        self.move(0.8, q=q_open)
        back = Frame(hand.pos - 0.12 * hand.rot[:, 0] + np.array([0, 0, 0.04]), hand.rot)
        self.move(1.0, q=self._arm_to(self.base, q_open, back))
        q_tuck = self.q.copy()
        q_tuck[ARM] = ARM_TUCKED
        self.move_joints(q_tuck, minimum=2.0)
        self.hold(float(self.rng.uniform(0.8, 2.0)))

    def _person_move(self, arm: str, start: float, seconds: float) -> None:
        """Person's arm to a named pose between ``start`` and ``start + seconds``."""
        target = np.array(PERSON_ARM[arm])
        self.person_kf.add(max(start, self.person_kf.times[-1]), self.person_arm)
        self.person_kf.add(max(start, self.person_kf.times[-1]) + seconds, target)
        self.person_arm = target

    def _person_palm(self, arm: str) -> Frame:
        self.person.set_arm(np.array(PERSON_ARM[arm]))
        return self.person.palm_frame()

    def _hand_over(self, name: str) -> None:
        station = self.handover_station
        self.drive(station.pose())
        point = self._handover_target
        if self.person_holds is not None:
            self._person_puts_down(self.t)
        q = self.q.copy()
        q[J["torso_lift_joint"]] = 0.25
        q = self.look_at(point, q=q)
        # Hold the object out with the grasp's pitch if the arm can (it then arrives as
        # upright as it was picked up), else level.
        for pitch in (self._held_pitch, *PITCH_CHOICES):
            q_out, pos_err, rot_err = self.tiago.solve_arm(
                self.base, q, Frame(point, grasp_rotation(float(self.base[2]), pitch)),
                rest=q[ARM])
            if pos_err < IK_POS_TOL and rot_err < IK_ROT_TOL:
                break
        q = q_out
        self._person_move("reach", self.t + 0.5, 2.0)
        self.move(max(2.5, self.joint_time(q)), q=q)
        self.hold(float(self.rng.uniform(2.0, 6.0)))
        # The person takes it: the object leaves TIAGo's hand for the person's palm.
        held = self._object_in_hand(name)
        palm = self._person_palm("reach")
        obj = Frame(held[:3], matrix_from_quaternion(held[3:]))
        self.phases[name].append(ObjectPhase(self.t, "person", offset=palm.inverse().compose(obj)))
        self.where[name] = ("person", held)
        self.person_holds = name
        q_open = self.q.copy()
        q_open[HAND] = HAND_OPEN
        self.move(0.8, q=q_open)
        self._person_move("hold", self.t, 1.5)
        q_tuck = self.q.copy()
        q_tuck[ARM] = ARM_TUCKED
        self.move_joints(q_tuck, minimum=2.0)
        self.hold(float(self.rng.uniform(1.0, 3.0)))

    def _person_puts_down(self, start: float) -> bool:
        """The person puts what they hold on the side table beside them (2 s).

        Returns:
            Whether they did (False: the table is full, they keep holding it).
        """
        name = self.person_holds
        assert name is not None
        surface = self.layout.surfaces["side_table"]
        spot = free_spot(surface, self.spec[name].radius, placed_on(self.where, surface.name,
                                                                    self.specs), self.rng)
        if spot is None:  # table full: keep holding it
            return False
        palm = self._person_palm("hold")
        offset = self.phases[name][-1].offset
        assert offset is not None
        from_pose = palm.compose(offset).pose7()
        to_pose = upright_pose(spot, float(self.rng.uniform(-math.pi, math.pi)))
        self.phases[name].append(ObjectPhase(start, "move", pose=from_pose, to_pose=to_pose,
                                             end=start + 2.0))
        self.phases[name].append(ObjectPhase(start + 2.0, "rest", pose=to_pose))
        self._person_move("rest", start, 2.0)
        self.where[name] = (surface.name, to_pose)
        self.person_holds = None
        return True

    # --- the glimpses profile -------------------------------------------------------------

    def _glimpses_request(self) -> TaskRequest:
        """The glimpses profile's next task: a short pause, one brief look at every place
        (a quick tour), then the shuffled :data:`GLIMPSE_BAG`, brief looks mostly at places
        visited before."""
        if not self.tasks:
            return TaskRequest("idle", seconds=float(self.rng.uniform(1.0, 2.0)))
        unseen = [p for p in self._look_places() if p not in self._seen_places]
        if unseen:
            # The tour goes to the nearest place not yet looked at.
            def distance(name: str) -> float:
                return min(math.hypot(st.x - self.base[0], st.y - self.base[1])
                           for st in self.layout.places[name].stations)
            kind = ("glance", "sweep")[int(self.rng.integers(2))]
            return TaskRequest(kind, place=min(unseen, key=distance))
        if not self._bag:
            self._bag = [GLIMPSE_BAG[i] for i in self.rng.permutation(len(GLIMPSE_BAG))]
        kind = self._bag.pop()
        if kind not in ("glance", "sweep"):
            return TaskRequest(kind)
        return TaskRequest(kind, place=self._revisit_place())

    def _revisit_place(self) -> str:
        """A place for a brief look: mostly one visited before (the latest visits weigh
        most, the place the robot is at least), else any."""
        places = self._look_places()
        if not self._visits or self.rng.random() >= REVISIT_SHARE:
            return places[int(self.rng.integers(len(places)))]
        recent: list[str] = []
        for place in reversed(self._visits):
            if place not in recent:
                recent.append(place)
        if len(recent) > 1:
            recent = recent[1:] + recent[:1]
        weights = 0.6 ** np.arange(len(recent))
        return recent[int(self.rng.choice(len(recent), p=weights / weights.sum()))]

    def _glimpse_stop(self, place: Place, bearings: tuple[float, float] = GLANCE_BEARING
                      ) -> tuple[Station, np.ndarray]:
        """A station of ``place`` and a base pose there with the place's centre ``bearings``
        (radians, uniform) to the left or right of straight ahead (by default beside the
        robot: :data:`GLANCE_BEARING`)."""
        station = self._pick_station(place)
        centre = np.mean([self.layout.surfaces[s].centre[:2] for s in place.surfaces], axis=0)
        bearing = math.atan2(centre[1] - station.y, centre[0] - station.x)
        offset = float(self.rng.uniform(*bearings))
        # The side that needs the shorter turn on arrival (heading as the robot comes in).
        arrival = math.atan2(station.y - self.base[1], station.x - self.base[0])
        yaw = min((bearing - offset, bearing + offset),
                  key=lambda y: abs(wrap_angle(y - arrival)))
        return station, np.array([station.x, station.y, yaw])

    def _saccade(self, q: np.ndarray) -> None:
        """A fast head move to ``q`` (only the head joints differ), peaking at
        :data:`SACCADE_SPEED`."""
        q = np.clip(q, self.tiago.lower, self.tiago.upper)
        heads = [J["head_1_joint"], J["head_2_joint"]]
        delta = float(np.abs(q[heads] - self.q[heads]).max())
        self.move(max(SACCADE_MIN_S, MINJERK_PEAK * delta / SACCADE_SPEED), q=q)

    def _head_neutral(self) -> np.ndarray:
        """The current joints with the head in its driving pose."""
        q = self.q.copy()
        q[J["head_1_joint"]], q[J["head_2_joint"]] = 0.0, self._drive_tilt
        return q

    def _passing_glance(self) -> None:
        """Stopped on the way, maybe (:data:`PASSING_GLANCE_CHANCE`) flick the head at a
        point on a surface of a place within :data:`PASSING_RANGE_M` and back."""
        if self.rng.random() >= PASSING_GLANCE_CHANCE:
            return
        near = [s for s in self.layout.surfaces.values()
                if float(np.linalg.norm(s.centre[:2] - self.base[:2])) < PASSING_RANGE_M]
        if not near:
            return
        surface = near[int(self.rng.integers(len(near)))]
        x0, x1, y0, y1 = surface.rect
        point = np.array([self.rng.uniform(x0, x1), self.rng.uniform(y0, y1), surface.z + 0.08])
        self._saccade(self.look_at(point))
        self.hold(float(self.rng.uniform(*GLANCE_DWELL_S)))
        self._saccade(self._head_neutral())

    def _glance(self, place_name: str) -> None:
        """Stop beside a place, flick the head at one or two points on its surfaces, rest
        the gaze there for a moment (:data:`GLANCE_DWELL_S`), then back to the driving pose
        (in the glimpses profile: watching the floor)."""
        place = self.layout.places[place_name]
        station, stop = self._glimpse_stop(place)
        self.drive(stop)
        points = [p for s in place.surfaces
                  for p in self._surface_views(self.layout.surfaces[s], station)]
        count = min(len(points), 1 + int(self.rng.integers(2)))
        for i in self.rng.choice(len(points), size=count, replace=False):
            self._saccade(self.look_at(points[int(i)]))
            self.hold(float(self.rng.uniform(*GLANCE_DWELL_S)))
        self._saccade(self._head_neutral())

    def _sweep(self, place_name: str) -> None:
        """Stop facing a place (:data:`SWEEP_BEARING`), the head still lowered, and sweep it
        in one fast stroke from one pan limit to the other at the height of one of the
        place's surfaces, then back to the driving pose: objects cross the view at the
        stroke's full speed."""
        place = self.layout.places[place_name]
        station, stop = self._glimpse_stop(place, SWEEP_BEARING)
        self.drive(stop)
        surface = self.layout.surfaces[place.surfaces[int(self.rng.integers(len(place.surfaces)))]]
        aim = self.look_at(surface.centre + np.array([0.0, 0.0, 0.08]))
        pan = J["head_1_joint"]
        start, end = aim.copy(), aim.copy()
        start[pan], end[pan] = self.tiago.lower[pan], self.tiago.upper[pan]
        if self.rng.random() < 0.5:
            start, end = end, start
        self._saccade(start)
        self._saccade(end)
        self._saccade(self._head_neutral())

    def _between_tasks(self) -> None:
        """The glimpses profile's moves by others after a task: with
        :data:`PERSON_PUT_DOWN_CHANCE` the person puts down what they hold, and somebody
        may move objects (:meth:`_others_move`)."""
        if self.profile != "glimpses" or self.t >= self.duration:
            return
        if self.person_holds is not None and self.rng.random() < PERSON_PUT_DOWN_CHANCE:
            name = self.person_holds
            if self._person_puts_down(self.t):
                surface = self.where[name][0]
                self.relocations.append(Relocation(
                    self.t, name, "person", surface, "handover",
                    self.layout.surfaces[surface].place, "person"))
        self._others_move()

    def _others_move(self) -> None:
        """While the robot stands still: with :data:`RELOCATE_CHANCE` somebody moves an
        object (:meth:`_relocate_unseen`), then with the same chance another, and so on, at
        most :data:`RELOCATE_MAX`."""
        if self._fetching:
            return
        for _ in range(RELOCATE_MAX):
            if self.rng.random() >= RELOCATE_CHANCE:
                return
            self._relocate_unseen()

    def _unseen(self, camera: Frame, point: np.ndarray) -> bool:
        """Whether ``point`` (world) is outside the camera's view, with a margin."""
        local = camera.rot.T @ (point - camera.pos)
        if float(np.linalg.norm(local)) < UNSEEN_NEAR_M:
            return False
        if local[2] <= 0:
            return True
        return (abs(math.atan2(local[0], local[2])) > CAMERA_HALF_FOV[0] + UNSEEN_MARGIN
                or abs(math.atan2(local[1], local[2])) > CAMERA_HALF_FOV[1] + UNSEEN_MARGIN)

    def _relocate_unseen(self) -> None:
        """Somebody (not rendered) moves one resting object the camera cannot see to a free
        spot on another place's surface that the camera cannot see either. Instantaneous
        (the robot stands still): no frame shows either end."""
        self.tiago.set_state(self.base, self.q)
        camera = self.tiago.camera_frame()
        # Resting since before now (not just put down by the person), not moved right now.
        just_moved = {r.object for r in self.relocations if r.time_s == self.t}
        candidates = [n for n in self._reachable_objects() if n not in just_moved
                      and self.phases[n][-1].kind == "rest" and self.phases[n][-1].start <= self.t
                      and self._unseen(camera, self.where[n][1][:3]
                                       + np.array([0.0, 0.0, self.spec[n].height / 2]))]
        if not candidates:
            return
        moved = [sum(r.object == n for r in self.relocations) for n in candidates]
        weights = 1.0 + RELOCATE_HABIT * np.array(moved, dtype=np.float64)
        name = candidates[int(self.rng.choice(len(candidates), p=weights / weights.sum()))]
        from_surface = self.where[name][0]
        from_place = self.layout.surfaces[from_surface].place
        surfaces = [s for s in self.layout.surfaces.values() if s.place != from_place]
        for index in self.rng.permutation(len(surfaces)):
            surface = surfaces[int(index)]
            spot = free_spot(surface, self.spec[name].radius,
                             placed_on(self.where, surface.name, self.specs), self.rng)
            if spot is None or not self._unseen(camera, spot + np.array(
                    [0.0, 0.0, self.spec[name].height / 2])):
                continue
            pose = upright_pose(spot, float(self.rng.uniform(-math.pi, math.pi)))
            self.phases[name].append(ObjectPhase(self.t, "rest", pose=pose))
            self.where[name] = (surface.name, pose)
            self.relocations.append(Relocation(self.t, name, from_surface, surface.name,
                                               from_place, surface.place, "someone"))
            return

    def plan(self) -> Plan:
        return Plan(duration=self.duration, robot=self.robot, person=self.person_kf,
                    phases=self.phases, tasks=self.tasks, initial=self.initial,
                    handover_station=self.handover_station, profile=self.profile,
                    relocations=self.relocations)


@dataclass(frozen=True)
class PlanEvents:
    """Counts of a plan's gaze shifts and object moves, for comparing profiles.

    Attributes:
        minutes: the plan's duration, minutes.
        head_turns: keyframe moves of the head (pan or tilt) by at least
            :data:`HEAD_TURN_RAD`.
        saccades: head turns peaking at :data:`SACCADE_MIN_SPEED` or faster.
        robot_moves: fetches and hand-overs (the robot moves the object).
        other_moves: relocations by others (:attr:`Plan.relocations`).
    """

    minutes: float
    head_turns: int
    saccades: int
    robot_moves: int
    other_moves: int

    @property
    def head_turns_per_min(self) -> float:
        return self.head_turns / self.minutes

    @property
    def saccades_per_min(self) -> float:
        return self.saccades / self.minutes

    @property
    def moves_per_min(self) -> float:
        """Object moves (by the robot or others) per minute."""
        return (self.robot_moves + self.other_moves) / self.minutes


#: A head move of at least this (radians, pan or tilt) counts as a head turn.
HEAD_TURN_RAD = 0.3
#: A head turn peaking at this speed (rad/s) or faster counts as a saccade.
SACCADE_MIN_SPEED = 2.0


def plan_events(plan: Plan) -> PlanEvents:
    """Count a plan's head turns, saccades and object moves (see :class:`PlanEvents`)."""
    times = np.asarray(plan.robot.times)
    heads = np.stack(plan.robot.values)[:, [3 + J["head_1_joint"], 3 + J["head_2_joint"]]]
    change = np.abs(np.diff(heads, axis=0)).max(axis=1)
    span = np.diff(times)
    turns = change >= HEAD_TURN_RAD
    peak = np.divide(MINJERK_PEAK * change, span, out=np.full_like(change, np.inf),
                     where=span > 0)
    return PlanEvents(
        minutes=plan.duration / 60.0, head_turns=int(turns.sum()),
        saccades=int((turns & (peak >= SACCADE_MIN_SPEED)).sum()),
        robot_moves=sum(t.kind in ("fetch", "hand_over") for t in plan.tasks),
        other_moves=len(plan.relocations))


def _legs(path: list[np.ndarray], longest: float) -> list[np.ndarray]:
    """``path`` with each segment longer than ``longest`` (metres) cut into equal legs."""
    out = path[:1]
    for a, b in zip(path[:-1], path[1:], strict=False):
        pieces = max(1, math.ceil(float(np.linalg.norm(b - a)) / longest))
        out += [a + (b - a) * (i / pieces) for i in range(1, pieces + 1)]
    return out


def _yaw_of(pose: np.ndarray) -> float:
    rot = matrix_from_quaternion(pose[3:])
    return math.atan2(rot[1, 0], rot[0, 0])


def check_profile(profile: object) -> None:
    """Refuse an unknown episode profile, listing the known ones.

    Raises:
        SimError: ``profile`` is not one of :data:`PROFILES`.
    """
    if not isinstance(profile, str) or profile not in PROFILES:
        raise SimError(f"unknown episode profile {profile!r}; expected one of "
                       f"{', '.join(PROFILES)}")


def plan_episode(tiago: Tiago, person: Person, layout: Layout, specs: list[ObjectSpec],
                 seed: int, duration: float, script: Iterable[TaskRequest] = (),
                 progress: Callable[[float], None] | None = None,
                 profile: str = "household") -> Plan:
    """Plan an episode.

    Args:
        tiago: kinematic model in a built scene.
        person: the person's model in the same scene.
        layout: the room.
        specs: the objects.
        seed: the episode's seed; all random choices derive from it.
        duration: seconds.
        script: tasks to do first, in order; random tasks fill the rest.
        progress: called with the planned time after each task.
        profile: the task mix after the script, one of :data:`PROFILES` (``household``:
            the paper's episodes; ``glimpses``: brief last sightings, see the module).

    Returns:
        The plan.

    Raises:
        SimError: an unknown profile or a scripted task the planner cannot do.
    """
    check_profile(profile)
    script = list(script)
    _check_script(script, layout, specs)
    rng = np.random.default_rng(seed)
    planner = Planner(tiago, person, layout, specs, rng, duration, profile)
    planner.run(script, progress)
    return planner.plan()


def _check_script(script: list[TaskRequest], layout: Layout, specs: list[ObjectSpec]) -> None:
    """Refuse scripted tasks the planner cannot do, naming what is wrong."""
    objects = {s.name for s in specs}
    surfaced = sorted(n for n, p in layout.places.items() if p.surfaces)
    for request in script:
        if request.kind not in TASK_KINDS:
            raise SimError(f"unknown task kind {request.kind!r}; expected one of "
                           f"{', '.join(TASK_KINDS)}")
        if request.place is not None and request.place not in surfaced:
            raise SimError(f"task {request.kind}: unknown place {request.place!r}; expected "
                           f"one of {', '.join(surfaced)}")
        if request.object is not None and request.object not in objects:
            raise SimError(f"task {request.kind}: no object {request.object!r} in this room")
        if request.seconds is not None and not request.seconds > 0:
            raise SimError(f"task {request.kind}: seconds must be positive")
