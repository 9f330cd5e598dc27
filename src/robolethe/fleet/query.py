"""Fleet queries: the :class:`~robolethe.timeline.Timeline` across robots, last sightings per
robot, and nearest neighbours over latent vectors.

:class:`FleetTimeline` is a Timeline over the robots it is given (all by default): each
query answers with the snapshot any of them holds (``at_or_before``: the newest at or before
T among all of them), as a :class:`FleetSnapshot` that names its robot. With one robot it is
that robot's published memory, so code written against an LTM runs on the fleet.
:func:`last_seen` answers per robot ("where did each robot last see it?"), and
:func:`similar` finds the snapshots whose latent is closest in cosine distance (Eq. 3's D_C)
to a given one, with each hit's robot, time and pose. Data comes back decoded from the stored
bytes (:mod:`robolethe.store.codec`); an image kept only as a latent is decoded through its
published encoder and marked reconstructed, as the LTM reader does.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from robolethe.fleet.errors import FleetError
from robolethe.fleet.store import FleetStore, check_robot, latents_name, quote, snapshot_key
from robolethe.ids import IDLike, MemoryID, entity_id
from robolethe.snapshot import FieldSpec, Snapshot
from robolethe.store import codec
from robolethe.timeline import nearest_pick

__all__ = ["FleetSnapshot", "FleetTimeline", "Neighbour", "last_seen", "parse_snapshot_ref",
           "similar"]

_SCALARS = ("int", "float", "bool", "str")


@dataclass
class FleetSnapshot(Snapshot):
    """A snapshot from the fleet store, with the robot that holds it (``source="fleet"``)."""

    robot: str = ""


@dataclass(frozen=True)
class Neighbour:
    """One answer of :func:`similar`: a snapshot whose latent is close to the query's."""

    robot: str
    entity: MemoryID
    time_ns: int
    distance: float
    pose: tuple[float, ...] | None

    def to_json(self) -> dict[str, Any]:
        return {"robot": self.robot, "entity": str(self.entity), "time_ns": self.time_ns,
                "distance": self.distance, "pose": None if self.pose is None else list(self.pose)}


def _robot_filter(robots: Sequence[str] | None) -> str:
    if robots is None:
        return ""
    names = [check_robot(r) for r in robots]
    if not names:
        raise FleetError("the robot filter names no robot")
    return " AND robot IN (" + ", ".join(quote(r) for r in names) + ")"


