"""The simulated household: episodes of a TIAGo robot doing chores among 40 objects.

A raw episode is an LTM recorded with policy ``none`` (head-camera RGB at 30 Hz, global pose
and joint positions at 100 Hz) plus the simulator's ground truth beside it (DESIGN.md §8).

    >>> from robolethe.sim import simulate, replay
    >>> from robolethe import Memory
    >>> ep = simulate(512, seed=1, n_objects=40, out_dir="data/episodes/ep1")
    >>> with Memory("ep1-table1-2.ltm", policy="table1-2") as memory:
    ...     replay(ep, memory)
"""

from __future__ import annotations

from robolethe.sim.episode import (
    DEFAULT_RESOLUTION,
    JOINTS_ID,
    POSE_ID,
    VISION_ID,
    iter_episode,
    load_episode_meta,
    load_ground_truth,
    replay,
    simulate,
)
from robolethe.sim.errors import SimError
from robolethe.sim.preview import write_contact_sheet
from robolethe.sim.tasks import TaskRequest

__all__ = [
    "DEFAULT_RESOLUTION",
    "JOINTS_ID",
    "POSE_ID",
    "SimError",
    "TaskRequest",
    "VISION_ID",
    "iter_episode",
    "load_episode_meta",
    "load_ground_truth",
    "replay",
    "simulate",
    "write_contact_sheet",
]
