"""``robolethe publish``: what a robot's LTM keeps, into the fleet store.

A publish compares the LTM with what the store holds for the robot and sends only the
difference, so it is incremental and a retry after a crash duplicates nothing:

1. per entity, the LTM's ``(t, nbytes)`` against the store's; a time the store lacks, or
   whose stored bytes changed (a latent added, raw image dropped), is uploaded with the
   LTM's stored bytes as they are (PNG, zlib), in batches of about ``batch_bytes``, each one
   Lance ``merge_insert`` on the row key (one atomic commit: a crash loses at most the batch
   in flight, and the next publish sends it again, updating rather than duplicating);
2. latents the same way (with the robot's pose at that time, for "where was it?");
3. what the store holds and the LTM no longer does, the robot forgot: deleted;
4. the entities, ledger summary, encoders and the robot's row are replaced;
5. if anything was deleted or replaced, the store is compacted (:meth:`FleetStore.compact`),
   so forgotten bytes leave the object store; otherwise the datasets that gathered many
   small fragments are (:meth:`FleetStore.fragmented`).

The LTM is only read (:func:`robolethe.store.reader.open_ltm`), alongside its writer.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.errors import InvalidIDError
from robolethe.fleet.errors import FleetError
from robolethe.fleet.store import (
    CompactReport,
    FleetStore,
    check_robot,
    latents_name,
    latents_schema,
    quote,
    snapshot_key,
)
from robolethe.ids import MemoryID
from robolethe.store import codec, damage
from robolethe.store.reader import SQLiteReader, open_ltm

__all__ = ["PublishReport", "find_pose_entity", "publish"]

#: Where a robot's own pose lives in the simulator's and the bag importer's LTMs.
POSE_PREFIX = "RobotState/Localization"


@dataclass
class PublishReport:
    """What one publish sent and removed."""

    robot: str
    ltm: str
    store: str
    uploaded: int = 0
    updated: int = 0
    uploaded_bytes: int = 0
    latents_uploaded: int = 0
    deleted: int = 0
    latents_deleted: int = 0
    unchanged: int = 0
    entities: int = 0
    compaction: CompactReport | None = None
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def total_seconds(self) -> float:
        return sum(self.seconds.values())

    @property
    def changed(self) -> bool:
        return bool(self.uploaded or self.updated or self.latents_uploaded or self.deleted
                    or self.latents_deleted)

    def to_json(self) -> dict[str, Any]:
        return {"robot": self.robot, "ltm": self.ltm, "store": self.store,
                "uploaded": self.uploaded, "updated": self.updated,
                "uploaded_bytes": self.uploaded_bytes,
                "latents_uploaded": self.latents_uploaded, "deleted": self.deleted,
                "latents_deleted": self.latents_deleted, "unchanged": self.unchanged,
                "entities": self.entities, "seconds": self.seconds,
                "total_seconds": self.total_seconds,
                "compaction": None if self.compaction is None else self.compaction.to_json()}


def find_pose_entity(reader: SQLiteReader) -> MemoryID | None:
    """The robot's own pose: the first entity under ``RobotState/Localization`` with a
    numeric ``pose`` array field (``None`` if there is none)."""
    for eid in reader.entities():
        if not str(eid).startswith(POSE_PREFIX):
            continue
        spec = reader.schema(eid).get("pose")
        if spec is not None and spec.kind == "array" and np.dtype(spec.dtype).kind in "fiu":
            return eid
    return None


def publish(ltm: str | os.PathLike[str], store: FleetStore, robot: str, *,
            pose_entity: str | None = None, batch_bytes: int = 64 << 20, compact: bool = True,
            progress: Callable[[int], Any] | None = None) -> PublishReport:
    """Publish a robot's LTM into the fleet store (see the module docstring).

    Args:
        ltm: the robot's LTM file (read only; its writer may be running).
        store: the fleet store, opened with ``create=True``.
        robot: the robot's name in the fleet (letters, digits, ``_ . -``).
        pose_entity: the entity whose ``pose`` field is attached to each latent (default:
            :func:`find_pose_entity`).
        batch_bytes: about how many bytes each upload commit carries.
        compact: compact the store after forgetting (off: deleted rows stay in the object
            store until ``robolethe fleet compact``).
        progress: called with the number of snapshots sent by each commit.

    Raises:
        FleetError: a bad robot name or pose entity, or the store refused.
        robolethe.errors.StoreError: the LTM cannot be read (NotAnLTMError if not an LTM).
    """
    check_robot(robot)
    if batch_bytes < 1:
        raise FleetError(f"batch_bytes must be positive, got {batch_bytes}")
    report = PublishReport(robot, str(ltm), store.uri)
    with open_ltm(ltm) as reader, damage.naming(ltm):
        pose_id = _pose_entity(reader, pose_entity)
        tick = time.perf_counter()
        held, twice = _held(store, robot)
        if twice:  # two publishers of one robot at once appended the same rows: repair
            store.delete_keys("snapshots", twice)
            for key in twice:
                name, _, t = key[len(robot) + 1:].rpartition("@")
                held.get(name, {}).pop(int(t), None)
        report.seconds["diff"] = time.perf_counter() - tick

        tick = time.perf_counter()
        gone: list[str] = []
        waiting: list[Any] = []  # new rows of several entities go out in one commit
        waiting_n = waiting_bytes = 0
        totals = {"snapshots": 0, "nbytes": 0}

        def send_waiting() -> None:
            nonlocal waiting, waiting_n, waiting_bytes
            if waiting:
                import pyarrow as pa

                store.append("snapshots", pa.concat_tables(waiting))
                report.uploaded_bytes += waiting_bytes
                if progress is not None:
                    progress(waiting_n)
            waiting, waiting_n, waiting_bytes = [], 0, 0

        for eid in reader.entities():
            report.entities += 1
            name = str(eid)
            times, nbytes = reader.sizes(eid)
            totals["snapshots"] += len(times)
            totals["nbytes"] += int(nbytes.sum())
            mine = held.pop(name, {})
            send = [int(t) for t, n in zip(times.tolist(), nbytes.tolist(), strict=True)
                    if mine.get(int(t)) != int(n)]
            report.updated += sum(1 for t in send if t in mine)
            report.uploaded += sum(1 for t in send if t not in mine)
            report.unchanged += len(times) - len(send)
            present = set(times.tolist())
            gone.extend(snapshot_key(robot, name, t) for t in mine if t not in present)
            new = [t for t in send if t not in mine]
            changed = [t for t in send if t in mine]
            for batch, n, nbytes_sent in _snapshot_batches(reader, robot, eid, new,
                                                           batch_bytes):
                waiting.append(batch)
                waiting_n += n
                waiting_bytes += nbytes_sent
                if waiting_bytes >= batch_bytes:
                    send_waiting()
            for batch, n, nbytes_sent in _snapshot_batches(reader, robot, eid, changed,
                                                           batch_bytes):
                store.upsert("snapshots", batch)
                report.uploaded_bytes += nbytes_sent
                if progress is not None:
                    progress(n)
        send_waiting()
        for name, mine in held.items():  # entities the store has and the LTM does not
            gone.extend(snapshot_key(robot, name, t) for t in mine)
        report.seconds["snapshots"] = time.perf_counter() - tick

        tick = time.perf_counter()
        _publish_encoders(reader, store)
        lat_up, lat_gone, lat_total = _publish_latents(reader, store, robot, pose_id)
        report.latents_uploaded = lat_up
        report.seconds["latents"] = time.perf_counter() - tick

        tick = time.perf_counter()
        report.deleted = store.delete_keys("snapshots", gone)
        report.latents_deleted = sum(store.delete_keys(latents_name(dim), keys)
                                     for dim, keys in lat_gone.items())
        report.seconds["delete"] = time.perf_counter() - tick

        tick = time.perf_counter()
        _publish_meta(reader, store, robot, str(ltm), totals["snapshots"], totals["nbytes"],
                      lat_total)
        report.seconds["metadata"] = time.perf_counter() - tick

    if compact:
        # After forgetting: so that the bytes leave the store. Otherwise when a dataset has
        # gathered many small fragments (every commit adds one), which every scan opens.
        tick = time.perf_counter()
        forgot = report.deleted or report.updated or report.latents_deleted
        due = store.fragmented() if not forgot else store.names()
        if due:
            report.compaction = _compact(store, due)
            report.seconds["compact"] = time.perf_counter() - tick
    return report


def _compact(store: FleetStore, names: list[str], tries: int = 4) -> CompactReport:
    """:meth:`FleetStore.compact`, tried again when another robot's publish committed to the
    same fragments meanwhile (what was published stays published either way)."""
    for attempt in range(tries):
        try:
            return store.compact(names)
        except FleetError as err:
            text = str(err).lower()
            if attempt == tries - 1 or not ("conflict" in text or "retry" in text
                                            or "preempted" in text):
                raise
            time.sleep(0.2 * (attempt + 1))
    raise AssertionError("unreachable")  # pragma: no cover


def _pose_entity(reader: SQLiteReader, pose_entity: str | None) -> MemoryID | None:
    if pose_entity is None:
        return find_pose_entity(reader)
    try:
        eid = MemoryID.parse(pose_entity)
    except InvalidIDError as err:
        raise FleetError(f"--pose-entity: {err}") from err
    spec = reader.schema(eid).get("pose") if reader.has_entity(eid) else None
    if spec is None or spec.kind != "array":
        raise FleetError(f"{reader.path}: {eid} is not an entity with a pose array field")
    return eid


def _held(store: FleetStore, robot: str) -> tuple[dict[str, dict[int, int]], list[str]]:
    """What the store holds of the robot (entity → time → stored bytes), and the keys it
    holds more than once."""
    table = store.scan("snapshots", ["entity", "t", "nbytes"], f"robot = {quote(robot)}")
    held: dict[str, dict[int, int]] = {}
    twice: set[str] = set()
    if table is None or table.num_rows == 0:
        return held, []
    entities = table.column("entity").to_pylist()
    times = table.column("t").to_numpy()
    nbytes = table.column("nbytes").to_numpy()
    for name, t, n in zip(entities, times.tolist(), nbytes.tolist(), strict=True):
        mine = held.setdefault(name, {})
        if int(t) in mine:
            twice.add(snapshot_key(robot, name, int(t)))
        mine[int(t)] = int(n)
    return held, sorted(twice)


def _snapshot_batches(reader: SQLiteReader, robot: str, eid: MemoryID, times: list[int],
                      batch_bytes: int) -> Iterator[tuple[Any, int, int]]:
    """Arrow tables of the snapshots at ``times`` (stored bytes as they are), about
    ``batch_bytes`` each, with their snapshot count and blob bytes."""
    import pyarrow as pa

    from robolethe.fleet.store import _schemas

    schema = _schemas()["snapshots"]
    conn = reader._conn()  # the reader's read-only connection: raw blobs without decoding
    row = reader._row(eid)
    name = str(eid)
    rows: dict[int, dict[str, Any]] = {}
    size = 0

    def table() -> Any:
        ts = sorted(rows)
        return pa.table({
            "key": [snapshot_key(robot, name, t) for t in ts], "robot": [robot] * len(ts),
            "entity": [name] * len(ts), "t": ts, "nbytes": [rows[t]["nbytes"] for t in ts],
            "fields": [rows[t]["fields"] for t in ts], "codecs": [rows[t]["codecs"] for t in ts],
            "blobs": [rows[t]["blobs"] for t in ts]}, schema=schema)

    for start in range(0, len(times), 64):
        chunk = times[start:start + 64]
        marks = ",".join("?" * len(chunk))
        found = conn.execute(
            f"SELECT s.t, s.nbytes, b.field, b.codec, b.data FROM snapshots s LEFT JOIN blobs b "
            f"ON b.snapshot = s.id WHERE s.entity = ? AND s.t IN ({marks}) ORDER BY s.t, b.field",
            (row, *chunk)).fetchall()
        for t, nbytes, fname, codec_name, data in found:
            got = rows.setdefault(int(t), {"nbytes": int(nbytes), "fields": [], "codecs": [],
                                           "blobs": []})
            if fname is not None:
                blob = data if isinstance(data, bytes) else _scalar_bytes(data)
                got["fields"].append(fname)
                got["codecs"].append(codec_name)
                got["blobs"].append(blob)
                size += len(blob)
        if size >= batch_bytes:  # whole snapshots only: the query read all their blobs
            yield table(), len(rows), size
            rows, size = {}, 0
    if rows:
        yield table(), len(rows), size


def _scalar_bytes(value: int | float | str | None) -> bytes:
    """A scalar field (an SQLite INTEGER / REAL / TEXT; NULL for a NaN float) as JSON."""
    return json.dumps(value).encode()


def _publish_encoders(reader: SQLiteReader, store: FleetStore) -> None:
    import pyarrow as pa

    records = reader.encoders()
    if not records:
        return
    present = {r["key"] for r in store.iter_rows("encoders", ["key"])}
    new = [r for r in records if r.hash not in present]
    if not new:
        return
    dims = []
    for r in new:
        dim = r.config.get("latent_dim")
        if not isinstance(dim, int) or dim < 1:
            raise FleetError(f"{reader.path}: encoder {r.hash[:12]} names no latent_dim")
        dims.append(dim)
    store.upsert("encoders", pa.table({
        "key": [r.hash for r in new], "kind": [r.kind for r in new], "dim": dims,
        "config": [json.dumps(r.config, sort_keys=True) for r in new],
        "weights": [reader.encoder_weights(r.id) for r in new]},
        schema=store._schemas["encoders"]))


def _publish_latents(reader: SQLiteReader, store: FleetStore, robot: str,
                     pose_id: MemoryID | None) -> tuple[int, dict[int, list[str]], int]:
    """Upload the latents the store lacks; return how many, per dimension the keys of the
    robot's latents the LTM no longer has, and how many latents the LTM holds."""
    import pyarrow as pa

    conn = reader._conn()
    rows = conn.execute(
        "SELECT en.name, s.t, l.field, e.hash, l.vec, l.dtype, l.scale FROM latents l "
        "JOIN snapshots s ON s.id = l.snapshot JOIN entities en ON en.id = s.entity "
        "JOIN encoders e ON e.id = l.encoder ORDER BY en.name, s.t").fetchall()
    held: dict[int, set[str]] = {}
    for dim in store.latent_dims():
        table = store.scan(latents_name(dim), ["key"], f"robot = {quote(robot)}")
        seen: set[str] = set()
        twice: set[str] = set()
        for key in table.column("key").to_pylist() if table is not None else []:
            (twice if key in seen else seen).add(key)
        if twice:  # appended twice by two publishers of one robot: remove, send again
            store.delete_keys(latents_name(dim), sorted(twice))
        held[dim] = seen - twice
    poses = _poses(reader, pose_id)
    new: dict[int, list[tuple[str, str, int, str, str, np.ndarray]]] = {}
    present: dict[int, set[str]] = {}
    for name, t, fname, enc, vec, dtype, scale in rows:
        v = codec.unpack_latent(vec, dtype, scale)  # float16 / int8 tiers: float32 here
        key = f"{snapshot_key(robot, name, t)}#{fname}"
        present.setdefault(v.size, set()).add(key)
        if key not in held.get(v.size, set()):
            new.setdefault(v.size, []).append((key, name, int(t), fname, enc, v))
    uploaded = 0
    for dim, items in new.items():
        for start in range(0, len(items), 4096):
            part = items[start:start + 4096]
            flat = np.concatenate([it[5] for it in part]).astype(np.float32)
            vectors = pa.FixedSizeListArray.from_arrays(pa.array(flat), dim)
            store.append(latents_name(dim), pa.table({
                "key": [it[0] for it in part], "robot": [robot] * len(part),
                "entity": [it[1] for it in part], "t": [it[2] for it in part],
                "field": [it[3] for it in part], "encoder": [it[4] for it in part],
                "vector": vectors, "pose": [poses(it[2]) for it in part]},
                schema=latents_schema(dim)), schema=latents_schema(dim))
            uploaded += len(part)
    gone = {dim: sorted(keys - present.get(dim, set())) for dim, keys in held.items()}
    return uploaded, {d: k for d, k in gone.items() if k}, len(rows)


