"""Sightings: keep the newest view of everything the robot's perception named.

The paper's task asks "where did I last see X?". Forgetting by content alone cannot know which
frame is the last view of X: a brief glimpse is as redundant to a pixel distance as any other
frame, and a budget spread over a long life keeps a frame every few seconds. A robot that runs
an object detector already knows what each frame shows. With ``[rule.sightings]`` a camera's
snapshots carry the names its perception gave them, as a text field (default ``labels``:
names separated by commas, ``"cup,plate"``; empty or missing: nothing named), and the memory
uses them twice:

- **Online** (:class:`SightingState`, consulted by :class:`~robolethe.filters.FilterChain`
  after its filters): a frame the filters reject is kept anyway if it names something whose
  newest kept sighting is ``min_interval_s`` or more older (or that no kept frame names). So
  the newest kept view of each name is never more than ``min_interval_s`` older than its
  newest offered one; the robot moves at most that long's travel between the two. Such a frame
  is recorded as a ``sightings`` decision in place of the rejecting filter's (score: the age
  of the newest kept sighting it renews, ms, ``None`` for a name never kept; threshold:
  ``min_interval_s`` in ms); every filter's state then takes it as kept (an adaptive
  threshold counts it against its rate). A reopened memory primes from its newest stored
  frames only, so a name not among them counts as never kept (its next frame is kept).
- **Offline** (:func:`newest_sightings`, used by
  :func:`robolethe.offline.evict.evict_to_budget`): the newest ``protect`` stored frames
  of each name are never evicted or demoted by a budget, and with ``pose`` naming a
  robot-state entity, neither is the newest pose stored at or before each of them (what
  answers "where was the robot then").

The protected frames are few (``protect`` per name ever seen: 40 objects, 40 frames), so a
budget still decides the rest; they are counted in its bytes. The names come from the robot;
the memory never runs a detector itself. With ``detections``, ``ingest`` takes them from the
bag's detections topic, joined to the frames by stamp within ``tolerance_s``
(:mod:`robolethe.io.detections`); :func:`robolethe.recall.last_seen` answers "where did I
last see X?" from them.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robolethe.filters.base import Decision, check_count, check_duration

MECHANISM = "sightings"


def labels_of(value: Any) -> frozenset[str]:
    """The names a ``labels`` field holds: comma-separated text, blanks ignored."""
    if value is None:
        return frozenset()
    if not isinstance(value, str):
        raise TypeError(f"a sightings field holds names as text (\"cup,plate\"), "
                        f"got {type(value).__name__}")
    return frozenset(part.strip() for part in value.split(",") if part.strip())


def format_labels(names: Iterable[str]) -> str:
    """The text a ``labels`` field stores for ``names`` (sorted, comma-separated).

    Raises:
        ValueError: a name that contains a comma or is blank.
    """
    out = sorted(set(names))
    for name in out:
        if "," in name or not name.strip():
            raise ValueError(f"a sighting's name must be non-blank text without commas, "
                             f"got {name!r}")
    return ",".join(out)


@dataclass(frozen=True)
class Sightings:
    """``[rule.sightings]``: what a rule's camera frames name, and how that protects them.

    Args:
        field: the text field with the names (comma-separated).
        min_interval_s: online, a frame the filters reject is kept if a name it carries has
            no kept sighting this recent (seconds, from 1 ns to 2**63 ns, about 292 years:
            it is held in integer ns and compared with the time between snapshot times).
        protect: offline, how many of the newest stored frames of each name a budget never
            evicts or demotes (an integer from 1 to 2**63 − 1).
        pose: a robot-state entity whose newest stored snapshot at or before each protected
            frame is protected too (``None``: none; ``"auto"``: the one
            :func:`robolethe.recall.pose_entity` picks in the LTM; unlike ``last-seen``, no
            fall-back to the TF tree).
        detections: where a bag's camera frames get their names (``None``: they carry them,
            as a robot commits them): ``"auto"`` (every Detection2DArray / Detection3DArray
            topic and every String topic ``…/labels``), or a topic name or a list of them;
            ``ingest`` writes them into ``field`` (:mod:`robolethe.io.detections`).
        tolerance_s: a frame takes the names of the detection stamped nearest its time
            within this many seconds (0: the same stamp only).

    Raises:
        ValueError: naming the parameter, for any value out of type or range.
    """

    field: str = "labels"
    min_interval_s: float = 0.5
    protect: int = 1
    pose: str | None = None
    detections: str | tuple[str, ...] | None = None
    tolerance_s: float = 0.02

    def __post_init__(self) -> None:
        if not isinstance(self.field, str) or not self.field:
            raise ValueError(f"`field` must be a field name, got {self.field!r}")
        object.__setattr__(self, "min_interval_s", check_duration(
            self.min_interval_s, "min_interval_s", positive=True))
        object.__setattr__(self, "protect", check_count(self.protect, "protect"))
        if self.pose is not None and self.pose != "auto":
            from robolethe.ids import MemoryID

            if not isinstance(self.pose, str):
                raise ValueError(f"`pose` must be an entity ID, got {self.pose!r}")
            pid = MemoryID.parse(self.pose)
            if pid.entity is None or pid.time_ns is not None:
                raise ValueError(f"`pose` must name one entity (no time), got {self.pose!r}")
        object.__setattr__(self, "detections", _topics(self.detections))
        object.__setattr__(self, "tolerance_s", check_duration(self.tolerance_s,
                                                               "tolerance_s"))

    def new_state(self) -> SightingState:
        return SightingState(round(self.min_interval_s * 1e9), self.field)

    def describe(self) -> str:
        pose = ("" if not self.pose else
                ", and the pose before each (the LTM's pose entity, as last-seen picks it)"
                if self.pose == "auto" else f", and the pose before each in {self.pose}")
        source = ""
        if self.detections is not None:
            topics = ("every detections topic" if self.detections == "auto"
                      else ", ".join(self.detections))
            source = (f" (a bag's frames named from {topics}, matched within "
                      f"{self.tolerance_s * 1e3:g} ms)")
        return (f"sightings in {self.field!r}{source}: online a name unseen for "
                f"{self.min_interval_s:g} s keeps its frame; offline the newest "
                f"{self.protect} frame(s) of each name are protected from the budget{pose}")


def _topics(value: object) -> str | tuple[str, ...] | None:
    """``detections``: ``None``, ``"auto"``, a topic name or a non-empty list of them."""
    if value is None or value == "auto":
        return value
    names = [value] if isinstance(value, str) else value
    if (not isinstance(names, (list, tuple)) or not names
            or not all(isinstance(t, str) and t.startswith("/") and len(t) > 1 for t in names)):
        raise ValueError(f'`detections` must be "auto", a topic name ("/detections") or a '
                         f"list of them, got {value!r}")
    return tuple(names)


@dataclass
class SightingState:
    """Per camera entity: when each name was last kept."""

    interval_ns: int
    key: str  # the field with the names
    last_kept: dict[str, int] = field(default_factory=dict)

    def renews(self, time_ns: int, fields: dict[str, Any]) -> Decision | None:
        """A ``sightings`` decision to keep a frame the filters rejected, or ``None``."""
        names = labels_of(fields.get(self.key))
        if not names:
            return None
        oldest: float | None = None
        for name in names:
            last = self.last_kept.get(name)
            if last is None:
                return Decision(MECHANISM, True, None, self.interval_ns / 1e6)
            age = time_ns - last
            if age >= self.interval_ns and (oldest is None or age > oldest):
                oldest = age
        if oldest is None:
            return None
        return Decision(MECHANISM, True, oldest / 1e6, self.interval_ns / 1e6)

    def accept(self, time_ns: int, fields: dict[str, Any]) -> None:
        """A frame was kept (by the filters or by :meth:`renews`): its names are renewed."""
        for name in labels_of(fields.get(self.key)):
            last = self.last_kept.get(name)
            if last is None or time_ns > last:
                self.last_kept[name] = time_ns


def newest_sightings(times: Sequence[int] | np.ndarray, labels: Sequence[Any],
                     protect: int = 1) -> np.ndarray:
    """Boolean mask over ``times`` (ascending): the newest ``protect`` frames of each name
    that ``labels`` (one field value per time) carry."""
    n = len(times)
    mask = np.zeros(n, bool)
    left: dict[str, int] = {}
    for i in range(n - 1, -1, -1):
        for name in labels_of(labels[i]):
            k = left.get(name, protect)
            if k > 0:
                mask[i] = True
                left[name] = k - 1
    return mask


def pose_index(pose_times: np.ndarray, frame_times: np.ndarray) -> np.ndarray:
    """Per frame time, the index in ``pose_times`` (ascending, not empty) of the newest pose
    at or before it (the first after, for a frame older than every pose)."""
    j = np.searchsorted(pose_times, frame_times, side="right") - 1
    out: np.ndarray = np.maximum(j, 0)
    return out


def poses_before(pose_times: np.ndarray, frame_times: np.ndarray) -> np.ndarray:
    """Boolean mask over ``pose_times`` (ascending): the newest at or before each of
    ``frame_times`` (the first after, for a frame older than every pose)."""
    mask = np.zeros(pose_times.size, bool)
    if pose_times.size == 0 or frame_times.size == 0:
        return mask
    mask[pose_index(pose_times, frame_times)] = True
    return mask

