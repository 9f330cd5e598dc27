"""Eviction-value variants for ``budget fill=4`` (issue 12, question B): chosen on training
episodes, then measured on held-out ones.

Each variant changes one term of :mod:`robolethe.offline.value` for the duration of its
runs (patched here, so the variants run from one checkout side by side):

- ``base``: the value as shipped. Since 2026-12-15 it holds the two changes this script
  chose (redundancy against the *next* kept snapshot only, so of two similar views the newer
  stays; ACT-R's power-law recency ``((span + Δ̄) / (t_last − t + Δ̄))^0.5`` as the age
  weight); ``newer``, ``powerlaw`` and ``newer+powerlaw`` are accepted as names for it.
- ``old``: the value shipped before: redundancy against the nearer of both kept neighbours
  and Eq. 2's normalised exponential age weight (newest e times the oldest).
- ``colour``: the thumbnail keeps colour (16×12×3 instead of grey 16×12): the online stage
  compares full colour frames, the detector finds objects by colour.
- ``A+B``: both changes, e.g. ``old+colour``.

For each episode, variant and cap: the cap's lifetimes (sleeping every 2 s), where-last-seen
every 10 s, the end-of-episode answers and their failure categories
(:mod:`robolethe.eval.end_failures`), uniform at the same bytes per entity.

Run (one at a time on a shared machine)::

    nice -n 19 .venv/bin/python experiments/value_variants.py data/episodes/ep1 \\
        --variants base,newer --shares 0.005,0.01,0.02,0.05 -o reports/endanswers

Writes ``OUT/value-EPISODE-VARIANT-SHARE.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from robolethe.episode import load_ground_truth  # noqa: E402
from robolethe.eval import curves as C  # noqa: E402
from robolethe.eval import queries as Q  # noqa: E402
from robolethe.eval.end_failures import diagnose  # noqa: E402
from robolethe.offline import evict  # noqa: E402
from robolethe.offline import value as V  # noqa: E402


def _thumbnail_colour(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    scale = 255.0 if img.dtype == np.uint8 else 65535.0 if img.dtype == np.uint16 else 1.0
    work = img if img.dtype in (np.uint8, np.uint16, np.float32) else img.astype(np.float32)
    small = cv2.resize(np.ascontiguousarray(work), V.THUMBNAIL, interpolation=cv2.INTER_AREA)
    out: np.ndarray = small.astype(np.float32).ravel() / np.float32(scale)
    return out


def _value_min(self: Any, i: int) -> float:
    p, n = self.prev[i], self.next[i]
    before = self.d_next[p] if p >= 0 else None
    after = self.d_next[i]
    near_sides = [d for d in (before, after) if d is not None]
    if not near_sides:
        return float("inf")
    t = self.times
    hole = (t[n] - t[p]) if p >= 0 and n >= 0 else 2 * abs(t[n if n >= 0 else p] - t[i])
    return float((V.EPSILON + min(near_sides) / self.scale) * (hole / self.spacing)
                 * self.weight[i])


def _age_exponential(times_ns: np.ndarray) -> np.ndarray:
    t = np.asarray(times_ns, dtype=np.float64)
    if t.size < 2 or t[-1] <= t[0]:
        return np.full(t.size, np.e)
    out: np.ndarray = np.exp((t - t[0]) / (t[-1] - t[0]))
    return out


@contextlib.contextmanager
def variant(name: str) -> Iterator[None]:
    """Patch the value term ``name`` changes, restore it afterwards."""
    saved = (evict._Entity.value, evict.thumbnail, V.age_weights)
    try:
        for part in name.split("+"):
            if part in ("base", "newer", "powerlaw"):
                pass  # the shipped value already has both (filters/value.py)
            elif part == "colour":
                evict.thumbnail = _thumbnail_colour
            elif part == "old":
                evict._Entity.value = _value_min  # type: ignore[method-assign]
                V.age_weights = _age_exponential
            else:
                raise SystemExit(f"error: unknown variant {part!r}")
        yield
    finally:
        evict._Entity.value, evict.thumbnail, V.age_weights = saved  # type: ignore[method-assign]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("episodes", nargs="+", type=Path)
    p.add_argument("--variants", default="base,newer")
    p.add_argument("--shares", default="0.01")
    p.add_argument("--fill", type=float, default=4.0)
    p.add_argument("-o", "--out", type=Path, default=Path("reports/endanswers"))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    shares = [float(s) for s in args.shares.split(",")]
    rows = []
    for folder in args.episodes:
        raw = Q.load_raw(folder)
        det = Q.detect_frames(raw, C._detector_for(folder), progress=False)
        gt = load_ground_truth(folder)
        names = [str(n) for n in gt["object_names"]]
        for name in [v.strip() for v in args.variants.split(",") if v.strip()]:
            for share in shares:
                pol = C.fill_policy(C.share_caps(raw, share), min(1.0, args.fill * share),
                                    C.fill_rates(raw))
                start = time.perf_counter()
                with variant(name):
                    life = Q.policy_lifetimes(raw, pol, sleep_every_s=C.BUDGET_SLEEP_S)
                replay_s = time.perf_counter() - start
                res = Q.evaluate(life, raw, det, every_s=10.0)
                per = {e: min(1.0, res.kept_bytes[e] / n) for e, n in res.raw_bytes.items()}
                uni = Q.evaluate(Q.uniform_lifetimes(raw, per), raw, det, every_s=10.0)
                d = diagnose(life, raw, det, gt["visible_pixels"], names, episode=folder.name)
                row = {"episode": folder.name, "variant": name, "share": share,
                       "share_bytes": res.share_bytes, "peak_over_end": res.peak_over_end,
                       "where": res.where.accuracy, "uniform_where": uni.where.accuracy,
                       "end": [d.correct, d.asked], "end_counts": d.counts(),
                       "replay_s": round(replay_s, 1), "load_average": os.getloadavg()[0],
                       "failures": [f.to_json() for f in d.failures]}
                (args.out / f"value-{folder.name}-{name}-{share:g}.json").write_text(
                    json.dumps(row, indent=1))
                rows.append(row)
                print(f"{folder.name} {name:8s} cap {100 * share:5.2f} %: bytes "
                      f"{100 * res.share_bytes:.3f} %, where {100 * res.where.accuracy:.1f} % "
                      f"(uniform {100 * uni.where.accuracy:.1f}), end {d.correct}/{d.asked} "
                      f"{d.counts()}, replay {replay_s:.0f} s", flush=True)
    print("\n| variant | cap | where (mean over episodes) | end correct (sum) |")
    print("|---|---|---|---|")
    for name in dict.fromkeys(r["variant"] for r in rows):
        for share in shares:
            sel = [r for r in rows if r["variant"] == name and r["share"] == share]
            print(f"| {name} | {100 * share:g} % | "
                  f"{100 * np.mean([r['where'] for r in sel]):.1f} % | "
                  f"{sum(r['end'][0] for r in sel)}/{sum(r['end'][1] for r in sel)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
