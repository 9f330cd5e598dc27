"""Simulated episodes in the viewer: "where did I last see X?" and the top-down map.

An episode folder of ``robolethe simulate`` holds ``episode.json`` (objects, room, places),
``raw.ltm`` and ``ground_truth.npz``. The viewer answers "where did I last see X as of t?" the
way the project's task does (:mod:`robolethe.eval.localization`): search the kept camera
frames backward from t until the pixel detector (:mod:`robolethe.eval.detector`) finds the
object, then ask the robot state where the robot was. Two references are shown beside the
answer: the same search over every raw frame (the episode without forgetting, from the
detection cache that ``robolethe evaluate`` / ``experiment`` leave in ``EPISODE/cache``; the
project scores answers against it, within 0.5 m) and the ground truth (the last frame in which
the renderer saw at least :data:`VISIBLE_PIXELS` pixels of the object).

Detections of a raw frame are read from that cache when it matches the episode (the store is
lossless, so a kept raw frame has the recorded bytes); frames recalled from latents, and
every frame when there is no cache, are detected here, memoised per frame, for at most
:data:`SEARCH_BUDGET_S` seconds per question. Nothing is written into the episode folder.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robolethe.episode import POSE_ID, VISION_ID
from robolethe.store.reader import SQLiteReader
from robolethe.viewer.errors import ViewerError
from robolethe.viewer.index import MemoryIndex, ns

#: Ground truth counts an object as seen in a frame from this many visible pixels on (the
#: detector's recall is measured above 10 pixels, ``robolethe detector-check``).
VISIBLE_PIXELS = 10
#: Seconds one question may spend running the detector on frames.
SEARCH_BUDGET_S = 20.0
#: The project's tolerance for a correct answer (metres).
TOLERANCE_M = 0.5
#: Most poses sent for the map.
MAP_POINTS = 4000


@dataclass
class _Cache:
    times: NDArray[np.int64]
    objects: tuple[str, ...]
    found: NDArray[np.bool_]


class EpisodeContext:
    """What the viewer knows of the simulated episode an LTM comes from.

    Args:
        folder: the episode folder.
        meta: its ``episode.json``.

    Raises:
        ViewerError: ``episode.json`` lacks the simulator's objects, or the ground truth is
            damaged.
    """

    def __init__(self, folder: Path, meta: dict[str, Any]) -> None:
        from robolethe.eval.detector import ColourPairDetector, FrameDetector, ObjectModel

        self.folder = folder
        self.meta = meta
        try:
            self.models = [ObjectModel.from_json(o) for o in meta["objects"]]
        except (KeyError, TypeError, ValueError) as err:
            raise ViewerError(f"{folder / 'episode.json'} is not an episode of robolethe "
                              f"simulate (its objects cannot be read: {err!r})") from err
        self.objects = [m.name for m in self.models]
        self.detector = ColourPairDetector(self.models)
        self._frame_detector = FrameDetector.colour_pairs(self.models)
        self.ground_truth = _load_ground_truth(folder / "ground_truth.npz", self.objects)
        self._cache = self._load_cache()
        self._memo: dict[tuple[int, bool], frozenset[str]] = {}

    @staticmethod
    def find(ltm: Path, folder: Path | None) -> EpisodeContext | None:
        """The episode of ``ltm``: ``folder`` if given, else the LTM's own folder if it is one.

        Raises:
            ViewerError: ``folder`` is given but is not a simulated episode.
        """
        explicit = folder is not None
        where = folder if folder is not None else ltm.parent
        meta_path = where / "episode.json"
        if not meta_path.is_file():
            if explicit:
                raise ViewerError(f"{where} is not an episode folder (no episode.json)")
            return None
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as err:
            if explicit:
                raise ViewerError(f"{meta_path} cannot be read: {err}") from err
            return None
        if not isinstance(meta, dict) or "objects" not in meta:
            if explicit:
                raise ViewerError(f"{meta_path} is not an episode of robolethe simulate "
                                  "(no objects)")
            return None
        return EpisodeContext(where, meta)

    def _load_cache(self) -> _Cache | None:
        target = self.folder / "cache" / f"detections-{self._frame_detector.digest}.npz"
        if not target.is_file():
            return None
        try:
            with np.load(target, allow_pickle=False) as got:
                if (tuple(str(o) for o in got["objects"]) != self._frame_detector.objects
                        or str(got["key"]) != self._frame_detector.key):
                    return None
                return _Cache(got["times"].astype(np.int64), self._frame_detector.objects,
                              got["found"].astype(bool))
        except (OSError, KeyError, ValueError):
            return None  # a damaged cache is only slower: frames are detected here instead

    def check_matches(self, index: MemoryIndex) -> None:
        """Refuse an LTM whose camera frames are not this episode's (a wrong ``--episode``).

        Raises:
            ViewerError: a stored or forgotten frame time is not one of the episode's.
        """
        if VISION_ID not in index.entities:
            return
        if self.ground_truth is not None:
            times = self.ground_truth["frame_times_ns"]
        elif self._cache is not None:
            times = self._cache.times
        else:
            return
        vision = index.entity(VISION_ID)
        seen = np.concatenate([vision.stored_t, vision.forgot_t])
        unknown = seen[~np.isin(seen, times)]
        if unknown.size:
            raise ViewerError(f"{index.path} does not come from the episode {self.folder}: "
                              f"{unknown.size} of its {seen.size} camera frames are at times "
                              f"the episode has no frame at (first: {int(unknown[0])} ns)")

    def describe(self) -> dict[str, Any]:
        room = self.meta.get("room") or {}
        return {"folder": str(self.folder), "objects": self.objects,
                "seed": self.meta.get("seed"), "duration_s": self.meta.get("duration_s"),
                "profile": self.meta.get("profile"), "room": room,
                "ground_truth": self.ground_truth is not None,
                "detection_cache": self._cache is not None}

    # --- where did I last see X? ------------------------------------------------------------

    def where(self, index: MemoryIndex, reader: SQLiteReader, name: str, as_of_ns: int
              ) -> dict[str, Any]:
        """The memory's answer to "where did I last see ``name``?" as of ``as_of_ns``, with
        the no-forgetting reference and the ground truth.

        Raises:
            KeyError: ``name`` is not one of the episode's objects.
        """
        from robolethe.eval.localization import robot_position

        if name not in self.objects:
            raise KeyError(name)
        if VISION_ID not in index.entities:
            raise ViewerError(f"the memory has no camera entity {VISION_ID}")
        vision = index.entity(VISION_ID)
        index.wait_for_tiers()  # which kept frames are lossy: their detections are not cached
        times = vision.stored_t[:int(np.searchsorted(vision.stored_t, as_of_ns, side="right"))]
        rebuilt = np.isin(times, vision.rebuilt_t) | np.isin(times, vision.lossy_t)
        found_t, searched, complete, from_cache = self._search(
            reader, name, times, rebuilt)
        answer: dict[str, Any] = {"object": name, "as_of_ns": ns(as_of_ns),
                                  "frames_kept_before": int(times.size),
                                  "frames_detected": searched, "from_cache": from_cache,
                                  "complete": complete, "time_ns": ns(found_t),
                                  "position": None,
                                  "reconstructed": False}
        if found_t is not None:
            pos = robot_position(reader, found_t) if POSE_ID in index.entities else None
            answer["position"] = list(pos) if pos is not None else None
            answer["reconstructed"] = bool(vision.is_rebuilt(found_t))
        answer["reference"] = self._reference(name, as_of_ns)
        answer["ground_truth"] = self._truth(name, as_of_ns)
        ref = answer["reference"] or answer["ground_truth"]
        if ref and ref.get("position") and answer["position"]:
            err = math.dist(ref["position"], answer["position"])
            answer["error_m"] = err
            answer["correct"] = err <= TOLERANCE_M
            answer["compared_with"] = "reference" if answer["reference"] else "ground_truth"
        return answer

    def _search(self, reader: SQLiteReader, name: str, times: NDArray[np.int64],
                rebuilt: NDArray[np.bool_]) -> tuple[int | None, int, bool, int]:
        """Newest frame among ``times`` showing ``name``: (time, frames detected here,
        searched to the oldest frame, frames answered from the cache)."""
        col = self.objects.index(name)
        raw_hit = np.zeros(times.size, bool)
        known = np.zeros(times.size, bool)
        if self._cache is not None:
            pos = np.searchsorted(self._cache.times, times)
            ok = (pos < self._cache.times.size) & ~rebuilt
            ok[ok] = self._cache.times[pos[ok]] == times[ok]
            known = ok
            raw_hit[ok] = self._cache.found[pos[ok], col]
        # the newest frame the cache says shows it; frames newer than that still unknown
        hits = np.flatnonzero(raw_hit)
        floor = int(hits[-1]) if hits.size else -1
        pending = [i for i in range(times.size - 1, floor, -1) if not known[i]]
        detected = 0
        deadline = time.monotonic() + SEARCH_BUDGET_S
        for i in pending:
            if time.monotonic() > deadline:
                return None, detected, False, int(known.sum())
            t = int(times[i])
            key = (t, bool(rebuilt[i]))
            names = self._memo.get(key)
            if names is None:
                snap = reader.at_or_before(VISION_ID, t)
                if snap is None or snap.time_ns != t:
                    continue  # forgotten since the index was read
                image = np.asarray(snap["image"])
                names = frozenset(self.detector.names(_rgb(image)))
                self._memo[key] = names
                detected += 1
            if name in names:
                return t, detected, True, int(known.sum())
        return (int(times[floor]) if floor >= 0 else None), detected, True, int(known.sum())

    def _reference(self, name: str, as_of_ns: int) -> dict[str, Any] | None:
        """The same search over every raw frame (needs the detection cache)."""
        if self._cache is None:
            return None
        col = self._cache.objects.index(name)
        n = int(np.searchsorted(self._cache.times, as_of_ns, side="right"))
        hits = np.flatnonzero(self._cache.found[:n, col])
        if not hits.size:
            return {"time_ns": None, "position": None}
        t = int(self._cache.times[hits[-1]])
        return {"time_ns": ns(t), "position": self._robot_at(t)}

    def _truth(self, name: str, as_of_ns: int) -> dict[str, Any] | None:
        gt = self.ground_truth
        if gt is None:
            return None
        col = self.objects.index(name)
        n = int(np.searchsorted(gt["frame_times_ns"], as_of_ns, side="right"))
        seen = np.flatnonzero(gt["visible_pixels"][:n, col] >= VISIBLE_PIXELS)
        obj = gt["object_poses"][max(n - 1, 0), col, :2] if n else None
        out: dict[str, Any] = {"time_ns": None, "position": None,
                               "object_position": None if obj is None else obj.tolist()}
        if seen.size:
            i = int(seen[-1])
            out["time_ns"] = ns(int(gt["frame_times_ns"][i]))
            out["position"] = gt["robot_pose"][i, :2].tolist()
        return out

    def _robot_at(self, t: int) -> list[float] | None:
        gt = self.ground_truth
        if gt is None:
            return None
        i = int(np.searchsorted(gt["frame_times_ns"], t, side="right")) - 1
        x, y = gt["robot_pose"][max(i, 0), :2]
        return [float(x), float(y)]

    # --- the map -----------------------------------------------------------------------------

    def map_extras(self) -> dict[str, Any]:
        """Room, places and the whole recorded path (ground truth), for the map."""
        places = []
        for pname, place in (self.meta.get("places") or {}).items():
            for st in place.get("stations", []):
                places.append({"name": pname, "x": st[0], "y": st[1]})
        out: dict[str, Any] = {"room": self.meta.get("room"), "places": places}
        gt = self.ground_truth
        if gt is not None:
            xy = gt["robot_pose"][:, :2]
            step = max(1, xy.shape[0] // MAP_POINTS)
            out["true_path"] = np.round(xy[::step], 3).tolist()
        return out


def _rgb(image: NDArray[Any]) -> NDArray[np.uint8]:
    """The detector's input: uint8 HxWx3 RGB."""
    img = image
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img[:, :, :3].astype(np.uint8, copy=False))


