"""Crash-safety stress: SIGKILL a consolidating and a sleeping process at random moments.

Run: ``.venv/bin/python benchmarks/stress_crash.py [KILLS_PER_MODE]`` (default 50 each).
Each kill is followed by: the LTM opens, ``check --deep`` passes (integrity, counters, the
ledger agrees with the data: no entity half-forgotten), every acknowledged snapshot is there.
"""

from __future__ import annotations

import random
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from robolethe.testing.crash import crash_trial  # noqa: E402


def main() -> None:
    kills = int(sys.argv[1]) if len(sys.argv) > 1 else 50
    rng = random.Random(2026)
    failures = 0
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for mode, window in (("consolidate", 3.0), ("sleep", None)):
            if window is None:
                # Kill anywhere in a whole sleep: time one uninterrupted run first.
                start = time.monotonic()
                crash_trial(mode, work, random.Random(0), max_delay_s=600)
                window = time.monotonic() - start
            outcomes: Counter[str] = Counter()
            for i in range(kills):
                r = crash_trial(mode, work, rng, max_delay_s=window)
                outcomes["finished before the kill" if r.finished else "killed"] += 1
                if not r.ok:
                    failures += 1
                    print(f"  {mode} kill {i} after {r.killed_after_s:.2f} s: {r.problems[:3]}")
            print(f"{mode}: {kills} trials over a {window:.1f} s window: {dict(outcomes)}, "
                  f"failed trials so far: {failures}")
    print("all kills survived" if failures == 0 else f"{failures} FAILED trials")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
