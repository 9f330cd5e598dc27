"""Reading an LTM back: images kept only as latents come back decoded, and "where did I last
see X?" from the names a robot's perception gave its frames.

The store reads raw fields itself and is given a decoder for latents
(:class:`~robolethe.store.base.DecoderFactory`); :func:`open_ltm` gives it the encoder
package's, which loads PyTorch only when a latent is first decoded.

:func:`last_seen` asks any :class:`~robolethe.timeline.Timeline` (a :class:`~robolethe.Memory`,
an open LTM, a served memory) for the newest kept camera frame that names X, in the text
field a ``[rule.sightings]`` reads (:mod:`robolethe.filters.sightings`; ``labels =
"cup,plate"``), and for where the robot was then. The names come from the robot: committed
with the frames, joined from a detections topic by ``ingest``
(:mod:`robolethe.io.detections`), or given by the evaluation's replay of a simulated episode.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from robolethe.errors import RoboletheError
from robolethe.ids import IDLike, MemoryID, entity_id
from robolethe.snapshot import Snapshot
from robolethe.store import SQLiteReader
from robolethe.timeline import Timeline

__all__ = ["LastSeen", "last_seen", "open_ltm", "pose_entity", "seen_names"]

#: The latest time a query can name (the store's times lie in [0, 2**63) ns).
_END_NS = 2**63 - 1


def open_ltm(path: str | os.PathLike[str]) -> SQLiteReader:
    """Open an existing LTM read-only; images kept only as latents are recalled (decoded by
    the encoder stored in the LTM, which needs the ``encoder`` extra).

    Raises:
        StoreError: no such file; NotAnLTMError: the file is not an LTM.
    """
    from robolethe.encoders import load_decoder
    from robolethe.store import open_ltm as open_store

    return open_store(path, decoder=load_decoder)


@dataclass(frozen=True)
class LastSeen:
    """Where the robot last saw a name: the kept frame that names it and the pose then.

    Attributes:
        name: the name asked for.
        frame: the newest kept camera frame naming it at or before the time asked (with its
            fields if asked ``with_data``).
        names: every name that frame carries.
        pose: the robot's pose then: the pose entity's newest snapshot at or before the
            frame, else its first after (``None``: no pose entity, or it holds nothing, or
            the pose came from the TF tree).
        position: the pose's position (x, y, z; m), ``z = 0`` for a planar pose.
        orientation: the pose's rotation quaternion (x, y, z, w).
        tf: ``(target, source)`` if the pose is the TF tree's ``source`` frame in
            ``target`` at the frame's time (each edge's newest kept transform then).
    """

    name: str
    frame: Snapshot
    names: frozenset[str]
    pose: Snapshot | None = None
    position: tuple[float, float, float] | None = None
    orientation: tuple[float, float, float, float] | None = None
    tf: tuple[str, str] | None = None

    @property
    def time_ns(self) -> int:
        """When the frame was taken (ns)."""
        return self.frame.time_ns

    @property
    def camera(self) -> MemoryID:
        """The camera entity of the frame."""
        return self.frame.id

    def to_json(self) -> dict[str, Any]:
        """The answer as JSON-ready values (times as integer ns)."""
        pose: dict[str, Any] | None = None
        where = {"position": list(self.position) if self.position else None,
                 "orientation": list(self.orientation) if self.orientation else None}
        if self.pose is not None:
            pose = {"entity": str(self.pose.id), "time_ns": self.pose.time_ns, **where}
        elif self.tf is not None:
            pose = {"tf": list(self.tf), "time_ns": self.time_ns, **where}
        return {"name": self.name, "time_ns": self.time_ns, "camera": str(self.camera),
                "frame": str(self.frame.snapshot_id), "names": sorted(self.names),
                "pose": pose}


def last_seen(timeline: Timeline, name: str, at_ns: int | None = None, *,
              cameras: Sequence[IDLike] | None = None, field: str = "labels",
              pose: IDLike | Literal["auto"] | None = "auto",
              tf: tuple[str, str] | None = None, with_data: bool = False) -> LastSeen | None:
    """The newest kept camera frame at or before ``at_ns`` whose names (the text field
    ``field``, comma-separated) include ``name``, and where the robot was then.

    Args:
        timeline: any memory (a :class:`~robolethe.Memory`, an open LTM, a served memory).
        name: what to look for, as the robot's perception names it (``"cup"``).
        at_ns: as of this time (ns); ``None``: as of now (the newest snapshot).
        cameras: the camera entities to search (default: every entity with pixels and the
            text field ``field``).
        field: the text field holding the names (a ``[rule.sightings]`` table's ``field``).
        pose: the robot-state entity to place the frame by, ``"auto"`` for
            :func:`pose_entity`'s choice (without one: the TF tree's ``base_link`` or
            ``base_footprint`` in ``map`` or ``odom``, if the LTM keeps one), or ``None``
            for no pose.
        tf: ``(target, source)`` frames: the pose is ``source`` in ``target`` composed from
            the LTM's kept TF tree at the frame's time (:class:`robolethe.io.tf.TfTree`;
            needs a timeline with an LTM file); ``pose`` is then not read.
        with_data: return the frame (and the pose) with their fields.

    Returns:
        The sighting, or ``None`` if no kept frame at or before ``at_ns`` names ``name``.

    Raises:
        UnknownEntityError: a camera or pose entity the memory does not hold.
        TfError: ``tf`` names frames the kept tree does not connect at that time.
    """
    at = _END_NS if at_ns is None else int(at_ns)
    found: tuple[int, MemoryID, frozenset[str]] | None = None
    for camera in _cameras(timeline, cameras, field):
        for t, names in _names_backward(timeline, camera, field, at):
            if found is not None and t <= found[0]:
                break  # an older frame than the one found already
            if name in names:
                found = (t, camera, names)
                break
    if found is None:
        return None
    t, camera, names = found
    frame = timeline.at_or_before(camera, t, with_data=with_data)
    if frame is None or frame.time_ns != t:  # forgotten while we looked
        return last_seen(timeline, name, at_ns, cameras=cameras, field=field, pose=pose,
                         tf=tf, with_data=with_data)
    if tf is not None:
        pose_id = None
    elif pose == "auto":
        pose_id = pose_entity(timeline)
    else:
        pose_id = None if pose is None else entity_id(pose)
    if tf is not None or (pose == "auto" and pose_id is None):
        tree = _tf_tree(timeline, required=tf is not None)
        frames = tf if tf is not None else _robot_frames(tree)
        if tree is not None and frames is not None:
            from robolethe.io.tf import TfError

            try:
                position, orientation = tree.lookup(frames[0], frames[1], t)
            except TfError:
                if tf is not None:
                    raise
            else:
                return LastSeen(name, frame, names, None, position, orientation, frames)
    if pose_id is None:
        return LastSeen(name, frame, names)
    snap = timeline.at_or_before(pose_id, t, with_data=True)
    if snap is None:
        snap = timeline.at_or_after(pose_id, t, with_data=True)
    if snap is None:
        return LastSeen(name, frame, names)
    position, orientation = _pose_of(snap.fields or {})
    if not with_data:
        snap = Snapshot(snap.id, snap.time_ns, None)
    return LastSeen(name, frame, names, snap, position, orientation)


def seen_names(timeline: Timeline, at_ns: int | None = None, *,
               cameras: Sequence[IDLike] | None = None, field: str = "labels"
               ) -> dict[str, int]:
    """Every name the kept frames at or before ``at_ns`` carry, and the newest time each was
    seen (ns), in name order."""
    at = _END_NS if at_ns is None else int(at_ns)
    newest: dict[str, int] = {}
    for camera in _cameras(timeline, cameras, field):
        for t, names in _names_backward(timeline, camera, field, at):
            for n in names:
                newest[n] = max(newest.get(n, t), t)
    return dict(sorted(newest.items()))


def pose_entity(timeline: Timeline) -> MemoryID | None:
    """The entity that says where the robot is, as :func:`last_seen` picks it: among the
    ``RobotState/Localization`` entities (a pose topic, a TF frame pair), the simulator's
    global pose or a pose in ``map`` (a TF pair ``*_in_map``) first, else the first in ID
    order; without one, the first ``RobotState/Odometry`` entity; else ``None``."""
    ids = timeline.entities()
    local = [e for e in ids if e.memory == "RobotState" and e.core_segment == "Localization"]
    in_map = [e for e in local if e.entity is not None
              and (e.entity == "global_pose" or e.entity.endswith("_in_map"))]
    for group in (in_map, local,
                  [e for e in ids if e.memory == "RobotState" and e.core_segment == "Odometry"]):
        if group:
            return group[0]
    return None


def _tf_tree(timeline: Timeline, required: bool) -> Any:
    """The TF tree the timeline's LTM file keeps (``None`` if it keeps none, unless
    ``required``).

    Raises:
        RoboletheError: ``required`` and the timeline has no LTM file.
    """
    from robolethe.io.tf import TfTree, tree_entities

    store = _store_of(timeline)
    if store is None:
        if required:
            raise RoboletheError("a pose from the TF tree needs a memory with an LTM file")
        return None
    if not required and not tree_entities(store.entities()):
        return None
    return TfTree.from_ltm(store.path)


def _robot_frames(tree: Any) -> tuple[str, str] | None:
    """The robot's frame in the world's, as a tree usually names them: ``base_link`` (else
    ``base_footprint``) in ``map`` (else ``odom``)."""
    if tree is None:
        return None
    frames = tree.frames
    target = next((f for f in ("map", "odom") if f in frames), None)
    source = next((f for f in ("base_link", "base_footprint") if f in frames), None)
    return (target, source) if target and source else None


def _store_of(timeline: Timeline) -> SQLiteReader | None:
    """The LTM file a timeline reads, if it is one or has one (a Memory's ``store``)."""
    if isinstance(timeline, SQLiteReader):
        return timeline
    store = getattr(timeline, "store", None)
    return store if isinstance(store, SQLiteReader) else None


def _cameras(timeline: Timeline, given: Sequence[IDLike] | None, field: str
             ) -> list[MemoryID]:
    if given is not None:
        return [entity_id(c) for c in given]
    store = _store_of(timeline)
    out = []
    for eid in timeline.entities():
        if store is not None and store.has_entity(eid):
            schema = store.schema(eid)
            spec = schema.get(field)
            if spec is not None and spec.kind == "str" and any(s.is_pixels
                                                               for s in schema.values()):
                out.append(eid)
            continue
        newest = timeline.latest(eid, with_data=True)  # known only in working memory
        fields = (newest.fields or {}) if newest is not None else {}
        if isinstance(fields.get(field), str) and any(_pixels(v) for v in fields.values()):
            out.append(eid)
    return out


def _pixels(value: Any) -> bool:
    return (isinstance(value, np.ndarray) and value.ndim in (2, 3)
            and value.dtype in (np.uint8, np.uint16, np.float32))


def _names_backward(timeline: Timeline, camera: MemoryID, field: str, at_ns: int
                    ) -> Iterator[tuple[int, frozenset[str]]]:
    """``(time, names)`` of the camera's kept frames at or before ``at_ns``, newest first.
    The LTM's part is read as the one text field (no image is decoded); the rest (working
    memory, a served memory) one frame at a time."""
    store = _store_of(timeline)
    newest_stored = -1
    stored: list[tuple[int, Any]] = []
    if store is not None and store.has_entity(camera):
        latest = store.latest(camera, with_data=False)
        newest_stored = latest.time_ns if latest is not None else -1
        if field in store.schema(camera):
            stored = [(t, v) for t, v in store.data_arrays(camera, field) if t <= at_ns]
    if store is not timeline and newest_stored < at_ns:
        for snap in reversed(timeline.range(camera, newest_stored + 1, at_ns, with_data=False)):
            full = timeline.at_or_before(camera, snap.time_ns, with_data=True)
            if full is not None and full.time_ns == snap.time_ns:
                yield snap.time_ns, _names(full.fields or {}, field, camera)
    for t, value in reversed(stored):
        yield t, _names({field: value}, field, camera)


def _names(fields: dict[str, Any], field: str, camera: MemoryID) -> frozenset[str]:
    from robolethe.filters.sightings import labels_of  # not at import: filters load OpenCV

    try:
        return labels_of(fields.get(field))
    except TypeError as err:
        raise RoboletheError(f"{camera}: field {field!r} {err}") from None


def _pose_of(fields: dict[str, Any]) -> tuple[tuple[float, float, float] | None,
                                             tuple[float, float, float, float] | None]:
    """Position and orientation of a pose snapshot's fields: planar ``pose`` (x, y, yaw), or
    ``position`` (3) with ``orientation`` (x, y, z, w), as a bag's poses and TF pairs are
    stored; ``(None, None)`` for other fields."""
    from robolethe.geometry import quaternion_of_yaw

    if "pose" in fields:
        x, y, yaw = (float(v) for v in np.asarray(fields["pose"], np.float64).ravel()[:3])
        return (x, y, 0.0), quaternion_of_yaw(yaw)
    if "position" in fields:
        p = np.asarray(fields["position"], np.float64).ravel()
        position = (float(p[0]), float(p[1]), float(p[2]) if p.size > 2 else 0.0)
        q = fields.get("orientation")
        if q is None:
            return position, None
        qx, qy, qz, qw = (float(v) for v in np.asarray(q, np.float64).ravel()[:4])
        return position, (qx, qy, qz, qw)
    return None, None