def _load_ground_truth(path: Path, objects: list[str]) -> dict[str, NDArray[Any]] | None:
    if not path.is_file():
        return None
    keys = ("frame_times_ns", "visible_pixels", "robot_pose", "object_poses", "object_names")
    try:
        with np.load(path, allow_pickle=False) as got:
            gt = {k: got[k] for k in keys}
    except (OSError, KeyError, ValueError) as err:
        raise ViewerError(f"{path} is damaged: {err}") from err
    n = gt["frame_times_ns"].shape[0]
    if ([str(o) for o in gt["object_names"]] != objects
            or gt["visible_pixels"].shape != (n, len(objects))
            or gt["robot_pose"].shape[0] != n or gt["object_poses"].shape[:2] != (n, len(objects))):
        raise ViewerError(f"{path} does not match its episode.json (objects or frame counts "
                          "differ)")
    return gt


def robot_pose_entity(reader: SQLiteReader, index: MemoryIndex) -> str | None:
    """The entity the map draws: the simulator's global pose, else the one
    :func:`robolethe.recall.pose_entity` picks (a real robot's pose in the map), if it has a
    planar ``pose`` or a ``position`` field."""
    from robolethe.recall import pose_entity

    if POSE_ID in index.entities:
        return POSE_ID
    picked = pose_entity(reader)
    if picked is None or str(picked) not in index.entities:
        return None
    schema = index.entity(str(picked)).schema
    return str(picked) if ("pose" in schema or "position" in schema) else None


