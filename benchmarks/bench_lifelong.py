"""Lifelong: hours of robot life under a fixed byte budget, sleeping on a schedule.

Run: ``.venv/bin/python benchmarks/bench_lifelong.py [HOURS] [--budget-mb MB]
[--sleep-min MIN] [--coverage R|off] [--last-seen M|off] [--camera-hz HZ] [--joints-hz HZ]``
(defaults: 8 h, 40 MB, a sleep every 10 min, coverage 0.1, last_seen 0.5, camera 10 Hz,
joints 20 Hz). Each simulated hour
is a fresh ten minutes of the generated stream (64×48 camera, a new room per hour) replayed
six times with shifted
times, committed through ``table1-6``'s online filters by :func:`robolethe.feed.feed`
(the one replay core), which sleeps every ``--sleep-min`` of robot time under
``[budget] bytes = MB`` (``protect_recent = "10 s"``, ``coverage = R``, ``age_decay = D``,
default 0, and ``last_seen = M``, as in the budget presets).

Prints per hour: commits/s awake, the sleeps' seconds against the snapshots stored (the
sleep's cost must follow what is stored, which the budget bounds, not the whole history),
stored bytes after each sleep against the budget and the most held between two sleeps; then
from the final memory: kept snapshots per hour of the history for each entity (no hour may
be empty), and per age of the question (the last minute, the last hour, the first hour) the
gap between a past time and the newest kept snapshot at or before it and the joint-state
error there (the history view of "what was my state at t"). Saves
``reports/bench/lifelong.png``.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from robolethe import Memory, Policy  # noqa: E402
from robolethe.feed import SleepSchedule, feed  # noqa: E402
from robolethe.offline.sleep import sleep  # noqa: E402
from robolethe.policies import preset_text  # noqa: E402
from robolethe.testing.synthetic import JOINTS_ID, StreamConfig, generate  # noqa: E402

CHUNK_S = 600.0
HOUR_NS = 3600 * 10**9
QUERY_EVERY_NS = 60 * 10**9
#: Ages of a question about the past (s): the last minute, the last hour (the first hour,
#: whose ages depend on the life's length, is added by _report).
AGES = {"last minute": (0.0, 60.0), "last hour": (60.0, 3600.0)}


def _policy(budget_mb: float, coverage: str, age_decay: float, last_seen: str) -> Policy:
    text = preset_text("table1-6").replace('name = "table1-6"', 'name = "lifelong"')
    text += (f'\n[budget]\nbytes = "{budget_mb:g} MB"\nprotect_recent = "10 s"\n'
             f"age_decay = {age_decay}\n")
    if coverage != "off":
        text += f"coverage = {float(coverage)}\n"
    if last_seen != "off":
        text += f"last_seen = {float(last_seen)}\n"
    return Policy.from_toml(text, origin="bench_lifelong")


class Life:
    """The generated stream, hour after hour, and what the raw memory would hold."""

    def __init__(self, hours: float, camera_hz: float, joints_hz: float) -> None:
        self.end_ns = int(hours * HOUR_NS)
        self.camera_hz, self.joints_hz = camera_hz, joints_hz
        self.times: dict[str, list[np.ndarray]] = {}
        self.query_ns = np.arange(QUERY_EVERY_NS, self.end_ns + 1, QUERY_EVERY_NS)
        self.joints_at = np.full((self.query_ns.size, 7), np.nan)
        self.commits_per_hour: list[tuple[int, float]] = []
        self.joints: list[np.ndarray] = []  # every raw joint state, in time order

    def items(self) -> Iterator[tuple[str, int, dict[str, Any]]]:
        q = 0
        hour = 0
        while hour * HOUR_NS < self.end_ns:
            start_ns = hour * HOUR_NS
            span_ns = min(HOUR_NS, self.end_ns - start_ns)
            base = list(generate(StreamConfig(duration_s=min(CHUNK_S, span_ns / 1e9),
                                              width=64, height=48, camera_hz=self.camera_hz,
                                              joints_hz=self.joints_hz, seed=100 + hour)))
            commits, t0 = 0, time.perf_counter()
            per: dict[str, list[int]] = {}
            for r in range(math.ceil(span_ns / (CHUNK_S * 1e9))):
                offset = start_ns + int(r * CHUNK_S * 1e9)
                for eid, t, fields in base:
                    if t + offset - start_ns >= span_ns:
                        break
                    t_ns = t + offset
                    while q < self.query_ns.size and self.query_ns[q] < t_ns:
                        q += 1
                    if eid == JOINTS_ID:
                        self.joints.append(fields["positions"])
                        if q < self.query_ns.size:  # the newest at or before query q
                            self.joints_at[q] = fields["positions"]
                    per.setdefault(eid, []).append(t_ns)
                    commits += 1
                    yield eid, t_ns, fields
            for eid, ts in per.items():
                self.times.setdefault(eid, []).append(np.asarray(ts, np.int64))
            self.commits_per_hour.append((commits, time.perf_counter() - t0))
            hour += 1

    def raw_times(self, eid: str) -> np.ndarray:
        return np.concatenate(self.times[eid])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("hours", nargs="?", type=float, default=8.0)
    ap.add_argument("--budget-mb", type=float, default=40.0)
    ap.add_argument("--sleep-min", type=float, default=10.0)
    ap.add_argument("--coverage", default="0.1")
    ap.add_argument("--age-decay", type=float, default=0.0,
                    help="d of the eviction value's age weight (the budget presets': 0)")
    ap.add_argument("--last-seen", default="0.5",
                    help="the camera's place size (m) for eviction by what a frame last shows, "
                         "or off")
    ap.add_argument("--camera-hz", type=float, default=10.0)
    ap.add_argument("--joints-hz", type=float, default=20.0)
    args = ap.parse_args()
    policy = _policy(args.budget_mb, args.coverage, args.age_decay, args.last_seen)
    budget = args.budget_mb * 1e6
    proc = psutil.Process()
    life = Life(args.hours, args.camera_hz, args.joints_hz)
    sleeps: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "life.ltm"
        with Memory(path, policy=policy, ledger=False, capacity=0) as mem:
            store = mem.store

            def stored() -> tuple[int, int]:
                infos = [store.info(e) for e in store.entities()]
                return sum(i.stored_nbytes for i in infos), sum(i.stored for i in infos)

            def do_sleep(now_ns: int) -> float:
                before, n_before = stored()
                report = sleep(store, policy, now_ns=now_ns, reclaim=False, progress=False)
                after, n_after = stored()
                sleeps.append({"t_h": now_ns / HOUR_NS, "before": before, "after": after,
                               "n_before": n_before, "n_after": n_after,
                               "seconds": report.total_seconds,
                               "budget_s": report.seconds.get("budget", 0.0),
                               "covered": sum(report.covered.values()),
                               "rss": proc.memory_info().rss / 2**20})
                return report.total_seconds

            t0 = time.perf_counter()
            fed = feed(mem, life.items(), schedule=SleepSchedule.every(
                args.sleep_min * 60, start_ns=0, until_ns=life.end_ns), sleep=do_sleep)
            wall = time.perf_counter() - t0
            kept = {str(e): store.times(e) for e in store.entities()}
            answers = [store.at_or_before(JOINTS_ID, int(t), with_data=True)
                       for t in life.query_ns]
    _report(args, life, sleeps, kept, answers, fed.committed, wall, budget)


def _report(args: argparse.Namespace, life: Life, sleeps: list[dict[str, float]],
            kept: dict[str, np.ndarray], answers: list[Any], committed: int, wall: float,
            budget: float) -> None:
    n_hours = len(life.commits_per_hour)
    for h in range(n_hours):
        mine = [s for s in sleeps if h < s["t_h"] <= h + 1]
        n, secs = life.commits_per_hour[h]
        over = max((s["before"] for s in mine), default=0.0)
        after = mine[-1]["after"] if mine else 0.0
        print(f"hour {h + 1:3d}: {n / max(secs, 1e-9):8.0f} commits/s generated; "
              f"{len(mine)} sleeps, {sum(s['seconds'] for s in mine):5.1f} s "
              f"(mean {np.mean([s['seconds'] for s in mine]) if mine else 0:4.2f} s over "
              f"{np.mean([s['n_before'] for s in mine]) if mine else 0:7.0f} stored "
              f"snapshots); after the last {after / 1e6:6.2f} MB (held at most "
              f"{over / 1e6:6.2f} MB between sleeps) of {budget / 1e6:g} MB; RSS "
              f"{mine[-1]['rss'] if mine else 0:5.0f} MiB", flush=True)
    met = all(s["after"] <= budget for s in sleeps)
    fill = max(s["before"] - budget for s in sleeps) if sleeps else 0
    print(f"\n{committed} snapshots in {wall:.0f} s; budget met after every sleep: {met} "
          f"({len(sleeps)} sleeps); most above it between two sleeps: {fill / 1e6:.2f} MB "
          "(the online fill of one interval); kept by the coverage trace where the value "
          f"alone would have evicted: {sum(int(s['covered']) for s in sleeps)} snapshot-sleeps")
    if len(sleeps) >= 6:
        k = max(1, len(sleeps) // 3)
        a, b = sleeps[:k], sleeps[-k:]
        cost_a = float(np.mean([s["seconds"] for s in a]))
        cost_b = float(np.mean([s["seconds"] for s in b]))
        n_a = float(np.mean([s["n_before"] for s in a]))
        n_b = float(np.mean([s["n_before"] for s in b]))
        print(f"sleep cost last/first third: {cost_b / max(cost_a, 1e-9):.2f} ({cost_a:.2f} -> "
              f"{cost_b:.2f} s) over stored snapshots {n_a:.0f} -> {n_b:.0f}; RSS last/first "
              f"{b[-1]['rss'] / a[-1]['rss']:.2f}")
    print("\nthe final memory, per hour of its history (kept snapshots per entity):")
    empty = 0
    for eid, times in sorted(kept.items()):
        per_hour = np.bincount((times // HOUR_NS).astype(int), minlength=n_hours)[:n_hours]
        empty += int((per_hour == 0).sum())
        print(f"  {eid}: " + " ".join(str(int(c)) for c in per_hour))
    print(f"hours without a trace of some entity: {empty}")
    end = life.end_ns
    ages = {**AGES, "first hour": ((end - HOUR_NS) / 1e9, end / 1e9)}
    print("\nasked at the end about the past (every 60 s of its life): gap to the newest kept "
          "snapshot at or before t, and the joint-state error there")
    joints_kept = kept.get(JOINTS_ID, np.zeros(0, np.int64))
    raw_t = life.raw_times(JOINTS_ID)
    raw_q = np.asarray(life.joints, np.float64)
    # uniform subsampling of the raw joint states with as many as the memory kept
    uniform = np.unique(np.round(np.linspace(0, raw_t.size - 1, joints_kept.size)).astype(int))
    uniform_t = raw_t[uniform]
    for name, (lo, hi) in ages.items():
        age_s = (end - life.query_ns) / 1e9
        sel = (age_s >= lo) & (age_s < hi)
        idx = np.flatnonzero(sel)
        if idx.size == 0:
            continue
        gaps, errs = [], []
        for i in idx.tolist():
            t = int(life.query_ns[i])
            j = int(np.searchsorted(joints_kept, t, side="right")) - 1
            gaps.append((t - joints_kept[j]) / 1e9 if j >= 0 else np.inf)
            snap = answers[i]
            raw = life.joints_at[i]
            if snap is not None and np.isfinite(raw).all():
                errs.append(float(np.linalg.norm(np.asarray(snap["positions"]) - raw)))
        u_err = []
        for i in idx.tolist():
            j = int(np.searchsorted(uniform_t, int(life.query_ns[i]), side="right")) - 1
            raw = life.joints_at[i]
            if j >= 0 and np.isfinite(raw).all():
                u_err.append(float(np.linalg.norm(raw_q[uniform[j]] - raw)))
        g = np.asarray(gaps)
        e = np.asarray(errs) if errs else np.full(1, np.nan)
        u = np.asarray(u_err) if u_err else np.full(1, np.nan)
        print(f"  {name:12s} ({idx.size:4d} times): gap median {np.median(g):8.1f} s, max "
              f"{np.max(g):8.1f} s; joint error median {np.median(e):.3f}, p95 "
              f"{np.percentile(e, 95):.3f} (uniform at the same count: {np.median(u):.3f}, "
              f"{np.percentile(u, 95):.3f}) rad")
    _plot(sleeps, budget, kept, n_hours, ROOT / "reports" / "bench" / "lifelong.png")


def _plot(sleeps: list[dict[str, float]], budget: float, kept: dict[str, np.ndarray],
          n_hours: int, out: Path) -> None:
    from matplotlib.figure import Figure

    out.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(9, 8.5), layout="constrained")
    top, bottom, hist = fig.subplots(3, 1, sharex=True)
    width = 0.8 / max(1, len(kept))
    for k, (eid, times) in enumerate(sorted(kept.items())):
        per_hour = np.bincount((times // HOUR_NS).astype(int), minlength=n_hours)[:n_hours]
        hist.bar(np.arange(n_hours) + 0.1 + (k + 0.5) * width, per_hour, width,
                 label=eid.split("/")[-1])
    hist.set_ylabel("kept at the end")
    hist.set_title("the final memory: snapshots kept per hour of its history", fontsize=9)
    hist.legend(fontsize=8)
    hist.set_xlabel("robot time (h)")
    xs: list[float] = [0.0]
    ys: list[float] = [0.0]
    for s in sleeps:
        xs += [s["t_h"], s["t_h"]]
        ys += [s["before"] / 1e6, s["after"] / 1e6]
    top.plot(xs, ys, color="tab:blue", label="stored bytes (awake, then after each sleep)")
    top.axhline(budget / 1e6, color="tab:red", ls="--", label="the fixed budget")
    top.set_ylabel("MB")
    top.legend()
    top.set_title("Lifelong memory under a fixed byte budget")
    bottom.plot([s["t_h"] for s in sleeps], [s["seconds"] for s in sleeps], ".",
                color="tab:green", label="sleep seconds")
    bottom.set_ylabel("s")
    bottom.legend()
    fig.savefig(out, dpi=120)
    print(f"plot: {out}")


if __name__ == "__main__":
    main()
