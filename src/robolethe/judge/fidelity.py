"""Fidelity: how well what a memory kept stands in for the recording, without a task.

The simulator's experiments score forgetting by a task with ground truth; a real recording has
none. What a user of the kept memory gets when asking for time t is the kept snapshot at or
before t (``at_or_before``), so for every snapshot of the recording that was forgotten this
measures the distance between it and that stand-in, in the metric of the filters:

- images (every image field): MSE in the pixels' own scale (8-bit intensity², as Eq. 1 with
  ``distance = "mse"``) and cosine distance ``1 − cos`` (:mod:`robolethe.filters.distance`);
- poses (a planar ``pose`` [x, y, yaw], or ``position`` + ``orientation`` quaternion):
  position error (Euclidean, m) and yaw error (rad, the short way round);
- anything else numeric (joint states, …): Euclidean distance and MSE over its numeric fields
  (text and raw message bytes have no distance);
- for every entity, the stand-in's age: how much older than the forgotten snapshot the
  answer is (seconds).

Per entity it gives the distribution (median, p95, max) over the forgotten snapshots; a
forgotten snapshot older than every kept one has no stand-in and is counted apart. For pose
entities it also compares the kept trajectory with the recorded one: the kept poses linearly
interpolated (yaw on the circle, held before the first and after the last), evaluated at every
recorded time, position and yaw error. Kept snapshots that are not returned as recorded
(stored lossy by a storage tier, or decoded from a latent with ``keep_raw = false``) are
measured against the recording too (``not_as_recorded``).

    report = fidelity("run.mcap", "run.kept.ltm")
    print(report.summary())
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from robolethe.filters.distance import Prepared, distance
from robolethe.geometry import wrap_angle
from robolethe.io.errors import BagError
from robolethe.judge.recording import open_recording
from robolethe.snapshot import FieldSpec, Snapshot
from robolethe.store import SQLiteReader, open_ltm

__all__ = ["Distribution", "EntityFidelity", "FidelityReport", "fidelity"]

#: Metric name → unit, for the report.
UNITS = {"mse": "pixel value² (8-bit: intensity²)", "cosine": "1 − cos", "position": "m",
         "yaw": "rad", "rotation": "rad", "age": "s", "euclidean": "units", "mse_values": "units²"}


@dataclass(frozen=True)
class Distribution:
    """Summary of a set of distances (``count`` 0: all ``None``); NaN and inf are left out."""

    count: int
    median: float | None = None
    p95: float | None = None
    max: float | None = None
    mean: float | None = None

    @classmethod
    def of(cls, values: list[float] | np.ndarray) -> Distribution:
        arr = np.asarray(values, dtype=np.float64)
        arr = arr[np.isfinite(arr)]  # a NaN in a recorded field has no distance
        if arr.size == 0:
            return cls(0)
        return cls(int(arr.size), float(np.median(arr)), float(np.percentile(arr, 95)),
                   float(arr.max()), float(arr.mean()))

    def to_json(self) -> dict[str, Any]:
        return {"count": self.count, "median": self.median, "p95": self.p95, "max": self.max,
                "mean": self.mean}


@dataclass
class EntityFidelity:
    """One entity's fidelity.

    Attributes:
        entity: the entity (text).
        kind: ``"image"``, ``"pose"``, ``"vector"`` or ``"other"`` (text or raw message
            bytes: the stand-in's age only), which says the metrics that apply.
        recorded: snapshots in the recording; ``kept``: of those, in the kept memory.
        forgotten: recorded snapshots the kept memory does not hold.
        no_standin: forgotten ones older than every kept snapshot (no distance for them).
        extra: kept snapshots at times the recording does not have (a different recording?).
        standin: metric → distribution over the forgotten snapshots with a stand-in.
        not_as_recorded: metric → distribution over kept snapshots returned lossy or
            decoded from a latent, against the recorded ones.
        trajectory: pose entities: metric → distribution of the interpolated kept trajectory's
            error at every recorded time.
        note: why the entity could not be measured, if it could not.
    """

    entity: str
    kind: str
    recorded: int = 0
    kept: int = 0
    forgotten: int = 0
    no_standin: int = 0
    extra: int = 0
    standin: dict[str, Distribution] = field(default_factory=dict)
    not_as_recorded: dict[str, Distribution] = field(default_factory=dict)
    trajectory: dict[str, Distribution] = field(default_factory=dict)
    note: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"entity": self.entity, "kind": self.kind, "recorded": self.recorded,
                "kept": self.kept, "forgotten": self.forgotten, "no_standin": self.no_standin,
                "extra": self.extra, "units": {k: UNITS[k] for k in self.standin},
                "standin": {k: v.to_json() for k, v in self.standin.items()},
                "not_as_recorded": {k: v.to_json()
                                    for k, v in self.not_as_recorded.items()},
                "trajectory": {k: v.to_json() for k, v in self.trajectory.items()},
                "note": self.note}


@dataclass
class FidelityReport:
    """Fidelity of a kept memory against its recording, per entity."""

    original: str
    kept: str
    entities: list[EntityFidelity] = field(default_factory=list)
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)

    def entity(self, name: str) -> EntityFidelity:
        for e in self.entities:
            if e.entity == name:
                return e
        raise KeyError(name)

    def to_json(self) -> dict[str, Any]:
        return {"original": self.original, "kept": self.kept,
                "seconds": self.seconds, "entities": [e.to_json() for e in self.entities],
                "notes": self.notes}

    def summary(self) -> str:
        lines = [f"fidelity of {self.kept} against {self.original}: for each forgotten "
                 "snapshot, its distance to the kept one at or before it"]
        head = ["entity", "kept", "forgotten", "metric", "median", "p95", "max"]
        rows: list[list[str]] = []
        for e in self.entities:
            first = [e.entity, f"{e.kept} of {e.recorded}", str(e.forgotten)]
            if e.note:
                rows.append([*first, e.note, "", "", ""])
                continue
            if not e.standin:
                rows.append([*first, "(nothing forgotten)" if not e.forgotten
                             else "(no stand-in)", "", "", ""])
            for i, (metric, d) in enumerate(e.standin.items()):
                rows.append([*(first if i == 0 else ["", "", ""]),
                             _metric_name(metric), _fmt(metric, d.median), _fmt(metric, d.p95),
                             _fmt(metric, d.max)])
            for metric, d in e.trajectory.items():
                rows.append(["", "", "", f"trajectory {_metric_name(metric)}",
                             _fmt(metric, d.median), _fmt(metric, d.p95), _fmt(metric, d.max)])
            for metric, d in e.not_as_recorded.items():
                rows.append(["", "", "", f"kept lossy/latent {_metric_name(metric)}",
                             _fmt(metric, d.median), _fmt(metric, d.p95), _fmt(metric, d.max)])
        widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
        for cells in [head, *rows]:
            lines.append("  " + "  ".join(c.ljust(w) if i in (0, 3) else c.rjust(w)
                                          for i, (c, w) in enumerate(zip(cells, widths,
                                                                         strict=True))))
        for e in self.entities:
            if e.no_standin:
                lines.append(f"  {e.entity}: {e.no_standin} forgotten snapshot(s) are older "
                             "than every kept one (no stand-in)")
            if e.extra:
                lines.append(f"  {e.entity}: {e.extra} kept snapshot(s) at times the "
                             "recording does not have")
        if any(e.trajectory for e in self.entities):
            lines.append("  trajectory: the kept poses interpolated, at every recorded time")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def _metric_name(metric: str) -> str:
    return {"position": "position (m)", "yaw": "yaw (°)", "rotation": "rotation (°)",
            "age": "stand-in age (s)",
            "mse": "MSE", "cosine": "cosine", "euclidean": "Euclidean",
            "mse_values": "MSE"}[metric]


def _fmt(metric: str, value: float | None) -> str:
    if value is None:
        return "-"
    if metric in ("yaw", "rotation"):
        return f"{math.degrees(value):.3g}"
    return f"{value:.4g}"


def fidelity(original: str | os.PathLike[str], kept: str | os.PathLike[str], *,
             entities: list[str] | None = None, progress: bool = False) -> FidelityReport:
    """Measure how well ``kept`` stands in for ``original`` (module docstring).

    Args:
        original: the recording: an LTM, an episode folder or a bag.
        kept: what was kept of it: an LTM (e.g. ``robolethe replay``'s output), an episode
            folder or a bag.
        entities: measure only these entities, or parts of the hierarchy (``Vision``).
        progress: show progress bars.

    Raises:
        BagError: either is not a recording, or they share no entity.
    """
    start = time.perf_counter()
    report = FidelityReport(str(original), str(kept))
    with open_recording(original, progress=progress) as rec_o, \
            open_recording(kept, progress=progress) as rec_k, \
            open_ltm(rec_o.ltm) as store_o, open_ltm(rec_k.ltm) as store_k:
        chosen = [e for e in store_o.entities()
                  if not entities or any(_within(str(e), p) for p in entities)]
        if entities and not chosen:
            raise BagError(f"{original}: no entity under {', '.join(entities)} (entities: "
                           f"{', '.join(map(str, store_o.entities()))})")
        if not any(store_o.count(e) for e in chosen):
            raise BagError(f"{original} holds no snapshot to compare with")
        kept_entities = {str(e) for e in store_k.entities()}
        if chosen and not kept_entities & {str(e) for e in chosen}:
            raise BagError(f"{kept} holds none of the entities of {original}: not what was "
                           "kept of it")
        total = sum(store_o.count(e) for e in chosen)
        with tqdm(total=total, unit="snap", unit_scale=True, disable=not progress,
                  desc="fidelity", leave=False) as bar:
            for eid in chosen:
                report.entities.append(_entity(store_o, store_k, str(eid),
                                               str(eid) in kept_entities, bar))
        for name in sorted(kept_entities - {str(e) for e in store_o.entities()}):
            report.notes.append(f"{name} is kept but not in the recording (not measured)")
    report.seconds = time.perf_counter() - start
    return report


def _within(entity: str, prefix: str) -> bool:
    prefix = prefix.strip("/")
    return entity == prefix or entity.startswith(prefix + "/")


def _kind(schema: dict[str, FieldSpec]) -> str:
    if any(spec.is_image for spec in schema.values()):
        return "image"
    if "pose" in schema and schema["pose"].shape == (3,):
        return "pose"
    if "position" in schema and "orientation" in schema and schema["position"].shape == (3,) \
            and schema["orientation"].shape == (4,):
        return "pose"
    if any(spec.kind in ("array", "float") for spec in schema.values()):
        return "vector"
    return "other"  # text or raw message bytes: only how old the stand-in is


def _entity(store_o: SQLiteReader, store_k: SQLiteReader, name: str, present: bool,
            bar: Any) -> EntityFidelity:
    schema = store_o.schema(name)
    out = EntityFidelity(name, _kind(schema))
    times_o = store_o.times(name)
    out.recorded = int(times_o.size)
    if not present:
        out.forgotten = out.no_standin = out.recorded
        out.note = "nothing kept"
        bar.update(out.recorded)
        return out
    if store_k.schema(name) != schema:
        out.note = "fields differ from the recording's (not measured)"
        bar.update(out.recorded)
        return out
    times_k = store_k.times(name)
    held = np.isin(times_o, times_k)
    out.kept = int(held.sum())
    out.forgotten = out.recorded - out.kept
    out.extra = int((~np.isin(times_k, times_o)).sum())
    metric = _metric_for(out.kind, schema)
    standin: dict[str, list[float]] = {}
    recon: dict[str, list[float]] = {}
    traj_o: list[np.ndarray] = []
    traj_k: list[tuple[int, np.ndarray]] = []
    for snap, stand in _with_standins(store_o.iter_forward(name), store_k.iter_forward(name)):
        bar.update()
        if out.kind == "pose":
            traj_o.append(_planar(snap.fields or {}))
        if stand is None:
            out.no_standin += 1
            continue
        if stand.time_ns == snap.time_ns:
            if out.kind == "pose":
                traj_k.append((stand.time_ns, _planar(stand.fields or {})))
            if stand.reconstructed or stand.tiers:
                for k, v in metric(snap.fields or {}, stand.fields or {}).items():
                    recon.setdefault(k, []).append(v)
            continue
        for k, v in metric(snap.fields or {}, stand.fields or {}).items():
            standin.setdefault(k, []).append(v)
        standin.setdefault("age", []).append((snap.time_ns - stand.time_ns) / 1e9)
    names = (*_metric_names(out.kind), "age")
    out.standin = {k: Distribution.of(standin.get(k, [])) for k in names} if out.forgotten \
        else {}
    if not any(d.count for d in out.standin.values()):
        out.standin = {}
    out.not_as_recorded = {k: Distribution.of(v) for k, v in recon.items()}
    if out.kind == "pose" and traj_k:
        out.trajectory = _trajectory(times_o, np.array(traj_o),
                                     np.array([t for t, _ in traj_k], dtype=np.int64),
                                     np.array([p for _, p in traj_k]))
    return out


def _with_standins(recorded: Iterator[Snapshot], kept: Iterator[Snapshot]
                   ) -> Iterator[tuple[Snapshot, Snapshot | None]]:
    """Each recorded snapshot with the kept one at or before its time (``None``: none)."""
    current: Snapshot | None = None
    upcoming = next(kept, None)
    for snap in recorded:
        while upcoming is not None and upcoming.time_ns <= snap.time_ns:
            current, upcoming = upcoming, next(kept, None)
        yield snap, current


def _metric_names(kind: str) -> tuple[str, ...]:
    return {"image": ("mse", "cosine"), "pose": ("position", "yaw"),
            "vector": ("euclidean", "mse_values"), "other": ()}[kind]


def _metric_for(kind: str, schema: dict[str, FieldSpec]) -> Any:
    if kind == "image":
        names = tuple(k for k, s in schema.items() if s.is_image)

        def images(a: dict[str, Any], b: dict[str, Any]) -> dict[str, float]:
            x, y = Prepared.of(a, names), Prepared.of(b, names)
            return {"mse": distance("mse", x, y), "cosine": distance("cosine", x, y)}

        return images
    if kind == "pose":
        def poses(a: dict[str, Any], b: dict[str, Any]) -> dict[str, float]:
            pa, pb = _planar(a), _planar(b)
            return {"position": float(np.linalg.norm(pa[:3] - pb[:3])),
                    "yaw": abs(float(wrap_angle(pa[3] - pb[3])))}

        return poses
    if kind == "other":
        return lambda a, b: {}
    numeric = tuple(k for k, s in schema.items() if s.kind in ("array", "int", "float", "bool"))

    def vectors(a: dict[str, Any], b: dict[str, Any]) -> dict[str, float]:
        x = np.concatenate([np.asarray(a[k], np.float64).ravel() for k in numeric])
        y = np.concatenate([np.asarray(b[k], np.float64).ravel() for k in numeric])
        d = x - y
        return {"euclidean": float(np.sqrt(np.dot(d, d))), "mse_values": float(np.mean(d * d))}

    return vectors


def _planar(fields: dict[str, Any]) -> np.ndarray:
    """``[x, y, z, yaw]`` of either pose layout."""
    if "pose" in fields:
        x, y, yaw = (float(v) for v in np.asarray(fields["pose"], np.float64).ravel()[:3])
        return np.array([x, y, 0.0, yaw])
    px, py, pz = (float(v) for v in np.asarray(fields["position"], np.float64).ravel()[:3])
    qx, qy, qz, qw = (float(v) for v in np.asarray(fields["orientation"], np.float64).ravel())
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return np.array([px, py, pz, yaw])


def _trajectory(times_o: np.ndarray, poses_o: np.ndarray, times_k: np.ndarray,
                poses_k: np.ndarray) -> dict[str, Distribution]:
    """Error of the kept poses, linearly interpolated, at every recorded time."""
    t_o = (times_o - times_o[0]).astype(np.float64)
    t_k = (times_k - times_o[0]).astype(np.float64)
    est = np.column_stack([np.interp(t_o, t_k, poses_k[:, i]) for i in range(3)])
    yaw = np.interp(t_o, t_k, np.unwrap(poses_k[:, 3]))
    position = np.linalg.norm(est - poses_o[:, :3], axis=1)
    yaw_err = np.abs(wrap_angle(yaw - poses_o[:, 3]))
    return {"position": Distribution.of(position), "yaw": Distribution.of(yaw_err)}
