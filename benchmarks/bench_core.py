"""Core benchmark: online filter cost against the memory-copy floor, and consolidation speed.

Run: ``.venv/bin/python benchmarks/bench_core.py`` (or ``make bench``). Every ratio compares
two things timed in this one run, so a noisy shared machine shifts both alike.

1. Per-frame cost of MSE, MAE and cosine similarity at n = 2 for 160×120, 320×240 and
   640×480 RGB, vs the floor (docs/ARCHITECTURE.md §Yardsticks): a copy of the new frame and its n
   references. Target: under 2× the floor. A naive NumPy float64 MSE is printed for scale.
2. Consolidation into SQLite: images per second at 320×240 (target ≥ 300/s) and joint
   vectors per second, from commit to "flushed and on disk".
3. Online filters over a whole episode (issue 15): replay an episode at full speed through
   the similarity rows (table1-2 MSE, table1-3 cosine, table1-6 frequency + MSE) with the
   background writer running, and print the time spent in the online filters
   (``Memory.filter_seconds``) as a share of the episode's duration. Target: ≤ 0.2 %. The
   episode is ``$ROBOLETHE_BENCH_EPISODE``, else the rendered 512 s reference ``data/t512``
   if present, else a generated 60 s 320×240 stream (camera, joints and a pose).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from robolethe import Memory  # noqa: E402
from robolethe.filters import FilterChain, SimilarityFilter  # noqa: E402
from robolethe.testing.synthetic import JOINTS_ID, StreamConfig, generate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ONLINE_ROWS = ("table1-2", "table1-3", "table1-6")
ONLINE_TARGET = 0.2  # % of the episode's duration
POSE_ID = "RobotState/Localization/robot/global_pose"


def _best_of(fn, repeats: int = 7, number: int = 200) -> float:
    """Seconds per call: the best of ``repeats`` means over ``number`` calls (least noise)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def bench_filters() -> list[tuple]:
    rng = np.random.default_rng(0)
    rows = []
    for w, h in ((160, 120), (320, 240), (640, 480)):
        base = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        frames = [np.clip(base.astype(np.int16) + rng.integers(-4, 5, base.shape), 0, 255)
                  .astype(np.uint8) for _ in range(3)]
        new, refs = frames[0], frames[1:]
        copies = [np.empty_like(new) for _ in range(3)]

        def floor(copies: list[np.ndarray] = copies, new: np.ndarray = new,
                  refs: list[np.ndarray] = refs) -> None:
            np.copyto(copies[0], new)
            np.copyto(copies[1], refs[0])
            np.copyto(copies[2], refs[1])

        def naive(new: np.ndarray = new, refs: list[np.ndarray] = refs) -> float:
            x = new.astype(np.float64)
            return sum(float(np.mean((x - r.astype(np.float64)) ** 2)) for r in refs) / 2

        t_floor = _best_of(floor)
        t_naive = _best_of(naive, number=30)
        for kind in ("mse", "mae", "cosine"):
            f = SimilarityFilter(d_min=1e9, n=2, distance=kind)  # rejects: state stays put
            chain = FilterChain([f])
            for r in refs:
                chain.prime(0, {"image": r})
            fields = {"image": new}
            t = _best_of(lambda chain=chain, fields=fields: chain.decide(1, fields))
            rows.append((f"{w}x{h}", kind, t * 1e6, t_floor * 1e6, t / t_floor, t_naive / t_floor))
    return rows


def bench_consolidation(tmp: Path) -> list[tuple]:
    rows = []
    for label, noise in (("rendered-like", 0.0), ("with sensor noise", 2.0)):
        cfg = StreamConfig(duration_s=10, width=320, height=240, noise=noise, joints_hz=1, seed=1)
        frames = [f for e, t, f in generate(cfg) if e.startswith("Vision")][:300]
        path = tmp / f"img-{noise}.ltm"
        start = time.perf_counter()
        with Memory(path, policy="none", capacity=0, ledger=False) as mem:
            for i, f in enumerate(frames):
                mem.commit("Vision/ImageRGB/head_camera/rgb", i * 33_333_333, f)
        dt = time.perf_counter() - start
        rows.append((f"320x240 RGB images ({label})", len(frames) / dt, 300,
                     os.path.getsize(path) / len(frames) / 1024))
    n = 20_000
    q = np.random.default_rng(0).normal(size=(n, 20))
    path = tmp / "joints.ltm"
    start = time.perf_counter()
    with Memory(path, policy="none", capacity=0, ledger=False) as mem:
        for i in range(n):
            mem.commit("RobotState/Proprioception/robot/joints", i * 10_000_000,
                       {"positions": q[i]})
    dt = time.perf_counter() - start
    rows.append(("20-joint float64 vectors", n / dt, 100, os.path.getsize(path) / n / 1024))
    return rows


