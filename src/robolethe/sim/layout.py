"""What an episode folder holds: its file names, and whether a folder is a whole episode.

Import-cheap (no simulator, no NumPy), so the readers of episodes (the experiment, the demo,
encoder training, bag export) name the files without loading the simulator.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["CONTACT_SHEET", "EPISODE_JSON", "GROUND_TRUTH", "RAW_LTM", "is_episode"]

#: The LTM recorded with policy "none": Vision and RobotState memories.
RAW_LTM = "raw.ltm"
#: Object poses and per-frame visibility from the simulator (never in the memory).
GROUND_TRUTH = "ground_truth.npz"
#: Seed, duration, objects, rates, joint names, camera, tasks, generator version.
EPISODE_JSON = "episode.json"
#: Sampled head-camera frames with their times.
CONTACT_SHEET = "contact_sheet.png"


def is_episode(directory: str | Path) -> bool:
    """Whether ``directory`` holds a finished episode (its raw LTM and its ``episode.json``).

    The simulator writes ``episode.json`` last, so an interrupted render is not an episode.
    """
    folder = Path(directory)
    return (folder / RAW_LTM).is_file() and (folder / EPISODE_JSON).is_file()
