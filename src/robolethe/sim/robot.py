"""TIAGo's kinematics in pybullet: state, forward kinematics, head aiming, arm IK; the person.

The robot is driven kinematically: its base pose and joint positions are set, never
simulated. That keeps the episode a pure function of the seed, and it is all the experiments
need (what the head camera sees, and the robot's state).

Proprioception is :data:`JOINT_NAMES` (wheels, torso, head pan/tilt, the 7-joint arm, the
three actuated Hey5 finger joints); the passive finger joints follow the actuated ones as in
PAL's Gazebo model and are not recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from robolethe.geometry import quaternion_of_yaw
from robolethe.sim.assets import finger_coupling

ARM_JOINTS = tuple(f"arm_{i}_joint" for i in range(1, 8))
HAND_JOINTS = ("hand_thumb_joint", "hand_index_joint", "hand_mrl_joint")
#: The recorded joint positions, in this order (radians; the torso lift in metres).
JOINT_NAMES: tuple[str, ...] = (
    "wheel_right_joint", "wheel_left_joint", "torso_lift_joint", "head_1_joint",
    "head_2_joint", *ARM_JOINTS, *HAND_JOINTS,
)
J = {name: i for i, name in enumerate(JOINT_NAMES)}
ARM = np.array([J[n] for n in ARM_JOINTS])
HAND = np.array([J[n] for n in HAND_JOINTS])

#: PMB2 base (TIAGo's mobile base): wheel radius and separation, metres.
WHEEL_RADIUS = 0.0985
WHEEL_SEPARATION = 0.4044

CAMERA_LINK = "xtion_rgb_optical_frame"
GRASP_LINK = "hand_grasping_frame"

#: PAL's "home" (tucked) arm configuration.
ARM_TUCKED = np.array([0.20, -1.34, -0.20, 1.94, -1.57, 1.37, 0.0])
HAND_OPEN = np.zeros(3)
HAND_CLOSED = np.array([2.2, 2.6, 2.6])

#: Gepetto human, right arm: shoulder flexion / elbow flexion (radians) per pose.
PERSON_ARM = {
    "rest": (0.05, 0.15),
    "reach": (0.95, 0.55),
    "hold": (0.35, 1.55),
}
PERSON_JOINTS = ("right_shoulder_Z", "right_elbow_Z")
PERSON_HAND_LINK = "right_hand"
#: From the person's wrist frame to the middle of the palm, in that frame (the model is y-up:
#: the hand hangs along -y).
PERSON_PALM = np.array([0.0, -0.08, 0.0])


def rotation_vector(rot: np.ndarray) -> np.ndarray:
    """Axis × angle of a rotation matrix (robust near 0 and π)."""
    cos = float(np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0))
    angle = math.acos(cos)
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    norm = float(np.linalg.norm(axis))
    if norm < 1e-9:
        _, vectors = np.linalg.eigh((rot + np.eye(3)) / 2.0)
        return vectors[:, -1] * angle
    return axis / norm * angle


@dataclass(frozen=True)
class Frame:
    """A rigid transform: position [3] and rotation matrix [3, 3] (world frame)."""

    pos: np.ndarray
    rot: np.ndarray

    def compose(self, other: Frame) -> Frame:
        """self ∘ other."""
        return Frame(self.pos + self.rot @ other.pos, self.rot @ other.rot)

    def inverse(self) -> Frame:
        return Frame(-self.rot.T @ self.pos, self.rot.T)

    def quaternion(self) -> np.ndarray:
        """Rotation as quaternion [x, y, z, w]."""
        return quaternion_from_matrix(self.rot)

    def pose7(self) -> np.ndarray:
        return np.concatenate([self.pos, self.quaternion()])


def quaternion_from_matrix(rot: np.ndarray) -> np.ndarray:
    """Rotation matrix → quaternion [x, y, z, w] with w ≥ 0 (one sign, for stable hashes)."""
    m = rot
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = math.sqrt(trace + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    quat = np.asarray(q)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Quaternion [x, y, z, w] → rotation matrix."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def grasp_rotation(yaw: float, pitch: float = 0.0) -> np.ndarray:
    """Orientation of TIAGo's grasping frame for a side grasp.

    The frame's x axis (along the fingers) points along ``yaw`` and ``pitch`` radians down,
    its z axis up (tilted with the pitch), so an upright object stays upright.
    """
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    x = np.array([cy * cp, sy * cp, -sp])
    z = np.array([cy * sp, sy * sp, cp])
    return np.stack([x, np.cross(z, x), z], axis=1)


class Tiago:
    """TIAGo in one pybullet client: set its state, read frames, solve head and arm poses.

    Args:
        pb: the pybullet module.
        client: physics client ID.
        body: TIAGo's body ID.
    """

    def __init__(self, pb: Any, client: int, body: int) -> None:
        self.pb, self.client, self.body = pb, client, body
        n = pb.getNumJoints(body, physicsClientId=client)
        infos = [pb.getJointInfo(body, j, physicsClientId=client) for j in range(n)]
        self.joint_index = {i[1].decode(): i[0] for i in infos}
        self.link_index = {i[12].decode(): i[0] for i in infos}
        self.movable = [i[0] for i in infos if i[2] != pb.JOINT_FIXED]
        self.lower = np.array([infos[self.joint_index[n]][8] for n in JOINT_NAMES])
        self.upper = np.array([infos[self.joint_index[n]][9] for n in JOINT_NAMES])
        # Continuous wheel joints report no limits.
        self.lower[:2], self.upper[:2] = -np.inf, np.inf
        self._recorded = [self.joint_index[n] for n in JOINT_NAMES]
        self._coupled = [(self.joint_index[v], J[a], f) for v, (a, f) in
                         sorted(finger_coupling().items()) if v in self.joint_index]
        self._coupled_upper = np.array([infos[j][9] for j, _, _ in self._coupled])
        self._arm_columns = [self.movable.index(self.joint_index[n]) for n in ARM_JOINTS]
        self.camera_link = self.link_index[CAMERA_LINK]
        self.grasp_link = self.link_index[GRASP_LINK]

    def set_state(self, base: np.ndarray, q: np.ndarray) -> None:
        """Pose the robot: base [x, y, yaw] and joints ``q`` in :data:`JOINT_NAMES` order."""
        pb, c = self.pb, self.client
        pb.resetBasePositionAndOrientation(self.body, [float(base[0]), float(base[1]), 0.0],
                                           quaternion_of_yaw(float(base[2])), physicsClientId=c)
        for joint, value in zip(self._recorded, q, strict=False):
            pb.resetJointState(self.body, joint, float(value), physicsClientId=c)
        for (joint, actuated, factor), upper in zip(self._coupled, self._coupled_upper,
                                                    strict=False):
            value = min(max(q[actuated] * factor, 0.0), upper)
            pb.resetJointState(self.body, joint, value, physicsClientId=c)

    def set_arm(self, q_arm: np.ndarray) -> None:
        for name, value in zip(ARM_JOINTS, q_arm, strict=False):
            self.pb.resetJointState(self.body, self.joint_index[name], float(value),
                                    physicsClientId=self.client)

    def link_frame(self, link: int) -> Frame:
        """World frame of a link (its URDF frame), after the last :meth:`set_state`."""
        state = self.pb.getLinkState(self.body, link, computeForwardKinematics=True,
                                     physicsClientId=self.client)
        return Frame(np.array(state[4]), matrix_from_quaternion(np.array(state[5])))

    def camera_frame(self) -> Frame:
        """The head camera's optical frame: z forward, x right, y down (ROS convention)."""
        return self.link_frame(self.camera_link)

    def grasp_frame(self) -> Frame:
        return self.link_frame(self.grasp_link)

    def aim_head(self, base: np.ndarray, q: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Head pan/tilt that put ``target`` (world) in the image centre, within limits.

        Args:
            base: base pose [x, y, yaw].
            q: joint positions (torso and arm as they will be).
            target: world point to look at.

        Returns:
            ``q`` with ``head_1_joint`` and ``head_2_joint`` set.
        """
        q = q.copy()
        for _ in range(6):
            self.set_state(base, q)
            cam = self.camera_frame()
            local = cam.rot.T @ (target - cam.pos)
            # Image-plane angles of the target; the head's pan turns the image x, its tilt
            # the image y. Newton steps with the measured sign of each joint's effect.
            err = np.array([math.atan2(local[0], local[2]), math.atan2(local[1], local[2])])
            if np.abs(err).max() < 1e-3:
                break
            q[J["head_1_joint"]] -= err[0]
            q[J["head_2_joint"]] -= err[1]
            q = np.clip(q, self.lower, self.upper)
        return q

    def solve_arm(self, base: np.ndarray, q: np.ndarray, target: Frame,
                  rest: np.ndarray = ARM_TUCKED, iterations: int = 150
                  ) -> tuple[np.ndarray, float, float]:
        """Damped-least-squares IK of the 7 arm joints for the grasping frame.

        Only the arm moves; base, torso and head stay as given. A null-space term pulls
        towards ``rest`` so that the arm stays in natural, elbow-out configurations. Gives
        up early when the error stalls far from the target (an unreachable target is the
        common case while the planner searches for a base pose).

        Args:
            base: base pose [x, y, yaw].
            q: current joint positions (start of the search).
            target: desired grasping frame (world).
            rest: preferred arm configuration.
            iterations: at most this many steps.

        Returns:
            (q with the arm solved, position error in metres, rotation error in radians).
        """
        pb, c = self.pb, self.client
        self.set_state(base, q)
        movable = np.array([pb.getJointState(self.body, j, physicsClientId=c)[0]
                            for j in self.movable])
        q_arm = q[ARM].copy()
        cy, sy = math.cos(float(base[2])), math.sin(float(base[2]))
        base_rot = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        lower, upper = self.lower[ARM], self.upper[ARM]
        zeros = [0.0] * len(self.movable)
        pos_err = rot_err = math.inf
        for iteration in range(iterations):
            self.set_arm(q_arm)
            movable[self._arm_columns] = q_arm
            state = pb.getLinkState(self.body, self.grasp_link, computeForwardKinematics=True,
                                    physicsClientId=c)
            pos = np.array(state[4])
            rot = matrix_from_quaternion(np.array(state[5]))
            error = np.concatenate([target.pos - pos, 0.5 * rotation_vector(target.rot @ rot.T)])
            pos_err = float(np.linalg.norm(error[:3]))
            rot_err = 2 * float(np.linalg.norm(error[3:]))
            if pos_err < 5e-4 and rot_err < 2e-3:
                break
            if (iteration == 25 and pos_err > 0.05) or (iteration == 60 and pos_err > 0.01):
                break
            # The Jacobian's point is given in the link's centre-of-mass frame; we want the
            # URDF frame's origin. pybullet expresses the result in the base frame.
            com_rot = matrix_from_quaternion(np.array(state[1]))
            local = com_rot.T @ (pos - np.array(state[0]))
            lin, ang = pb.calculateJacobian(self.body, self.grasp_link, local.tolist(),
                                            movable.tolist(), zeros, zeros, physicsClientId=c)
            jac = np.vstack([base_rot @ np.asarray(lin)[:, self._arm_columns],
                             base_rot @ np.asarray(ang)[:, self._arm_columns]])
            step = jac.T @ np.linalg.solve(jac @ jac.T + 0.05 ** 2 * np.eye(6), error)
            null = np.eye(7) - np.linalg.pinv(jac) @ jac
            step += null @ (0.1 * (rest - q_arm))
            q_arm = np.clip(q_arm + np.clip(step, -0.2, 0.2), lower, upper)
        out = q.copy()
        out[ARM] = q_arm
        return out, pos_err, rot_err


class Person:
    """The person who takes hand-overs: a static Gepetto human with an animated right arm.

    Args:
        pb: the pybullet module.
        client: physics client ID.
        body: the person's body ID.
    """

    def __init__(self, pb: Any, client: int, body: int) -> None:
        self.pb, self.client, self.body = pb, client, body
        n = pb.getNumJoints(body, physicsClientId=client)
        infos = [pb.getJointInfo(body, j, physicsClientId=client) for j in range(n)]
        index = {i[1].decode(): i[0] for i in infos}
        self.joints = [index[name] for name in PERSON_JOINTS]
        self.hand = {i[12].decode(): i[0] for i in infos}[PERSON_HAND_LINK]
        # The left arm hangs relaxed for the whole episode.
        for name, value in (("left_shoulder_Z", 0.05), ("left_elbow_Z", 0.15)):
            pb.resetJointState(body, index[name], value, physicsClientId=client)

    def set_arm(self, arm: np.ndarray) -> None:
        """Right shoulder and elbow flexion, radians."""
        for joint, value in zip(self.joints, arm, strict=False):
            self.pb.resetJointState(self.body, joint, float(value), physicsClientId=self.client)

    def palm_frame(self) -> Frame:
        """World frame at the middle of the right palm (the wrist frame's axes)."""
        state = self.pb.getLinkState(self.body, self.hand, computeForwardKinematics=True,
                                     physicsClientId=self.client)
        wrist = Frame(np.array(state[4]), matrix_from_quaternion(np.array(state[5])))
        return Frame(wrist.pos + wrist.rot @ PERSON_PALM, wrist.rot)
