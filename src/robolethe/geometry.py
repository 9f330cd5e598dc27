"""Rotations and rigid transforms shared by the simulator, the bag converters and the TF tree.

Angles are in radians; quaternions are ``(x, y, z, w)``, the ROS order. The quaternion
products of 3-D transforms are transforms3d's (``transforms3d.quaternions``: w-first, tested
upstream; what ROS 2's ``tf_transformations`` is built on), so this module only reorders
components. A transform is ``(translation (3,), rotation (x, y, z, w))``: it maps points of
the child frame into the parent frame, ``p_parent = R · p_child + t``, as a TF edge parent →
child does. Imports nothing of robolethe, so any layer may use it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeVar

import numpy as np
from transforms3d import quaternions as _q  # type: ignore[import-untyped]

__all__ = ["IDENTITY", "Transform", "compose", "invert", "quaternion_of_yaw", "transform_point",
           "wrap_angle"]

Angle = TypeVar("Angle", float, np.ndarray)

#: ``(translation, rotation x y z w)``, both tuples of floats.
Transform = tuple[tuple[float, float, float], tuple[float, float, float, float]]

IDENTITY: Transform = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def quaternion_of_yaw(yaw: float) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) of a rotation by ``yaw`` rad about +z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def wrap_angle(angle: Angle) -> Angle:
    """An angle (or array of angles) into [-π, π): the same direction, the short way round."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _wxyz(q: Sequence[float]) -> np.ndarray:
    return np.array([q[3], q[0], q[1], q[2]], np.float64)


def _xyzw(q: np.ndarray) -> tuple[float, float, float, float]:
    return float(q[1]), float(q[2]), float(q[3]), float(q[0])


def _t3(v: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def compose(a: Transform, b: Transform) -> Transform:
    """``a`` followed by ``b``: with a = parent → mid and b = mid → child, parent → child."""
    (ta, qa), (tb, qb) = a, b
    wa = _wxyz(qa)
    moved = _q.rotate_vector(np.asarray(tb, np.float64), wa, is_normalized=False)
    return (_t3(np.asarray(ta, np.float64) + moved),
            _xyzw(_q.qmult(wa, _wxyz(qb))))


def invert(a: Transform) -> Transform:
    """The inverse transform (child → parent for a = parent → child)."""
    t, q = a
    qi = _q.qinverse(_wxyz(q))
    return _t3(-_q.rotate_vector(np.asarray(t, np.float64), qi, is_normalized=False)), _xyzw(qi)


def transform_point(a: Transform, point: Sequence[float]) -> tuple[float, float, float]:
    """A point of a's child frame in its parent frame."""
    t, q = a
    return _t3(np.asarray(t, np.float64)
               + _q.rotate_vector(np.asarray(point, np.float64), _wxyz(q), is_normalized=False))