def pose_points(reader: SQLiteReader, index: MemoryIndex) -> dict[str, Any] | None:
    """The robot's kept (x, y) poses, thinned to :data:`MAP_POINTS`, or ``None`` without a
    pose entity (:func:`robot_pose_entity`)."""
    name = robot_pose_entity(reader, index)
    if name is None:
        return None
    entity = index.entity(name)
    key = "pose" if "pose" in entity.schema else "position"
    spec = entity.schema.get(key)  # the simulator's pose entity is taken on its name alone
    if spec is None or spec.kind != "array" or not spec.shape or spec.shape[-1] < 2:
        return None
    times, xy = [], []
    for t, value in reader.data_arrays(name, key):
        arr = np.asarray(value, np.float64).ravel()
        times.append(t)
        xy.append(arr[:2])
    if not times:
        return {"entity": name, "times": [], "xy": [], "total": 0}
    t_arr = np.array(times, np.int64)
    xy_arr = np.stack(xy)
    step = max(1, t_arr.size // MAP_POINTS)
    return {"entity": name, "times": [ns(t) for t in t_arr[::step].tolist()],
            "xy": np.round(xy_arr[::step], 3).tolist(), "total": int(t_arr.size)}


__all__ = ["POSE_ID", "VISION_ID", "EpisodeContext", "pose_points", "robot_pose_entity"]