def _episode_stream() -> tuple[str, float, Any]:
    """(label, duration in s, a function returning the stream as (entity, time_ns, fields))."""
    chosen = os.environ.get("ROBOLETHE_BENCH_EPISODE")
    episode = Path(chosen) if chosen else ROOT / "data" / "t512"
    if (episode / "raw.ltm").is_file():
        from robolethe.sim.episode import iter_episode, load_episode_meta

        duration = float(load_episode_meta(episode)["duration_s"])

        def recorded() -> Iterator[tuple[str, int, dict[str, Any]]]:
            for eid, snap in iter_episode(episode):
                yield eid, snap.time_ns, snap.fields or {}

        return f"{episode} (rendered, read and decoded as it is replayed)", duration, recorded
    if chosen:
        sys.exit(f"error: {chosen} holds no raw.ltm")
    cfg = StreamConfig(duration_s=60, width=320, height=240, noise=2.0, seed=4)

    def generated() -> Iterator[tuple[str, int, dict[str, Any]]]:
        for eid, t, fields in generate(cfg):
            yield eid, t, fields
            if eid == JOINTS_ID:
                q = fields["positions"]
                yield POSE_ID, t, {"pose": q[:3].copy()}

    return "generated 60 s stream (no data/t512 here)", cfg.duration_s, generated


def bench_online(tmp: Path) -> tuple[str, list[tuple[str, float, float, int, int]]]:
    """Per row: (policy, filter seconds, episode share in %, snapshots offered, kept)."""
    label, duration, stream = _episode_stream()
    rows = []
    for policy in ONLINE_ROWS:
        path = tmp / f"online-{policy}.ltm"
        offered = 0
        with Memory(path, policy=policy) as mem:
            for eid, t, fields in stream():
                mem.commit(eid, t, fields)
                offered += 1
            mem.flush()
            kept = sum(mem.store.info(e).stored for e in mem.store.entities())
            seconds = mem.filter_seconds
        rows.append((policy, seconds, 100 * seconds / duration, offered, kept))
        path.unlink()
    return f"{label}, {duration:.0f} s", rows


def main() -> None:
    print(f"robolethe core benchmark — {os.cpu_count()} CPUs")
    print("\n1. Similarity filter per frame, n = 2 (floor: memcpy of frame + 2 references)")
    print(f"{'size':>8} {'D':>7} {'µs/frame':>9} {'floor µs':>9} {'× floor':>8}  target  "
          f"{'naive × floor':>13}")
    ok = True
    for size, kind, t, tf, ratio, naive in bench_filters():
        good = ratio < 2.0
        ok &= good
        print(f"{size:>8} {kind:>7} {t:9.1f} {tf:9.1f} {ratio:8.2f}  <2 {'ok ' if good else 'MISS'}"
              f" {naive:13.1f}")
    print("\n2. Consolidation into SQLite (commit → flushed on disk, background writer)")
    print(f"{'stream':<38} {'per s':>9} {'target':>7} {'KiB each':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for label, rate, target, kib in bench_consolidation(Path(tmp)):
            good = rate >= target
            ok &= good
            print(f"{label:<38} {rate:9.0f} {'≥' + str(target):>7} {kib:9.2f}  "
                  f"({rate / target:.1f}× target{'' if good else ', MISS'})")
        label, online = bench_online(Path(tmp))
    print(f"\n3. Online filters over an episode with the background writer running: {label}")
    print(f"{'policy':<10} {'filter s':>9} {'% of episode':>13} {'target':>7} "
          f"{'µs/snapshot':>12} {'offered':>8} {'kept':>7}")
    for policy, seconds, share, offered, kept in online:
        good = share <= ONLINE_TARGET
        ok &= good
        print(f"{policy:<10} {seconds:9.3f} {share:12.3f}% {'≤' + str(ONLINE_TARGET) + '%':>7} "
              f"{seconds / offered * 1e6:12.1f} {offered:8d} {kept:7d}"
              f"{'' if good else '  MISS'}")
    print("\nall targets met" if ok else "\nSOME TARGETS MISSED")


if __name__ == "__main__":
    main()
