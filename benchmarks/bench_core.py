"""Core benchmark: online filter cost against the memory-copy floor, and consolidation speed.

Run: ``.venv/bin/python benchmarks/bench_core.py`` (or ``make bench``). Every ratio compares
two things timed in this one run, so a noisy shared machine shifts both alike.

1. Per-frame cost of MSE, MAE and cosine similarity at n = 2 for 160×120, 320×240 and
   640×480 RGB, vs the floor (docs/ARCHITECTURE.md §Yardsticks): a copy of the new frame and its n
   references. Target: under 2× the floor. A naive NumPy float64 MSE is printed for scale.
2. Consolidation into SQLite: images per second at 320×240 (targets, issue 15: ≥ 1,000/s
   rendered, ≥ 300/s with sensor noise; the best of three runs of 900 frames) and joint
   vectors per second, from commit to "flushed and on disk".
3. Online filters over a whole episode (issue 15): replay an episode at full speed through
   every distinct online chain of Table I (table1-1 frequency; table1-2 MSE n = 2; table1-3
   cosine; table1-6 frequency + MSE n = 1; table1-16 frequency + MSE n = 2; rows 7, 8 and 11
   have row 1's online filters, rows 9 and 10 row 6's, rows 12–14 row 2's, rows 4, 5 and 15
   none) with the background writer running, and print the time spent in the online filters
   (``Memory.filter_seconds``) as a share of the episode's duration, in all and for the camera
   (``Memory.filter_seconds_by_entity``); then the same replay again reading the committing
   thread's CPU clock (``Memory.clock = time.thread_time``): the filters' own work, without
   the waits for a core. Target: ≤ 0.2 % (wall). The
   episode is ``$ROBOLETHE_BENCH_EPISODE``, else the rendered 512 s reference ``data/t512``
   if present, else a generated 60 s 320×240 stream (camera, joints and a pose).
4. The offline pass (issue 15): ``robolethe sleep --policy table1-16`` and ``table1-5`` on
   a copy of the episode's raw LTM, run as the command a user runs (CLI start and torch
   import included), as a share of the episode's duration (target ≤ 5 %); before it, each
   stage alone on a sample of the camera's frames, in frames/s (read the blobs, decode,
   resize to the encoder's input, encode, decide with the latent filter, write the
   latents), and the encoding step as the old per-frame path against the pipelined one
   (decoding threads ahead of the network) on the same frames. The encoder is
   ``$ROBOLETHE_BENCH_ENCODER``, else ``reports/judged/encoder.model`` if present, else an
   untrained one of the default size (the same work per frame; other decisions).
5. Backward search (issue 15): "where did I last see X?" for every object of the episode
   (``eval.localization.last_seen``, the pixel detector) over the raw memory and over the
   row-16 memory part 4 slept (slept here if part 4 did not run); frames searched per
   second, the shares of the time spent reading + decoding and detecting, and the speed-up
   of the forgotten memory (target ≥ 10×). Needs a rendered episode (its objects).

Run one part alone with ``--part offline`` (or ``filters``, ``consolidation``, ``online``,
``backward``); the load average is printed, since the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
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
ONLINE_ROWS = ("table1-1", "table1-2", "table1-3", "table1-6", "table1-16")
ONLINE_TARGET = 0.2  # % of the episode's duration
OFFLINE_ROWS = ("table1-16", "table1-5")
OFFLINE_TARGET = 5.0  # % of the episode's duration
SEARCH_TARGET = 10.0  # × faster over the row-16 memory than over the raw one
STAGE_SAMPLE = 2048  # camera frames each offline stage is timed on
VISION_ID = "Vision/ImageRGB/head_camera/rgb"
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


def bench_consolidation(tmp: Path, repeats: int = 3) -> list[tuple]:
    """Images/s from the first commit to "closed and on disk" (the best of ``repeats`` runs
    of 900 frames each: a shared machine only ever slows a run down)."""
    rows = []
    for label, noise, target in (("rendered-like", 0.0, 1000), ("with sensor noise", 2.0, 300)):
        cfg = StreamConfig(duration_s=30, width=320, height=240, noise=noise, joints_hz=1, seed=1)
        frames = [f for e, t, f in generate(cfg) if e.startswith("Vision")][:900]
        best, size = 0.0, 0
        for k in range(repeats):
            path = tmp / f"img-{noise}-{k}.ltm"
            start = time.perf_counter()
            with Memory(path, policy="none", capacity=0, ledger=False) as mem:
                for i, f in enumerate(frames):
                    mem.commit("Vision/ImageRGB/head_camera/rgb", i * 33_333_333, f)
            best = max(best, len(frames) / (time.perf_counter() - start))
            size = os.path.getsize(path)
            os.unlink(path)
        rows.append((f"320x240 RGB images ({label})", best, target, size / len(frames) / 1024))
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
        from robolethe.episode import iter_episode, load_episode_meta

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


def bench_online(tmp: Path) -> tuple[str, list[dict[str, Any]]]:
    """Per row: the filter time (wall and CPU, in all and for the camera), the episode's
    share, snapshots offered and kept. Each row is replayed twice: once reading the wall clock
    around the filters (what the target is about), once the committing thread's CPU clock
    (the same work without the waits for a core that the background writer's threads cause
    when the replay runs faster than real time)."""
    label, duration, stream = _episode_stream()
    rows = []
    for policy in ONLINE_ROWS:
        row: dict[str, Any] = {"policy": policy}
        for clock in ("wall", "cpu"):
            path = tmp / f"online-{policy}.ltm"
            offered = 0
            with Memory(path, policy=policy) as mem:
                if clock == "cpu":
                    mem.clock = time.thread_time
                for eid, t, fields in stream():
                    mem.commit(eid, t, fields)
                    offered += 1
                mem.flush()
                kept = sum(mem.store.info(e).stored for e in mem.store.entities())
                seconds = mem.filter_seconds
                camera = sum(s for e, s in mem.filter_seconds_by_entity().items()
                             if str(e).startswith("Vision"))
            path.unlink()
            row.update({clock: seconds, f"{clock}_camera": camera, f"{clock}_share":
                        100 * seconds / duration, "offered": offered, "kept": kept})
        rows.append(row)
    return f"{label}, {duration:.0f} s", rows


def _episode_dir() -> Path | None:
    """The rendered episode parts 3-5 use (``$ROBOLETHE_BENCH_EPISODE`` or data/t512)."""
    chosen = os.environ.get("ROBOLETHE_BENCH_EPISODE")
    episode = Path(chosen) if chosen else ROOT / "data" / "t512"
    return episode if (episode / "raw.ltm").is_file() else None


def _raw_copy(tmp: Path) -> tuple[str, float, Path]:
    """(label, duration in s, a raw LTM in ``tmp``): a copy of the episode's (which is only
    read), else the generated stream recorded without forgetting."""
    from robolethe.store import copy_ltm

    path = tmp / "raw.ltm"
    episode = _episode_dir()
    if episode is not None:
        from robolethe.episode import load_episode_meta

        if not path.exists():
            copy_ltm(episode / "raw.ltm", path)
        return f"{episode} (rendered)", float(load_episode_meta(episode)["duration_s"]), path
    label, duration, stream = _episode_stream()
    if not path.exists():
        with Memory(path, policy="none", capacity=0, ledger=False) as mem:
            for eid, t, fields in stream():
                mem.commit(eid, t, fields)
    return label, duration, path


def _encoder_model(tmp: Path) -> tuple[str, Path]:
    """(label, model file) of the encoder part 4 sleeps with."""
    chosen = os.environ.get("ROBOLETHE_BENCH_ENCODER")
    if chosen:
        return chosen, Path(chosen)
    judged = ROOT / "reports" / "judged" / "encoder.model"
    if judged.is_file():
        return str(judged.relative_to(ROOT)), judged
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig

    path = tmp / "untrained.model"
    if not path.exists():
        TrainedEncoder.untrained(WAEConfig()).save(path)
    return "untrained, default size (no reports/judged/encoder.model)", path


def bench_offline_stages(tmp: Path, raw: Path, model_path: Path
                         ) -> tuple[list[tuple[str, int, float, str]], tuple[float, float]]:
    """Each stage alone on the same sample of camera frames: (stage, items, seconds, how);
    and the encoding step's seconds over the sample by the per-frame path and the
    pipelined one."""
    from robolethe.encoders.wae import TrainedEncoder
    from robolethe.machine import usable_cores
    from robolethe.offline.latent import LatentFilter, standardise
    from robolethe.offline.sleep import ENCODE_BATCH, NETWORK_BATCH
    from robolethe.store import LedgerRow, SQLiteWriter, bulk, codec, copy_ltm, open_ltm

    model = TrainedEncoder.load(model_path)
    workers, threads = bulk.decode_workers(), max(1, usable_cores() // 2)
    model.num_threads = threads  # as sleep sets it
    rows: list[tuple[str, int, float, str]] = []
    with open_ltm(raw) as ltm:
        times = ltm.times(VISION_ID)
        sample = times[::max(1, len(times) // STAGE_SAMPLE)][:STAGE_SAMPLE].tolist()
        spec = ltm.schema(VISION_ID)["image"]
        start = time.perf_counter()
        blobs = ltm.stored_blobs(VISION_ID, "image", sample)
        rows.append(("read blobs (SQLite)", len(blobs), time.perf_counter() - start, "1 thread"))
        start = time.perf_counter()
        frames = [codec.decode(spec, c, d) for _, c, d in blobs]
        rows.append(("decode PNG (store codec: OpenCV)", len(frames),
                     time.perf_counter() - start, "1 thread"))
        decode = bulk.blob_decoder(spec)
        start = time.perf_counter()
        frames = [decode(c, d) for _, c, d in blobs]
        rows.append(("decode PNG (store/bulk.py: imagecodecs)", len(frames),
                     time.perf_counter() - start, "1 thread"))
        start = time.perf_counter()
        small = np.stack([model.prepare(f) for f in frames])
        rows.append((f"resize to {small.shape[1]}×{small.shape[2]}", len(small),
                     time.perf_counter() - start, "1 thread"))
        start = time.perf_counter()
        z = model.encode(small, batch_size=NETWORK_BATCH)
        rows.append((f"encode (WAE, {NETWORK_BATCH} at once)", len(z),
                     time.perf_counter() - start, f"{threads} torch thread{'s' * (threads > 1)}"))
        start = time.perf_counter()
        LatentFilter(a_min_latent=0.1).judge(z)
        rows.append(("decide (latent filter, camera)", len(z), time.perf_counter() - start,
                     "1 thread"))
        robot = next(e for e in ltm.entities() if e != VISION_ID)
        start = time.perf_counter()
        _, vectors = bulk.raw_vectors(ltm, robot)
        rows.append((f"read numeric fields ({robot.entity})", len(vectors),
                     time.perf_counter() - start, "1 query per field"))
        start = time.perf_counter()
        LatentFilter(a_min_latent=0.0005).judge(standardise(vectors))
        rows.append((f"decide (latent filter, {robot.entity})", len(vectors),
                     time.perf_counter() - start, "1 thread"))
        # The encoding step before (one frame after another, decoded on this thread, the
        # stack resized by the encoder, torch on every core) and now (store/bulk.py:
        # decoding threads ahead, torch on half the cores).
        model.num_threads = usable_cores()
        start = time.perf_counter()
        batch: list[np.ndarray] = []
        for _, frame in ltm.data_arrays(VISION_ID, "image", sample):
            batch.append(frame)
            if len(batch) == ENCODE_BATCH:
                model.encode(np.stack(batch), batch_size=ENCODE_BATCH)
                batch.clear()
        if batch:
            model.encode(np.stack(batch), batch_size=ENCODE_BATCH)
        per_frame = time.perf_counter() - start
        model.num_threads = threads
        start = time.perf_counter()
        for _, prepared in bulk.decoded_batches(ltm, VISION_ID, "image", sample, ENCODE_BATCH,
                                                prepare=model.prepare, workers=workers):
            model.encode(prepared, batch_size=NETWORK_BATCH)
        pipelined = time.perf_counter() - start
    scratch = tmp / "scratch.ltm"
    copy_ltm(raw, scratch)
    with SQLiteWriter(scratch, create=False) as store:
        encoder_id = store.add_encoder("wae", model.content_hash, model.config.to_json(),
                                       model.to_bytes())
        start = time.perf_counter()
        store.write_latents(VISION_ID, "image", encoder_id, sample, z)
        rows.append(("write latents", len(sample), time.perf_counter() - start,
                     "1 transaction"))
        robot_times = store.times(robot)
        start = time.perf_counter()
        store.delete(robot, robot_times[::2].tolist(),
                     [LedgerRow(robot, t, "latent", 0.0, 0.1, i % 2 == 1)
                      for i, t in enumerate(robot_times.tolist())])
        rows.append((f"write deletions + ledger ({robot.entity})", len(robot_times),
                     time.perf_counter() - start, "1 transaction"))
    from robolethe.store import remove_ltm

    remove_ltm(scratch)
    return rows, (per_frame, pipelined)


def _robolethe_command() -> list[str]:
    script = Path(sys.executable).with_name("robolethe")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from robolethe.cli import main; main()"]


def bench_offline_sleep(tmp: Path, raw: Path, model_path: Path
                        ) -> list[tuple[str, float, float, dict[str, float], int, int]]:
    """Per row: (policy, wall seconds of `robolethe sleep`, its CPU seconds, its step seconds,
    snapshots before, after). The slept copies stay in ``tmp`` (part 5 searches the row-16 one)."""
    from robolethe.store import copy_ltm, remove_ltm

    rows = []
    for policy in OFFLINE_ROWS:
        path = tmp / f"sleep-{policy}.ltm"
        remove_ltm(path)
        copy_ltm(raw, path)
        cmd = [*_robolethe_command(), "sleep", str(path), "--policy", policy,
               "--encoder", str(model_path), "--quiet", "--json"]
        cpu_before = _children_cpu()
        start = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - start
        cpu = _children_cpu() - cpu_before
        if done.returncode != 0:
            sys.exit(f"error: {' '.join(cmd)} failed:\n{done.stderr}")
        report = json.loads(done.stdout)
        before = sum(e["before"] for e in report["entities"])
        after = sum(e["after"] for e in report["entities"])
        rows.append((policy, wall, cpu, report["seconds"], before, after))
    return rows


def _children_cpu() -> float:
    """CPU seconds (user + system) of the finished child processes so far."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def bench_backward(tmp: Path, raw: Path, row16: Path
                   ) -> list[tuple[str, int, float, float, float, int]]:
    """Per memory: (label, frames searched, seconds, detecting (summed over the detection
    threads, one per core), reading and decoding the same frames alone, objects found)."""
    from robolethe import open_ltm
    from robolethe.eval.experiment import detector_for_episode, load_episode
    from robolethe.eval.localization import SearchStats, last_seen
    from robolethe.machine import usable_cores

    episode = _episode_dir()
    assert episode is not None
    ep = load_episode(episode)
    detector = detector_for_episode(ep)
    names = [m.name for m in ep.models]
    rows = []
    for label, path in (("raw", raw), ("row 16 (table1-16)", row16)):
        detecting = [0.0]

        def timed(image: np.ndarray, detecting: list[float] = detecting) -> set[str]:
            start = time.perf_counter()
            found = detector(image)
            detecting[0] += time.perf_counter() - start
            return found

        stats = SearchStats()
        with open_ltm(path) as ltm:
            start = time.perf_counter()
            answers = last_seen(ltm, timed, names, stats=stats, workers=usable_cores())
            seconds = time.perf_counter() - start
            start = time.perf_counter()  # the same frames read and decoded, nothing detected
            for i, _ in enumerate(ltm.iter_backward(VISION_ID)):
                if i + 1 >= stats.frames_searched:
                    break
            reading = time.perf_counter() - start
        found = sum(a is not None for a in answers.values())
        rows.append((label, stats.frames_searched, seconds, detecting[0], reading, found))
    return rows


