"""The simulated household: episodes of a TIAGo robot doing chores among 40 objects.

A raw episode is an LTM recorded with policy ``none`` (head-camera RGB at 30 Hz, global pose
and joint positions at 100 Hz) plus the simulator's ground truth (docs/internals.md, "Simulator").

    >>> from pathlib import Path
    >>> from robolethe import Policy
    >>> from robolethe.sim import iter_episode, simulate
    >>> from robolethe.eval.experiment import replay_stream
    >>> ep = simulate(512, seed=1, n_objects=40, out_dir="data/episodes/ep1")
    >>> replay_stream(iter_episode(ep), Path("ep1-table1-2.ltm"), Policy.load("table1-2"))

The simulator (pybullet, the scene, the planner) is imported on first use of a name below,
so that importing a part of this package (``robolethe.sim.cli``, ``robolethe.episode``)
stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from robolethe.episode import (
        JOINTS_ID,
        POSE_ID,
        VISION_ID,
        iter_episode,
        load_episode_meta,
        load_ground_truth,
    )
    from robolethe.sim.episode import DEFAULT_RESOLUTION, simulate
    from robolethe.sim.errors import SimError
    from robolethe.sim.preview import write_contact_sheet
    from robolethe.sim.tasks import TaskRequest

#: Each public name and the module that defines it.
_HOMES = {
    "DEFAULT_RESOLUTION": "robolethe.sim.episode",
    "JOINTS_ID": "robolethe.episode",
    "POSE_ID": "robolethe.episode",
    "VISION_ID": "robolethe.episode",
    "iter_episode": "robolethe.episode",
    "load_episode_meta": "robolethe.episode",
    "load_ground_truth": "robolethe.episode",
    "simulate": "robolethe.sim.episode",
    "SimError": "robolethe.sim.errors",
    "write_contact_sheet": "robolethe.sim.preview",
    "TaskRequest": "robolethe.sim.tasks",
}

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
    "simulate",
    "write_contact_sheet",
]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(home), name)
