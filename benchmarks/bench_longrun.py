"""Long run: one hour of 30 Hz camera + 100 Hz joints at full speed through a policy.

Run: ``.venv/bin/python benchmarks/bench_longrun.py [MINUTES]`` (default 60 minutes of
stream time). Prints, per stream-minute, commits/s and resident memory; then throughput at
the start against the end, and resident memory's growth after warm-up, as ratios. WM
capacity bounds RAM: resident memory must stay flat however long the robot runs.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from robolethe import Memory  # noqa: E402
from robolethe.testing.synthetic import IMAGE_ID, StreamConfig, generate  # noqa: E402


def main() -> None:
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    # Ten minutes of generated stream, replayed with shifted times (generation is slower than
    # the memory, and the point here is the memory).
    chunk_s = min(600.0, minutes * 60)
    base = list(generate(StreamConfig(duration_s=chunk_s, seed=3)))
    proc = psutil.Process()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "long.ltm"
        with Memory(path, policy="table1-6", capacity=100) as mem:
            done, t_wall = 0, time.perf_counter()
            minute_start, minute_commits = t_wall, 0
            repeats = int(round(minutes * 60 / chunk_s))
            for r in range(repeats):
                offset = int(r * chunk_s * 1e9)
                for eid, t, fields in base:
                    mem.commit(eid, t + offset, fields)
                    minute_commits += 1
                    if (t + offset) // 60_000_000_000 > len(rows) and eid == IMAGE_ID:
                        now = time.perf_counter()
                        rows.append((len(rows) + 1, minute_commits / (now - minute_start),
                                     proc.memory_info().rss / 2**20))
                        print(f"stream minute {rows[-1][0]:>3}: {rows[-1][1]:8.0f} commits/s  "
                              f"RSS {rows[-1][2]:7.1f} MiB", flush=True)
                        minute_start, minute_commits = now, 0
                    done += 1
            wall = time.perf_counter() - t_wall
            filters = mem.filter_seconds
        size = os.path.getsize(path)
    first, last = rows[1:6], rows[-5:]
    rate0 = sum(r[1] for r in first) / len(first)
    rate1 = sum(r[1] for r in last) / len(last)
    rss_warm = max(r[2] for r in rows[1:6])
    rss_max = max(r[2] for r in rows)
    print(f"\n{done} commits ({minutes:g} min of stream) in {wall:.0f} s: "
          f"{minutes * 60 / wall:.1f}× real time; filters {filters:.1f} s; "
          f"LTM {size / 2**20:.0f} MiB")
    print(f"throughput end/start: {rate1 / rate0:.2f}  ({rate0:.0f} -> {rate1:.0f} commits/s)")
    print(f"RSS max/after-warm-up: {rss_max / rss_warm:.2f}  ({rss_warm:.0f} -> {rss_max:.0f} MiB)")


if __name__ == "__main__":
    main()