def _poses(reader: SQLiteReader, pose_id: MemoryID | None) -> Callable[[int], list[float] | None]:
    """Time → the robot's newest pose at or before it (``None`` before the first)."""
    if pose_id is None:
        return lambda t: None
    items = list(reader.data_arrays(pose_id, "pose"))
    if not items:
        return lambda t: None
    times = np.array([t for t, _ in items], np.int64)
    values = [np.asarray(v, np.float64).ravel().tolist() for _, v in items]

    def at(t: int) -> list[float] | None:
        i = int(np.searchsorted(times, t, side="right")) - 1
        return values[i] if i >= 0 else None

    return at


def _publish_meta(reader: SQLiteReader, store: FleetStore, robot: str, source: str,
                  snapshots: int, nbytes: int, latents: int) -> None:
    """Replace the robot's entity, ledger and robot rows (the totals are the LTM's, which
    the store now holds for this robot)."""
    import pyarrow as pa

    infos = [reader.info(e) for e in reader.entities()]
    schemas = store._schemas
    store.upsert("entities", pa.table({
        "key": [f"{robot}/{i.id}" for i in infos], "robot": [robot] * len(infos),
        "entity": [str(i.id) for i in infos],
        "schema": [json.dumps({k: v.to_json() for k, v in i.schema.items()}, sort_keys=True)
                   for i in infos],
        "offered": [i.offered for i in infos], "kept_online": [i.kept_online for i in infos],
        "forgotten_offline": [i.forgotten_offline for i in infos],
        "stored": [i.stored for i in infos], "stored_nbytes": [i.stored_nbytes for i in infos],
        "offered_nbytes": [i.offered_nbytes for i in infos],
        "first_ns": [i.first_ns for i in infos], "last_ns": [i.last_ns for i in infos]},
        schema=schemas["entities"]), replace_robot=robot)
    summary = _ledger_summary(reader)
    store.upsert("ledger", pa.table({
        "key": [f"{robot}/{n}#{m}#{int(bool(k))}" for n, m, k, *_ in summary],
        "robot": [robot] * len(summary), "entity": [r[0] for r in summary],
        "mechanism": [r[1] for r in summary], "kept": [bool(r[2]) for r in summary],
        "decisions": [int(r[3]) for r in summary], "first_ns": [int(r[4]) for r in summary],
        "last_ns": [int(r[5]) for r in summary]}, schema=schemas["ledger"]),
        replace_robot=robot)
    store.upsert("robots", pa.table({
        "key": [robot], "source": [str(Path(source).absolute())],
        "published_ns": [time.time_ns()], "snapshots": [snapshots], "nbytes": [nbytes],
        "latents": [latents]}, schema=schemas["robots"]))


