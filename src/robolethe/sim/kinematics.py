"""The kinematics pass: sample a plan at the state and frame times.

Everything a frame needs (robot and person pose, every object's pose, the camera's view
matrix) is computed here, in one process, before any rendering. The render workers then only
draw what they are given, so their output cannot depend on which worker drew which frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from robolethe.geometry import wrap_angle
from robolethe.sim.robot import WHEEL_RADIUS, WHEEL_SEPARATION, Frame, J, Person, Tiago
from robolethe.sim.tasks import ObjectPhase, Plan

STATE_HZ = 100
FRAME_HZ = 30
NS = 1_000_000_000

#: ``holder`` codes in the ground truth.
RESTING, HELD_BY_ROBOT, HELD_BY_PERSON, MOVING = 0, 1, 2, 3


def sample_times_ns(duration_s: float, rate_hz: int) -> np.ndarray:
    """Sample times ``k · 1e9 // rate`` (integer ns) for every k with time < duration."""
    count = int(math.ceil(duration_s * rate_hz - 1e-9))
    return (np.arange(count, dtype=np.int64) * NS) // rate_hz


@dataclass
class Kinematics:
    """The sampled episode.

    Attributes:
        state_times_ns: [S] robot-state times (100 Hz).
        global_pose: [S, 3] x, y (metres), yaw (radians, in (-π, π]).
        joints: [S, len(JOINT_NAMES)] joint positions.
        frame_times_ns: [F] camera frame times (30 Hz).
        frame_pose: [F, 3] global pose at each frame.
        frame_joints: [F, n_joints] joints at each frame.
        person_arm: [F, 2] the person's right-arm angles.
        object_poses: [F, N, 7] each object's bottom-centre pose (x, y, z, qx, qy, qz, qw).
        holder: [F, N] int8, one of RESTING, HELD_BY_ROBOT, HELD_BY_PERSON, MOVING.
        camera_poses: [F, 7] the head camera's optical frame (z forward, x right, y down).
        view_matrices: [F, 16] pybullet/OpenGL view matrix (column-major) per frame.
    """

    state_times_ns: np.ndarray
    global_pose: np.ndarray
    joints: np.ndarray
    frame_times_ns: np.ndarray
    frame_pose: np.ndarray
    frame_joints: np.ndarray
    person_arm: np.ndarray
    object_poses: np.ndarray
    holder: np.ndarray
    camera_poses: np.ndarray
    view_matrices: np.ndarray


def wheel_angles(base: np.ndarray) -> np.ndarray:
    """Wheel rotations (right, left) of a differential drive following ``base`` samples.

    Args:
        base: [S, 3] x, y, unwrapped yaw.

    Returns:
        [S, 2] cumulative wheel angles in radians, 0 at the first sample.
    """
    d = np.diff(base, axis=0)
    heading = base[:-1, 2] + d[:, 2] / 2
    forward = d[:, 0] * np.cos(heading) + d[:, 1] * np.sin(heading)
    right = (forward + d[:, 2] * WHEEL_SEPARATION / 2) / WHEEL_RADIUS
    left = (forward - d[:, 2] * WHEEL_SEPARATION / 2) / WHEEL_RADIUS
    out = np.zeros((len(base), 2))
    out[1:, 0] = np.cumsum(right)
    out[1:, 1] = np.cumsum(left)
    return out


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q: np.ndarray = q0 + s * (q1 - q0)
        unit: np.ndarray = q / np.linalg.norm(q)
        return unit
    theta = math.acos(dot)
    q = (math.sin((1 - s) * theta) * q0 + math.sin(s * theta) * q1) / math.sin(theta)
    return q / np.linalg.norm(q)


def view_matrix(camera: Frame) -> np.ndarray:
    """OpenGL view matrix (column-major, 16 floats) of an optical frame.

    The optical frame looks along +z with +y down; OpenGL's camera looks along −z with +y
    up, so its axes are (x, −y, −z) of the optical frame.
    """
    rot = camera.rot
    axes = np.stack([rot[:, 0], -rot[:, 1], -rot[:, 2]])   # rows: camera axes in world
    view = np.eye(4)
    view[:3, :3] = axes
    view[:3, 3] = -axes @ camera.pos
    return view.T.reshape(-1)