class FleetTimeline:
    """The Timeline over the published memories of some robots (all by default).

    Args:
        store: an open fleet store.
        robots: the robots to ask (``None``: every robot).
        decoder: builds decoders for published encoders, for images kept only as latents
            (default :func:`robolethe.encoders.load_decoder`; torch loads on first use).

    Ties in time between robots go to the robot first in name order.
    """

    def __init__(self, store: FleetStore, robots: Sequence[str] | None = None,
                 decoder: Any = None) -> None:
        self.store = store
        self.robots = None if robots is None else [check_robot(r) for r in robots]
        self._where = _robot_filter(self.robots)
        self._schemas: dict[tuple[str, str], dict[str, FieldSpec]] = {}
        self._decoder_factory = decoder
        self._decoders: dict[str, Any] = {}

    # --- the Timeline --------------------------------------------------------------------

    def entities(self) -> list[MemoryID]:
        """Every entity any of the robots published, in ID order."""
        names = {r["entity"] for r in self.store.iter_rows(
            "entities", ["entity"], self._where[5:] or None)}
        return sorted(MemoryID.parse(n) for n in names)

    def latest(self, entity: IDLike, with_data: bool = True) -> FleetSnapshot | None:
        return self._one(entity, None, "<=", with_data)

    def at_or_before(self, entity: IDLike, time_ns: int,
                     with_data: bool = True) -> FleetSnapshot | None:
        return self._one(entity, int(time_ns), "<=", with_data)

    def at_or_after(self, entity: IDLike, time_ns: int,
                    with_data: bool = True) -> FleetSnapshot | None:
        return self._one(entity, int(time_ns), ">=", with_data)

    def nearest(self, entity: IDLike, time_ns: int,
                with_data: bool = True) -> FleetSnapshot | None:
        pick = nearest_pick(self.at_or_before(entity, time_ns, with_data=False),
                            self.at_or_after(entity, time_ns, with_data=False), time_ns)
        if pick is None or not with_data:
            return pick
        return self._fetch(entity_id(entity), [(pick.robot, pick.time_ns)])[0]

    def range(self, entity: IDLike, start_ns: int, end_ns: int,
              with_data: bool = True) -> list[Snapshot]:
        eid = entity_id(entity)
        hits = self._times(eid, f" AND t >= {int(start_ns)} AND t <= {int(end_ns)}")
        hits.sort(key=lambda h: (h[1], h[0]))
        return list(self._materialise(eid, hits, with_data))

    def iter_backward(self, entity: IDLike, with_data: bool = True,
                      page: int = 32) -> Iterator[Snapshot]:
        """Every snapshot of the robots, newest first (data fetched a page at a time)."""
        eid = entity_id(entity)
        hits = self._times(eid, "")
        hits.sort(key=lambda h: (-h[1], h[0]))
        for start in range(0, len(hits), page):
            yield from self._materialise(eid, hits[start:start + page], with_data)

    def load(self, entity: IDLike, snapshots: Sequence[FleetSnapshot]) -> list[FleetSnapshot]:
        """The given snapshots (e.g. from a ``with_data=False`` query) with their data."""
        return self._fetch(entity_id(entity), [(s.robot, s.time_ns) for s in snapshots])

    # --- per robot -----------------------------------------------------------------------

    def last_seen(self, entity: IDLike, before_ns: int | None = None,
                  with_data: bool = False) -> list[FleetSnapshot]:
        """Each robot's newest snapshot of ``entity`` at or before ``before_ns`` (default:
        its newest), newest first."""
        eid = entity_id(entity)
        cond = "" if before_ns is None else f" AND t <= {int(before_ns)}"
        newest: dict[str, int] = {}
        for robot, t in self._times(eid, cond):
            if t > newest.get(robot, -1):
                newest[robot] = t
        hits = sorted(newest.items(), key=lambda h: (-h[1], h[0]))
        return list(self._materialise(eid, hits, with_data))

    # --- internals -----------------------------------------------------------------------

    def _times(self, eid: MemoryID, cond: str) -> list[tuple[str, int]]:
        table = self.store.scan("snapshots", ["robot", "t"],
                                f"entity = {quote(str(eid))}{cond}{self._where}")
        if table is None or table.num_rows == 0:
            return []
        return list(zip(table.column("robot").to_pylist(),
                        table.column("t").to_numpy().tolist(), strict=True))

    def _one(self, entity: IDLike, time_ns: int | None, op: str,
             with_data: bool) -> FleetSnapshot | None:
        eid = entity_id(entity)
        hits = self._times(eid, "" if time_ns is None else f" AND t {op} {time_ns}")
        if not hits:
            return None
        if op == "<=":
            robot, t = min(hits, key=lambda h: (-h[1], h[0]))
        else:
            robot, t = min(hits, key=lambda h: (h[1], h[0]))
        return next(iter(self._materialise(eid, [(robot, t)], with_data)))

    def _materialise(self, eid: MemoryID, hits: Sequence[tuple[str, int]],
                     with_data: bool) -> Iterator[FleetSnapshot]:
        if not with_data:
            for robot, t in hits:
                yield FleetSnapshot(eid, int(t), None, source="fleet", robot=robot)
            return
        yield from self._fetch(eid, hits)

    def _fetch(self, eid: MemoryID, hits: Sequence[tuple[str, int]]) -> list[FleetSnapshot]:
        if not hits:
            return []
        keys = [snapshot_key(r, str(eid), t) for r, t in hits]
        table = self.store.scan("snapshots", ["key", "robot", "t", "fields", "codecs", "blobs"],
                                "key IN (" + ", ".join(quote(k) for k in keys) + ")")
        rows = {r["key"]: r for r in table.to_pylist()} if table is not None else {}
        out = []
        for key, (robot, t) in zip(keys, hits, strict=True):
            row = rows.get(key)
            if row is None:  # forgotten between the two scans: answer as it was asked
                raise FleetError(f"{robot}: {eid}@{t} was removed from the fleet store while "
                                 "it was read; ask again")
            out.append(self._decode(eid, robot, int(t), row))
        return out

    def _schema(self, robot: str, eid: MemoryID) -> dict[str, FieldSpec]:
        got = self._schemas.get((robot, str(eid)))
        if got is None:
            rows = list(self.store.iter_rows("entities", ["schema"],
                                             f"key = {quote(f'{robot}/{eid}')}"))
            if not rows:
                raise FleetError(f"{robot}: {eid} has snapshots but no entity row (a publish "
                                 "was interrupted; publish again)")
            got = {k: FieldSpec.from_json(v) for k, v in json.loads(rows[0]["schema"]).items()}
            self._schemas[(robot, str(eid))] = got
        return got

    def _decode(self, eid: MemoryID, robot: str, t: int, row: dict[str, Any]) -> FleetSnapshot:
        spec = self._schema(robot, eid)
        fields: dict[str, Any] = {}
        tiers: dict[str, str] = {}
        for name, c, blob in zip(row["fields"], row["codecs"], row["blobs"], strict=True):
            data = json.loads(blob) if c in _SCALARS else blob
            fields[name] = codec.decode(spec[name], c, data)
            if codec.tier_of(c) != "raw":
                tiers[name] = codec.tier_of(c)
        rebuilt: set[str] = set()
        for name in spec:
            if name not in fields:
                fields[name] = self._reconstruct(robot, eid, t, name, spec[name])
                rebuilt.add(name)
                tiers[name] = "latent"
        return FleetSnapshot(eid, t, fields, frozenset(rebuilt), source="fleet", tiers=tiers,
                             robot=robot)

    def _reconstruct(self, robot: str, eid: MemoryID, t: int, name: str,
                     spec: FieldSpec) -> np.ndarray:
        """An image kept only as a latent, decoded through its published encoder."""
        key = f"{snapshot_key(robot, str(eid), t)}#{name}"
        for dim in self.store.latent_dims():
            rows = list(self.store.iter_rows(latents_name(dim), ["encoder", "vector"],
                                             f"key = {quote(key)}"))
            if rows:
                break
        else:
            raise FleetError(f"{robot}: {eid}@{t} has neither {name!r} nor its latent in the "
                             "fleet store")
        decoder = self._decoder(rows[0]["encoder"])
        img = decoder.decode(np.asarray([rows[0]["vector"]], np.float32),
                             size=(spec.shape[0], spec.shape[1]))[0]
        value = img.astype(np.dtype(spec.dtype), copy=False)
        if value.dtype.itemsize == 2:
            value = value * np.uint16(257)
        if len(spec.shape) == 2 or spec.shape[-1] == 1:
            value = value.mean(axis=-1).astype(value.dtype).reshape(spec.shape)
        elif spec.shape[-1] == 4:
            alpha = np.full(value.shape[:2] + (1,), np.iinfo(value.dtype).max, value.dtype)
            value = np.concatenate([value, alpha], axis=-1)
        return np.asarray(value)

    def _decoder(self, encoder_hash: str) -> Any:
        got = self._decoders.get(encoder_hash)
        if got is None:
            rows = list(self.store.iter_rows("encoders", ["kind", "weights"],
                                             f"key = {quote(encoder_hash)}"))
            if not rows:
                raise FleetError(f"encoder {encoder_hash[:12]} is not in the fleet store")
            factory = self._decoder_factory
            if factory is None:
                from robolethe.encoders import load_decoder as factory
            got = factory(rows[0]["kind"], rows[0]["weights"])
            self._decoders[encoder_hash] = got
        return got