def _ledger_summary(reader: SQLiteReader) -> list[tuple[str, str, bool, int, int, int]]:
    """Per entity, mechanism and verdict: ``(entity, mechanism, kept, decisions, first t,
    last t)``, sorted, from the whole ledger (packed and hot rows) as NumPy columns."""
    cols = reader.ledger_columns(values=False)
    names = {row: str(eid) for eid, row in reader._entity_rows.items()}  # noqa: SLF001
    if not len(cols):
        return []
    keys = np.stack([cols.entity, cols.mech.astype(np.int64), (cols.kept != 0).astype(np.int64)])
    groups, inverse = np.unique(keys, axis=1, return_inverse=True)
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse, minlength=groups.shape[1])
    first = np.full(groups.shape[1], np.iinfo(np.int64).max, np.int64)
    last = np.full(groups.shape[1], np.iinfo(np.int64).min, np.int64)
    np.minimum.at(first, inverse, cols.t)
    np.maximum.at(last, inverse, cols.t)
    out = [(names[int(e)], cols.mechanisms[int(m)], bool(k), int(c), int(lo), int(hi))
           for (e, m, k), c, lo, hi in zip(groups.T.tolist(), counts.tolist(), first.tolist(),
                                           last.tolist(), strict=True) if int(e) in names]
    return sorted(out, key=lambda r: (r[0], r[1], r[2]))