def _objects() -> list[str]:
    """The names of the rendered episode's objects (part 5 asks for each)."""
    from robolethe.eval.experiment import load_episode

    episode = _episode_dir()
    assert episode is not None
    return [m.name for m in load_episode(episode).models]


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.1f} (1 min), {five:.1f} (5 min)"


def part_filters() -> bool:
    print("\n1. Similarity filter per frame, n = 2 (floor: memcpy of frame + 2 references)")
    print(f"{'size':>8} {'D':>7} {'µs/frame':>9} {'floor µs':>9} {'× floor':>8}  target  "
          f"{'naive × floor':>13}")
    ok = True
    for size, kind, t, tf, ratio, naive in bench_filters():
        good = ratio < 2.0
        ok &= good
        print(f"{size:>8} {kind:>7} {t:9.1f} {tf:9.1f} {ratio:8.2f}  <2 {'ok ' if good else 'MISS'}"
              f" {naive:13.1f}")
    return ok


def part_consolidation(tmp: Path) -> bool:
    print("\n2. Consolidation into SQLite (commit → flushed on disk, background writer)")
    print(f"{'stream':<38} {'per s':>9} {'target':>7} {'KiB each':>9}")
    ok = True
    for label, rate, target, kib in bench_consolidation(tmp):
        good = rate >= target
        ok &= good
        print(f"{label:<38} {rate:9.0f} {'≥' + str(target):>7} {kib:9.2f}  "
              f"({rate / target:.1f}× target{'' if good else ', MISS'})")
    return ok


