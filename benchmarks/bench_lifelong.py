"""Lifelong: ten hours of robot life under a budget of 1 % of the raw data, a sleep every hour.

Run: ``.venv/bin/python benchmarks/bench_lifelong.py [HOURS]`` (default 10; ``2`` for a
short run, fractions allowed). Each simulated hour is a fresh ten minutes of the generated
stream (64×48 camera at 30 Hz, joints at 100 Hz, a new room per hour), replayed six times
with shifted times, through the online filters of ``table1-6``; then the robot sleeps with
``[budget] bytes = "1%"`` (``protect_recent = "10 s"``), which must bring the stored bytes
under 1 % of the raw data's estimated bytes every time.

Prints per hour: commits/s while awake, the sleep's seconds (of them, the budget step's),
stored bytes before and after the sleep against the budget, the file's size, and resident
memory; then throughput and RSS of the last hours against the first (both should be flat).
Saves a plot of stored bytes and the budget over time to ``reports/bench/lifelong.png``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from robolethe import Memory, Policy, open_ltm  # noqa: E402
from robolethe.offline.sleep import sleep  # noqa: E402
from robolethe.policies import preset_text  # noqa: E402
from robolethe.testing.synthetic import StreamConfig, generate  # noqa: E402

CHUNK_S = 600.0
HOUR_NS = 3600 * 10**9


def _policy() -> Policy:
    text = preset_text("table1-6").replace('name = "table1-6"', 'name = "lifelong-1pct"')
    text += '\n[budget]\nbytes = "1%"\nprotect_recent = "10 s"\n'
    return Policy.from_toml(text, origin="bench_lifelong")


def _stored(path: Path) -> tuple[int, int]:
    with open_ltm(path) as ltm:
        infos = [ltm.info(e) for e in ltm.entities()]
    return sum(i.stored_nbytes for i in infos), sum(i.stored for i in infos)


def main() -> None:
    hours = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    policy = _policy()
    proc = psutil.Process()
    rows: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "life.ltm"
        hour = 0
        t_end = int(hours * HOUR_NS)
        while hour * HOUR_NS < t_end:
            start_ns = hour * HOUR_NS
            span_ns = min(HOUR_NS, t_end - start_ns)
            base = list(generate(StreamConfig(duration_s=min(CHUNK_S, span_ns / 1e9),
                                              width=64, height=48, seed=100 + hour)))
            commits = 0
            t0 = time.perf_counter()
            with Memory(path, policy=policy, ledger=False) as mem:
                for r in range(int(round(span_ns / (CHUNK_S * 1e9))) or 1):
                    offset = start_ns + int(r * CHUNK_S * 1e9)
                    for eid, t, fields in base:
                        if t + offset - start_ns >= span_ns:
                            break
                        mem.commit(eid, t + offset, fields)
                        commits += 1
            awake = time.perf_counter() - t0
            del base
            before, n_before = _stored(path)
            report = sleep(path, policy, progress=False)
            after, n_after = _stored(path)
            [b] = report.budget
            target = b.target_bytes or 0
            rows.append({"hour": hour + span_ns / HOUR_NS, "rate": commits / awake,
                         "sleep": report.total_seconds, "budget_s": report.seconds["budget"],
                         "before": before, "after": after, "target": target,
                         "raw": b.raw_bytes_estimate or 0, "file": report.bytes_after,
                         "rss": proc.memory_info().rss / 2**20, "n_before": n_before,
                         "n_after": n_after, "evicted": b.evicted})
            row = rows[-1]
            ok = "≤" if after <= target else ">"
            split = "/".join(f"{report.budget_seconds.get(k, 0.0):.1f}"
                             for k in ("load", "plan", "write"))
            print(f"hour {row['hour']:5.2f}: {row['rate']:7.0f} commits/s awake; sleep "
                  f"{row['sleep']:5.1f} s (budget {row['budget_s']:4.1f} s = {split} s "
                  f"load/plan/write, evicted {b.evicted:6d}); stored {before / 1e6:7.2f} -> "
                  f"{after / 1e6:6.3f} MB ({n_before} -> {n_after} snapshots) {ok} budget "
                  f"{target / 1e6:6.3f} MB (1 % of {row['raw'] / 1e6:7.1f} MB raw); file "
                  f"{row['file'] / 1e6:6.2f} MB; RSS {row['rss']:6.0f} MiB", flush=True)
            hour += 1
    within = all(r["after"] <= r["target"] for r in rows)
    print(f"\nbudget met after every sleep: {within} ({len(rows)} sleeps)")
    if len(rows) >= 4:
        k = max(1, len(rows) // 3)
        first, last = rows[:k], rows[-k:]
        rate0 = sum(r["rate"] for r in first) / k
        rate1 = sum(r["rate"] for r in last) / k
        rss0 = max(r["rss"] for r in first)
        rss1 = max(r["rss"] for r in last)
        print(f"throughput last/first {k} h: {rate1 / rate0:.2f} ({rate0:.0f} -> {rate1:.0f} "
              f"commits/s); RSS last/first: {rss1 / rss0:.2f} ({rss0:.0f} -> {rss1:.0f} MiB); "
              f"budget step last/first: {rows[-1]['budget_s']:.1f} s / {rows[0]['budget_s']:.1f} s")
    _plot(rows, ROOT / "reports" / "bench" / "lifelong.png")


def _plot(rows: list[dict[str, float]], out: Path) -> None:
    from matplotlib.figure import Figure

    out.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(8, 4.5), layout="constrained")
    ax = fig.subplots()
    # Within an hour the stored bytes grow from the last sleep's level to the next's "before".
    xs: list[float] = [0.0]
    ys: list[float] = [0.0]
    for r in rows:
        xs += [r["hour"], r["hour"]]
        ys += [r["before"] / 1e6, r["after"] / 1e6]
    ax.plot(xs, ys, color="tab:blue", label="stored bytes (awake, then after each sleep)")
    ax.plot([r["hour"] for r in rows], [r["target"] / 1e6 for r in rows], "o--",
            color="tab:red", label="budget: 1 % of the raw bytes")
    ax.set_xlabel("robot time (h)")
    ax.set_ylabel("MB")
    ax.set_title("Lifelong memory under a 1 % budget (sleep every hour)")
    ax.legend()
    fig.savefig(out, dpi=120)
    print(f"plot: {out}")


if __name__ == "__main__":
    main()
