"""The TF tree an LTM kept: compose any two frames at any time.

Ingest keeps every transform of ``/tf`` and ``/tf_static`` as a snapshot of its parent →
child pair (``RobotState/TF/<parent>/<child>``, ``RobotState/TFStatic/<parent>/<child>``:
docs/guide/streams.md). :class:`TfTree` reads those entities back and answers, as tf2's
``lookup_transform`` does, where one frame is in another at a time: each dynamic edge's kept
transform at or before that time (the latest one when ``at`` is ``None``), each static edge's
newest, composed up to the frames' common ancestor with transforms3d's quaternion products
(:mod:`robolethe.geometry`)::

    from robolethe.io.tf import TfTree
    tree = TfTree.from_ltm("run.ltm")
    (x, y, z), (qx, qy, qz, qw) = tree.lookup("map", "base_link", at_ns)

What was forgotten is not interpolated: an edge answers with the newest transform the memory
kept at or before the time asked.
"""

from __future__ import annotations

import bisect
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.errors import RoboletheError
from robolethe.geometry import IDENTITY, Transform, compose, invert
from robolethe.ids import MemoryID

__all__ = ["TfError", "TfTree"]


class TfError(RoboletheError):
    """Two frames that the kept tree does not connect (or a frame it does not know)."""


@dataclass
class _Edge:
    parent: str
    child: str
    static: bool
    times: list[int] = field(default_factory=list)
    transforms: list[Transform] = field(default_factory=list)

    def at(self, time_ns: int | None) -> Transform | None:
        if not self.times:
            return None
        if self.static or time_ns is None:
            return self.transforms[-1]
        i = bisect.bisect_right(self.times, time_ns) - 1
        return self.transforms[i] if i >= 0 else None


class TfTree:
    """Parent → child edges with their kept transforms over time.

    Build with :meth:`from_ltm` (or :meth:`add` for each transform, oldest first).
    """

    def __init__(self) -> None:
        self._edges: dict[str, _Edge] = {}  # by child frame: a tree has one parent per child

    @classmethod
    def from_ltm(cls, ltm: str | os.PathLike[str]) -> TfTree:
        """The tree an LTM holds (its ``RobotState/TF`` and ``RobotState/TFStatic`` entities;
        exact frame names from the topic metadata ingest recorded)."""
        from robolethe.io.meta import read_topic_meta
        from robolethe.store import open_ltm

        meta = read_topic_meta(Path(ltm))
        tree = cls()
        with open_ltm(ltm) as store:
            for eid in tree_entities(store.entities()):
                info = meta.get(str(eid), {})
                parent = str(info.get("parent", eid.provider_segment))
                child = str(info.get("child", eid.entity))
                static = eid.core_segment == "TFStatic"
                for snap in store.iter_forward(eid, with_data=True, page=256):
                    assert snap.fields is not None
                    tree.add(parent, child, snap.time_ns, snap.fields["translation"],
                             snap.fields["rotation"], static)
        return tree

    def add(self, parent: str, child: str, time_ns: int, translation: Iterable[float],
            rotation: Iterable[float], static: bool = False) -> None:
        """Add one transform of the edge parent → child (times in increasing order)."""
        parent, child = parent.strip("/"), child.strip("/")
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent:
            edge = _Edge(parent, child, static)
            self._edges[child] = edge  # a re-parented frame: the newest parent wins
        t = tuple(float(v) for v in np.asarray(list(translation), np.float64).reshape(-1))
        r = tuple(float(v) for v in np.asarray(list(rotation), np.float64).reshape(-1))
        edge.times.append(int(time_ns))
        edge.transforms.append(((t[0], t[1], t[2]), (r[0], r[1], r[2], r[3])))

    @property
    def frames(self) -> set[str]:
        """Every frame the tree names."""
        return {e.child for e in self._edges.values()} | {e.parent for e in self._edges.values()}

    def edges(self) -> list[tuple[str, str, bool]]:
        """``(parent, child, static)`` of every edge."""
        return [(e.parent, e.child, e.static) for e in self._edges.values()]

    def _ancestors(self, frame: str) -> list[str]:
        """``frame`` and the frames above it up to its root.

        Raises:
            TfError: the parents form a cycle.
        """
        path = [frame]
        while path[-1] in self._edges:
            parent = self._edges[path[-1]].parent
            if parent in path:
                raise TfError(f"TF frames form a cycle through {parent!r}")
            path.append(parent)
        return path

    def _down(self, path: list[str], time_ns: int | None) -> Transform:
        """The transform from the last frame of ``path`` (an ancestor) to its first.

        Raises:
            TfError: an edge on the way has no transform at that time.
        """
        acc = IDENTITY
        for frame in path[:-1]:
            edge = self._edges[frame]
            value = edge.at(time_ns)
            if value is None:
                raise TfError(f"TF edge {edge.parent} → {edge.child} has no transform kept at "
                              f"or before {time_ns} ns")
            acc = compose(value, acc)  # parent → frame, then frame → the path's first
        return acc

    def lookup(self, target: str, source: str, time_ns: int | None = None) -> Transform:
        """The pose of frame ``source`` in frame ``target`` at ``time_ns`` (``None``: the
        newest): ``(translation, rotation x y z w)``, mapping ``source`` points into
        ``target`` (tf2's ``lookup_transform(target, source, time)``). Only the edges below
        the two frames' nearest common ancestor are read.

        Raises:
            TfError: a frame is unknown, or the two are not connected at that time.
        """
        target, source = target.strip("/"), source.strip("/")
        known = self.frames
        for frame in (target, source):
            if frame not in known:
                raise TfError(f"no TF frame {frame!r} in the kept tree (frames: "
                              f"{', '.join(sorted(known)) or 'none'})")
        up_t, up_s = self._ancestors(target), self._ancestors(source)
        source_side = set(up_s)
        common = next((f for f in up_t if f in source_side), None)
        if common is None:
            raise TfError(f"TF frames {target!r} and {source!r} are not connected (roots "
                          f"{up_t[-1]!r} and {up_s[-1]!r})")
        to_target = self._down(up_t[:up_t.index(common) + 1], time_ns)
        to_source = self._down(up_s[:up_s.index(common) + 1], time_ns)
        return compose(invert(to_target), to_source)

    def pose_fields(self, target: str, source: str, time_ns: int | None = None
                    ) -> dict[str, Any]:
        """:meth:`lookup` as pose snapshot fields (``position``, ``orientation``)."""
        t, q = self.lookup(target, source, time_ns)
        return {"position": np.array(t, np.float64), "orientation": np.array(q, np.float64)}


def tree_entities(ltm_entities: Iterable[MemoryID]) -> list[MemoryID]:
    """The TF tree's entities among an LTM's."""
    return [e for e in ltm_entities
            if e.memory == "RobotState" and e.core_segment in ("TF", "TFStatic")]
