"""Budget benchmark: what the budget-following threshold costs per frame over a fixed d_min.

Run: ``.venv/bin/python benchmarks/bench_budget.py`` (or ``benchmarks/run.py budget``). Both
filters judge the same generated stream in this one run; the fixed filter's d_min is set so
that it keeps as many frames as the adaptive one (what is kept decides how many references
each frame is compared with, so only equal keeps compare the controllers' cost). The ratio
is adaptive / fixed per frame, whole chain ``decide()`` included, timed in turns (best of 25
each); "extra" is the controller's own cost in µs per frame: a few µs whatever the frame
size (a window update of ~10 µs every 16 frames, a few stores per frame), so it shows most on
small vectors (a 3-vector random walk, 7 joints) and least on camera frames.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from robolethe.filters import (  # noqa: E402
    AdaptiveSimilarityFilter,
    FilterChain,
    SimilarityFilter,
)
from robolethe.filters.base import Decision, OnlineFilter  # noqa: E402
from robolethe.testing.synthetic import IMAGE_ID, JOINTS_ID, StreamConfig, generate  # noqa: E402


def _stream(cfg: StreamConfig, entity: str, name: str) -> list[tuple[int, dict[str, np.ndarray]]]:
    return [(t, {name: f[name]}) for e, t, f in generate(cfg) if e == entity]


def _run(f: OnlineFilter, stream: list[tuple[int, dict[str, np.ndarray]]]
         ) -> tuple[float, list[tuple[bool, list[Decision]]]]:
    """Seconds per frame of a fresh chain of ``f`` over ``stream``, and its decisions.

    The chain is primed with the first two frames (as a reopened LTM would be), so that both
    filters compare every frame with n = 2 references from the start.
    """
    chain = FilterChain([f])
    for t, fields in stream[:2]:
        chain.prime(t, fields)
    decide, rest = chain.decide, stream[2:]
    start = time.perf_counter()
    results = [decide(t, fields) for t, fields in rest]
    return (time.perf_counter() - start) / len(rest), results


def _interleaved(fixed: SimilarityFilter, adaptive: AdaptiveSimilarityFilter,
                 stream: list[tuple[int, dict[str, np.ndarray]]],
                 repeats: int = 25) -> tuple[float, float]:
    """Best seconds per frame of each, timed in turns so that a busy machine slows both."""
    best_fixed = best_auto = float("inf")
    for _ in range(repeats):
        best_fixed = min(best_fixed, _run(fixed, stream)[0])
        best_auto = min(best_auto, _run(adaptive, stream)[0])
    return best_fixed, best_auto


def _matching_d_min(name: str, stream: list[tuple[int, dict[str, np.ndarray]]], kept: int,
                    thresholds: list[float]) -> float:
    """The fixed d_min that keeps about ``kept`` frames of ``stream`` (bisection in log d_min
    between the adaptive cut-offs' extremes)."""
    positive = [t for t in thresholds if t > 0]
    lo, hi = np.log(min(positive) / 10), np.log(max(positive) * 10)
    for _ in range(30):
        mid = (lo + hi) / 2
        fixed = SimilarityFilter(float(np.exp(mid)), n=2, fields=(name,))
        n = sum(ok for ok, _ in _run(fixed, stream)[1])
        if n == kept:
            break
        lo, hi = (mid, hi) if n > kept else (lo, mid)
    return float(np.exp((lo + hi) / 2))


def bench() -> list[tuple[str, float, float, float, int, int]]:
    walk = np.cumsum(np.random.default_rng(0).normal(size=(20_000, 3)), axis=0)
    cases: list[tuple[str, str, str, float, StreamConfig | list[Any]]] = [
        ("random walk 3, 100 Hz", "", "v", 3600.0 * 10,
         [(i * 10_000_000, {"v": walk[i]}) for i in range(len(walk))]),
        ("joints 7, 100 Hz", JOINTS_ID, "positions", 3600.0 * 10,
         StreamConfig(duration_s=60, width=8, height=8, camera_hz=1, joints_hz=100)),
        ("camera 160×120, 30 Hz", IMAGE_ID, "image", 3600.0 * 3,
         StreamConfig(duration_s=40, width=160, height=120, joints_hz=0.01)),
        ("camera 320×240, 30 Hz", IMAGE_ID, "image", 3600.0 * 3,
         StreamConfig(duration_s=15, width=320, height=240, joints_hz=0.01)),
    ]
    rows = []
    for label, entity, name, per_hour, source in cases:
        stream = _stream(source, entity, name) if isinstance(source, StreamConfig) else source

        adaptive = AdaptiveSimilarityFilter(n=2, fields=(name,), snapshots_per_hour=per_hour)
        _, results = _run(adaptive, stream)
        kept_auto = sum(ok for ok, _ in results)
        thetas = [ds[0].threshold for _, ds in results if ds[0].threshold is not None]
        fixed = SimilarityFilter(_matching_d_min(name, stream, kept_auto, thetas), n=2,
                                 fields=(name,))
        kept_fixed = sum(ok for ok, _ in _run(fixed, stream)[1])
        t_fixed, t_auto = _interleaved(fixed, adaptive, stream)
        rows.append((label, t_fixed, t_auto, t_auto / t_fixed, kept_fixed, kept_auto))
    return rows


def main() -> None:
    print("Adaptive (d_min = \"auto\") vs fixed d_min similarity, n = 2, per frame of decide()")
    print(f"  {'stream':24} {'fixed µs':>9} {'auto µs':>9} {'ratio':>6} {'extra µs':>9} "
          f"{'kept fixed/auto':>16}")
    for label, fixed, auto, ratio, kept_fixed, kept_auto in bench():
        print(f"  {label:24} {fixed * 1e6:9.2f} {auto * 1e6:9.2f} {ratio:6.2f} "
              f"{(auto - fixed) * 1e6:9.2f} {kept_fixed:>8}/{kept_auto:<7}")


if __name__ == "__main__":
    main()