def last_seen(store: FleetStore, entity: IDLike, before_ns: int | None = None,
              robots: Sequence[str] | None = None,
              with_data: bool = False) -> list[FleetSnapshot]:
    """Each robot's newest snapshot of ``entity`` at or before ``before_ns``, newest first."""
    return FleetTimeline(store, robots).last_seen(entity, before_ns, with_data=with_data)


def parse_snapshot_ref(text: str) -> tuple[str, MemoryID, int]:
    """``ROBOT/Memory/Core/Provider/entity@T`` → (robot, entity, time).

    Raises:
        FleetError: not of that form.
    """
    robot, _, rest = text.partition("/")
    try:
        check_robot(robot)
        sid = MemoryID.parse(rest)
    except Exception as err:  # InvalidIDError or FleetError: one message for the form
        raise FleetError(f"{text!r} is not ROBOT/ENTITY@TIME (e.g. "
                         "r1/Vision/ImageRGB/head_camera/rgb@1700000000000000000)") from err
    if sid.time_ns is None or sid.entity is None:
        raise FleetError(f"{text!r} names no snapshot: ROBOT/ENTITY@TIME with a full "
                         "four-level entity")
    return robot, sid.entity_id(), int(sid.time_ns)


def similar(store: FleetStore, *, vector: np.ndarray | None = None, encoder: str | None = None,
            like: tuple[str, IDLike, int] | None = None, k: int = 10,
            robots: Sequence[str] | None = None) -> list[Neighbour]:
    """The ``k`` snapshots whose latent is nearest (cosine distance) to a query latent.

    Give either ``like=(robot, entity, time)``, a published snapshot with a latent (it is left
    out of the answer), or ``vector`` with the ``encoder`` hash it came from: latents of
    different encoders live in different spaces, so only the same encoder's are compared.

    Raises:
        FleetError: no such latent, a vector of the wrong size, or ``k`` below 1.
    """
    if k < 1:
        raise FleetError(f"k must be at least 1, got {k}")
    exclude = ""
    if like is not None:
        robot, entity, t = like
        check_robot(robot)
        prefix = snapshot_key(robot, str(entity_id(entity)), t) + "#"
        for dim in store.latent_dims():
            rows = list(store.iter_rows(latents_name(dim), ["key", "encoder", "vector"],
                                        f"robot = {quote(robot)} AND entity = "
                                        f"{quote(str(entity_id(entity)))} AND t = {int(t)}"))
            if rows:
                break
        else:
            raise FleetError(f"{prefix[:-1]} has no latent in the fleet store (publish after "
                             "a sleep that encodes it)")
        vector = np.asarray(rows[0]["vector"], np.float32)
        encoder = rows[0]["encoder"]
        exclude = f" AND key != {quote(rows[0]['key'])}"
    if vector is None or encoder is None:
        raise FleetError("give like=(robot, entity, time) or a vector with its encoder")
    q = np.asarray(vector, np.float32).ravel()
    enc = list(store.iter_rows("encoders", ["dim"], f"key = {quote(encoder)}"))
    if not enc:
        raise FleetError(f"encoder {encoder[:12]} is not in the fleet store")
    dim = int(enc[0]["dim"])
    if q.size != dim:
        raise FleetError(f"the query vector has {q.size} values; encoder {encoder[:12]} "
                         f"makes {dim}")
    ds = store.dataset(latents_name(dim))
    if ds is None:
        return []
    try:
        table = ds.to_table(
            columns=["robot", "entity", "t", "pose", "_distance"],
            filter=f"encoder = {quote(encoder)}{exclude}{_robot_filter(robots)}",
            prefilter=True,
            nearest={"column": "vector", "q": q, "k": int(k), "metric": "cosine"})
    except (OSError, ValueError, RuntimeError) as err:
        raise FleetError(f"{store.uri}: nearest-neighbour search failed: {err}") from err
    out = []
    for row in table.to_pylist():
        pose = row["pose"]
        out.append(Neighbour(row["robot"], MemoryID.parse(row["entity"]), int(row["t"]),
                             float(row["_distance"]), None if pose is None else tuple(pose)))
    out.sort(key=lambda n: (n.distance, n.robot, n.time_ns))
    return out
