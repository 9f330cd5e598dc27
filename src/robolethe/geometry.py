"""Planar rotations shared by the simulator and the bag converters.

Angles are in radians; quaternions are ``(x, y, z, w)``, the ROS order. Imports nothing of
robolethe, so any layer may use it.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np

__all__ = ["quaternion_of_yaw", "wrap_angle"]

Angle = TypeVar("Angle", float, np.ndarray)


def quaternion_of_yaw(yaw: float) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) of a rotation by ``yaw`` rad about +z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def wrap_angle(angle: Angle) -> Angle:
    """An angle (or array of angles) into [-π, π): the same direction, the short way round."""
    return (angle + math.pi) % (2 * math.pi) - math.pi
