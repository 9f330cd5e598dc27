"""The episode folder: its file names, the entities it records, and reading it.

An episode folder (``robolethe simulate`` writes one) holds::

    raw.ltm             the LTM recorded with policy "none": Vision and RobotState memories
    ground_truth.npz    object poses and per-frame visibility from the simulator (never in
                        the memory)
    episode.json        seed, duration, profile, objects, rates, joint names, camera
                        intrinsics, the task list, objects moved by others (relocations),
                        generator version and generation time
    contact_sheet.png   sampled head-camera frames with their times

Everything that reads episodes (the evaluation, encoder training, bag export, the viewer)
names the files and entities from here, without loading the simulator. Import-cheap: NumPy
and the store are imported by the functions that read.
"""

from __future__ import annotations

import heapq
import json
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robolethe.errors import RoboletheError

if TYPE_CHECKING:
    import numpy as np

__all__ = ["CONTACT_SHEET", "EPISODE_JSON", "GROUND_TRUTH", "JOINTS_ID", "POSE_ID", "RAW_LTM",
           "VISION_ID", "EpisodeError", "is_episode", "iter_episode", "load_episode_meta",
           "load_ground_truth"]

#: The LTM recorded with policy "none": Vision and RobotState memories.
RAW_LTM = "raw.ltm"
#: Object poses and per-frame visibility from the simulator (never in the memory).
GROUND_TRUTH = "ground_truth.npz"
#: Seed, duration, objects, rates, joint names, camera, tasks, generator version.
EPISODE_JSON = "episode.json"
#: Sampled head-camera frames with their times.
CONTACT_SHEET = "contact_sheet.png"

#: The head camera's RGB frames.
VISION_ID = "Vision/ImageRGB/head_camera/rgb"
#: The robot's global pose (x, y, yaw).
POSE_ID = "RobotState/Localization/tiago/global_pose"
#: The robot's joint positions.
JOINTS_ID = "RobotState/Proprioception/tiago/joints"


class EpisodeError(RoboletheError):
    """A folder is not a (whole) episode, or a file of it is missing."""


def is_episode(directory: str | Path) -> bool:
    """Whether ``directory`` holds a finished episode (its raw LTM and its ``episode.json``).

    The simulator writes ``episode.json`` last, so an interrupted render is not an episode.
    """
    folder = Path(directory)
    return (folder / RAW_LTM).is_file() and (folder / EPISODE_JSON).is_file()


def load_episode_meta(episode_dir: str | Path) -> dict[str, Any]:
    """The episode's ``episode.json``.

    Raises:
        EpisodeError: if the directory holds no episode.
    """
    path = Path(episode_dir) / EPISODE_JSON
    if not path.is_file():
        raise EpisodeError(f"{episode_dir} holds no episode (no {EPISODE_JSON}); generate one "
                           "with `robolethe simulate`")
    meta: dict[str, Any] = json.loads(path.read_text())
    return meta


def load_ground_truth(episode_dir: str | Path) -> dict[str, np.ndarray]:
    """The episode's ground truth, as arrays.

    Keys: ``object_names`` [N], ``frame_times_ns`` [F], ``object_poses`` [F, N, 7],
    ``holder`` [F, N] (0 resting, 1 robot, 2 person, 3 moving), ``visible_pixels`` [F, N],
    ``bbox`` [F, N, 4] (x0, y0, x1, y1; -1 if not visible), ``camera_poses`` [F, 7],
    ``robot_pose`` [F, 3], ``intrinsics`` [3, 3], ``event_times_ns`` / ``event_object`` /
    ``event_holder`` [E] (each change of an object's holder).

    Raises:
        EpisodeError: if the file is missing.
    """
    import numpy as np

    path = Path(episode_dir) / GROUND_TRUTH
    if not path.is_file():
        raise EpisodeError(f"{episode_dir} has no {GROUND_TRUTH}")
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def iter_episode(episode_dir: str | Path, with_data: bool = True
                 ) -> Iterator[tuple[str, Any]]:
    """Every snapshot of a raw episode, in time order across entities.

    Snapshots at the same time come in entity-ID order (robot state before the frame).

    Args:
        episode_dir: the episode directory.
        with_data: load the fields (``False``: times only, much faster).

    Yields:
        (entity ID text, :class:`~robolethe.Snapshot`).

    Raises:
        EpisodeError: if the directory holds no raw LTM.
    """
    from robolethe.store import open_ltm

    path = Path(episode_dir) / RAW_LTM
    if not path.is_file():
        raise EpisodeError(f"{episode_dir} has no {RAW_LTM}")
    with open_ltm(path) as ltm:
        ids = sorted(str(e) for e in ltm.entities())
        streams = [_tagged(ltm.iter_forward(eid, with_data), order, eid)
                   for order, eid in enumerate(ids)]
        for _, _, eid, snap in heapq.merge(*streams, key=lambda item: (item[0], item[1])):
            yield eid, snap


def _tagged(snaps: Iterator[Any], order: int, eid: str) -> Iterator[tuple[int, int, str, Any]]:
    for snap in snaps:
        yield snap.time_ns, order, eid, snap