def run_kinematics(plan: Plan, tiago: Tiago, person: Person, object_names: list[str],
                   progress: Callable[[int], None] | None = None) -> Kinematics:
    """Sample ``plan`` at 100 Hz (state) and 30 Hz (frames).

    Args:
        plan: the planned episode.
        tiago: kinematic model (for the camera and the hand).
        person: the person's model (for the objects they hold).
        object_names: object order of the output arrays.
        progress: called with the number of frames done, now and then.

    Returns:
        The sampled kinematics.
    """
    state_ns = sample_times_ns(plan.duration, STATE_HZ)
    frame_ns = sample_times_ns(plan.duration, FRAME_HZ)
    robot_states = plan.robot.sample(state_ns / NS)
    base_unwrapped = robot_states[:, :3]
    joints = robot_states[:, 3:].copy()
    wheels = wheel_angles(base_unwrapped)
    joints[:, J["wheel_right_joint"]] = wheels[:, 0]
    joints[:, J["wheel_left_joint"]] = wheels[:, 1]
    pose = base_unwrapped.copy()
    pose[:, 2] = wrap_angle(pose[:, 2])

    frame_states = plan.robot.sample(frame_ns / NS)
    frame_base = frame_states[:, :3]
    frame_joints = frame_states[:, 3:].copy()
    for k, name in enumerate(("wheel_right_joint", "wheel_left_joint")):
        frame_joints[:, J[name]] = np.interp(frame_ns, state_ns, wheels[:, k])
    person_arm = plan.person.sample(frame_ns / NS)

    n_frames, n_objects = len(frame_ns), len(object_names)
    object_poses = np.zeros((n_frames, n_objects, 7))
    holder = np.zeros((n_frames, n_objects), dtype=np.int8)
    camera_poses = np.zeros((n_frames, 7))
    views = np.zeros((n_frames, 16))
    phases = [plan.phases[name] for name in object_names]
    starts = [np.array([ph.start for ph in plist]) for plist in phases]
    for f in range(n_frames):
        t = frame_ns[f] / NS
        tiago.set_state(frame_base[f], frame_joints[f])
        camera = tiago.camera_frame()
        camera_poses[f] = camera.pose7()
        views[f] = view_matrix(camera)
        hand: Frame | None = None
        palm: Frame | None = None
        for k, plist in enumerate(phases):
            phase = plist[int(np.searchsorted(starts[k], t, side="right")) - 1]
            if phase.kind == "rest":
                object_poses[f, k] = phase.pose
                continue
            if phase.kind == "robot":
                if hand is None:
                    hand = tiago.grasp_frame()
                object_poses[f, k] = hand.compose(phase.offset).pose7()  # type: ignore[arg-type]
                holder[f, k] = HELD_BY_ROBOT
            elif phase.kind == "person":
                if palm is None:
                    person.set_arm(person_arm[f])
                    palm = person.palm_frame()
                object_poses[f, k] = palm.compose(phase.offset).pose7()  # type: ignore[arg-type]
                holder[f, k] = HELD_BY_PERSON
            else:
                object_poses[f, k] = _move_pose(phase, t)
                holder[f, k] = MOVING
        if progress and (f % 256 == 255 or f == n_frames - 1):
            progress(f + 1)
    frame_pose = frame_base.copy()
    frame_pose[:, 2] = wrap_angle(frame_pose[:, 2])
    return Kinematics(state_ns, pose, joints, frame_ns, frame_pose, frame_joints, person_arm,
                      object_poses, holder, camera_poses, views)


def _move_pose(phase: ObjectPhase, t: float) -> np.ndarray:
    """Pose on a ``move`` phase: a minimum-jerk arc 8 cm high, orientation slerped."""
    assert phase.pose is not None and phase.to_pose is not None and phase.end is not None
    tau = min(max((t - phase.start) / (phase.end - phase.start), 0.0), 1.0)
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    pos = phase.pose[:3] + s * (phase.to_pose[:3] - phase.pose[:3])
    pos[2] += 0.08 * math.sin(math.pi * s)
    return np.concatenate([pos, _slerp(phase.pose[3:], phase.to_pose[3:], s)])