def part_online(tmp: Path) -> bool:
    label, online = bench_online(tmp)
    print(f"\n3. Online filters over an episode with the background writer running: {label}")
    print("   wall = the wall clock around the filters (the target); cpu = the committing "
          "thread's CPU clock (a second replay)")
    print(f"{'policy':<10} {'wall s':>7} {'% of episode':>13} {'target':>7} {'camera':>7} "
          f"{'cpu s':>6} {'cpu %':>6} {'camera':>7} {'µs/snapshot':>12} {'offered':>8} "
          f"{'kept':>7}")
    ok = True
    for r in online:
        good = r["wall_share"] <= ONLINE_TARGET
        ok &= good
        print(f"{r['policy']:<10} {r['wall']:7.3f} {r['wall_share']:12.3f}% "
              f"{'≤' + str(ONLINE_TARGET) + '%':>7} {r['wall_camera']:7.3f} {r['cpu']:6.3f} "
              f"{r['cpu_share']:5.3f}% {r['cpu_camera']:7.3f} "
              f"{r['wall'] / r['offered'] * 1e6:12.1f} "
              f"{r['offered']:8d} {r['kept']:7d}{'' if good else '  MISS'}")
    return ok


def part_offline(tmp: Path) -> bool:
    label, duration, raw = _raw_copy(tmp)
    encoder_label, model_path = _encoder_model(tmp)
    print(f"\n4. Offline pass (sleep) on a copy of {label}, {duration:.0f} s; encoder "
          f"{encoder_label}; {_load()}")
    stages, (per_frame, pipelined) = bench_offline_stages(tmp, raw, model_path)
    print(f"{'stage, alone':<44} {'items':>7} {'s':>7} {'per s':>8}  how")
    for stage, n, seconds, how in stages:
        print(f"{stage:<44} {n:7d} {seconds:7.2f} {n / seconds:8.0f}  {how}")
    n = stages[0][1]
    print(f"encoding step over the same {n} frames: before (per frame, torch on every core) "
          f"{per_frame:.2f} s "
          f"({n / per_frame:.0f} frames/s), pipelined {pipelined:.2f} s "
          f"({n / pipelined:.0f} frames/s): {per_frame / pipelined:.2f}× faster")
    print("`robolethe sleep` (CPU s: user + system of the command; on an idle machine its wall "
          "time cannot be below CPU s / cores)")
    print(f"{'policy':<12} {'wall s':>7} {'% of episode':>13} {'target':>7} {'CPU s':>7} "
          f"{'kept':>15}  steps (s)")
    ok = True
    for policy, wall, cpu, steps, before, after in bench_offline_sleep(tmp, raw, model_path):
        share = 100 * wall / duration
        good = share <= OFFLINE_TARGET
        ok &= good
        step_text = ", ".join(f"{k} {v:.1f}" for k, v in steps.items() if v >= 0.05)
        print(f"{policy:<12} {wall:7.2f} {share:12.2f}% {'≤' + str(OFFLINE_TARGET) + '%':>7} "
              f"{cpu:7.1f} {after:7d}/{before:<7d}  {step_text}{'' if good else '  MISS'}")
    print(f"({_load()})")
    return ok


def part_backward(tmp: Path) -> bool:
    if _episode_dir() is None:
        print("\n5. Backward search: skipped (needs a rendered episode: data/t512 or "
              "$ROBOLETHE_BENCH_EPISODE)")
        return True
    _, _, raw = _raw_copy(tmp)
    row16 = tmp / "sleep-table1-16.ltm"
    if not row16.exists():
        from robolethe.offline.sleep import sleep
        from robolethe.store import copy_ltm

        _, model_path = _encoder_model(tmp)
        copy_ltm(raw, row16)
        sleep(row16, "table1-16", encoder=model_path, progress=False)
    from robolethe.machine import usable_cores

    print(f"\n5. Backward search, where did I last see each object (every object of "
          f"{_episode_dir()}): raw vs row 16, detecting on {usable_cores()} threads; {_load()}")
    print("(per frame: reading + decoding alone, and detecting in one thread; share: of the "
          "two together)")
    print(f"{'memory':<20} {'frames':>7} {'s':>8} {'frames/s':>9} {'decode ms':>10} "
          f"{'detect ms':>10} {'decode %':>9} {'detect %':>9} {'found':>9}")
    rows = bench_backward(tmp, raw, row16)
    for label, frames, seconds, detecting, reading, found in rows:
        decode_ms, detect_ms = 1e3 * reading / frames, 1e3 * detecting / frames
        work = decode_ms + detect_ms
        print(f"{label:<20} {frames:7d} {seconds:8.2f} {frames / seconds:9.1f} "
              f"{decode_ms:10.2f} {detect_ms:10.2f} {100 * decode_ms / work:8.1f}% "
              f"{100 * detect_ms / work:8.1f}% {found:4d}/{len(_objects()):<4d}")
    speedup = rows[0][2] / rows[1][2]
    good = speedup >= SEARCH_TARGET
    print(f"row 16 answers {speedup:.1f}× faster than raw (target ≥ {SEARCH_TARGET:g}×)"
          f"{'' if good else '  MISS'}; {_load()}")
    raw_found, kept_found = rows[0][5], rows[1][5]
    if kept_found < raw_found / 2:
        # An untrained encoder's latents are all alike: the latent filter then forgets nearly
        # every frame, and a search over almost nothing is fast for no merit.
        print(f"NOT COMPARABLE: the row-16 memory finds {kept_found} of the {raw_found} objects "
              "the raw one finds (its encoder is untrained?); set $ROBOLETHE_BENCH_ENCODER to "
              "a trained one (robolethe train-encoder)")
        return False
    return good


PARTS = ("filters", "consolidation", "online", "offline", "backward")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--part", choices=PARTS, action="append",
                        help="run only this part (repeatable); default: all")
    args = parser.parse_args()
    parts = args.part or list(PARTS)
    print(f"robolethe core benchmark — {os.cpu_count()} CPUs, {_load()}")
    ok = True
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        if "filters" in parts:
            ok &= part_filters()
        if "consolidation" in parts:
            ok &= part_consolidation(tmp)
        if "online" in parts:
            ok &= part_online(tmp)
        if "offline" in parts:
            ok &= part_offline(tmp)
        if "backward" in parts:
            ok &= part_backward(tmp)
    print("\nall targets met" if ok else "\nSOME TARGETS MISSED")


if __name__ == "__main__":
    main()
