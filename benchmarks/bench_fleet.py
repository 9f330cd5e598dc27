"""Fleet benchmark: many generated robot memories, one Lance store on S3, sleep on Ray.

In one run, on this machine:

- generates ``--robots`` robot LTMs (default 100), each ``--minutes`` of the synthetic stream
  (:mod:`robolethe.testing.synthetic`: a 96×72 head camera at 10 Hz, joints at 20 Hz, the
  robot's pose at 4 Hz) recorded through policy ``table1-6``; cached under
  ``data/bench_fleet/`` for reruns (not a measured figure);
- sleeps every LTM (decay, then encoding with a small untrained WAE) one after the other
  and as Ray tasks on a local Ray instance (``--workers`` CPUs), on two copies, and checks
  that both give the same LTMs;
- publishes every slept LTM into a Lance store on a local S3-compatible server (moto in its own
  process, on 127.0.0.1) and into a ``file://`` store: MB/s and snapshots/s (published
  without compaction), then one compaction and a re-publish with nothing new;
- asks the fleet "where did each robot last see it?" (last-seen over every robot, and with a
  robot filter), the Timeline ``at_or_before`` across robots with data, and the latent kNN
  ("snapshots like this one", k = 10): median latency, before and after the compaction;
- sleeps ten robots again (age-mode decay: what is older than half the recording) and
  re-publishes them: forgetting propagated, compacted, and the forgotten bytes checked
  absent from every object.

Usage::

    .venv/bin/python benchmarks/bench_fleet.py [--small] [--robots N] [--minutes M]
                                               [--workers W] [--json OUT]

``--small`` (10 robots × 1 minute) runs in about a minute; the default in several minutes
on two cores (most of it generating the memories the first time).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from robolethe import Memory, open_ltm
from robolethe.machine import describe
from robolethe.testing.synthetic import IMAGE_ID, StreamConfig, generate

POSE = "RobotState/Localization/robot/global_pose"
DATA = Path("data/bench_fleet")
CREDS = {"aws_access_key_id": "bench", "aws_secret_access_key": "bench"}
SLEEP_POLICY = '''name = "bench-fleet"
[[rule]]
match = "Vision"
[rule.offline.decay]
a_min = {a_min}
[rule.offline.encoding]
encoder = "wae"
[[rule]]
match = "RobotState"
[rule.offline.decay]
a_min = {a_min}
'''


def record(args: tuple[str, int, float]) -> str:
    """One robot's LTM: ``minutes`` of the synthetic stream through table1-6, with a pose."""
    path, seed, minutes = args
    seconds = minutes * 60.0
    with Memory(path, policy="table1-6") as mem:
        for eid, t, fields in generate(StreamConfig(duration_s=seconds, width=96, height=72,
                                                    camera_hz=10.0, joints_hz=20.0,
                                                    seed=seed)):
            mem.commit(eid, t, fields)
        rng = np.random.default_rng(seed)
        x, y = rng.uniform(-10, 10, 2)
        for i in range(int(seconds * 4)):
            mem.commit(POSE, i * 250_000_000,
                       {"pose": np.array([x + 0.01 * i, y, 0.1 * seed], np.float64)})
    return path


def memories(n: int, minutes: float, jobs: int) -> tuple[list[Path], float]:
    folder = DATA / f"robots-{n}x{minutes:g}min"
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"robot-{i:03d}.ltm" for i in range(n)]
    todo = [(str(p), i, minutes) for i, p in enumerate(paths) if not (folder / f"{p.name}.ok"
                                                                    ).exists()]
    t0 = time.perf_counter()
    if todo:
        print(f"generating {len(todo)} robot memories ({minutes:g} min each) in {folder} ...",
              flush=True)
        for p, _, _ in todo:
            for suffix in ("", "-wal", "-shm"):
                Path(p + suffix).unlink(missing_ok=True)
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for done in pool.map(record, todo):
                Path(done + ".ok").write_text("")
    return paths, time.perf_counter() - t0


def copies(paths: list[Path], folder: Path) -> list[Path]:
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    return [Path(shutil.copy(p, folder / p.name)) for p in paths]


def contents(path: Path) -> tuple[Any, ...]:
    with open_ltm(path) as m:
        return tuple((str(e), m.times(e).tolist()) for e in m.entities()) + (
            tuple(m.ledger()),)


def start_moto() -> tuple[subprocess.Popen[bytes], str]:
    """moto's S3 server in its own process on a free port of 127.0.0.1 (in this process it
    would share the GIL with the publisher it is measured against)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p",
                             str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(300):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return proc, f"http://127.0.0.1:{port}"
        except OSError:
            time.sleep(0.1)
    proc.terminate()
    raise SystemExit("moto's S3 server did not start")


def fragments(endpoint: str) -> int:
    from robolethe.fleet.store import FleetStore

    ds = FleetStore("s3://fleet/site", endpoint=endpoint, storage_options=CREDS
                    ).dataset("snapshots")
    return 0 if ds is None else len(ds.get_fragments())


def queries(endpoint: str, par: list[Path], n: int) -> dict[str, float]:
    """Median latencies (ms) of the fleet queries, through a read-only store opened as a
    site's query service opens it."""
    from robolethe.fleet.query import FleetTimeline, similar
    from robolethe.fleet.store import FleetStore

    store = FleetStore("s3://fleet/site", endpoint=endpoint, storage_options=CREDS)
    fleet = FleetTimeline(store)
    with open_ltm(par[0]) as m:
        end = int(m.latest(IMAGE_ID).time_ns)
        times, _, _ = m.latents(IMAGE_ID)
    cuts = np.random.default_rng(0).integers(0, end, 20)
    some = [f"robot-{i:03d}" for i in range(0, n, max(1, n // 5))][:5]
    got = {
        "last_seen_all_robots": median_ms(lambda i: fleet.last_seen(POSE, int(cuts[i])), 20),
        "last_seen_5_robots": median_ms(
            lambda i: FleetTimeline(store, some).last_seen(POSE, int(cuts[i])), 20),
        "at_or_before_fleet_with_image": median_ms(
            lambda i: fleet.at_or_before(IMAGE_ID, int(cuts[i])), 20),
        "knn_k10_all_robots": median_ms(
            lambda i: similar(store, like=("robot-000", IMAGE_ID, int(times[i])), k=10), 20),
        "knn_k10_5_robots": median_ms(
            lambda i: similar(store, like=("robot-000", IMAGE_ID, int(times[i])), k=10,
                              robots=some), 20),
    }
    return {k: round(v, 1) for k, v in got.items()}


def median_ms(fn: Any, repeats: int) -> float:
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def main(argv: list[str]) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--small", action="store_true", help="10 robots × 1 minute")
    parser.add_argument("--robots", type=int, default=None)
    parser.add_argument("--minutes", type=float, default=None)
    parser.add_argument("--workers", type=int, default=2, help="Ray CPUs (and generators)")
    parser.add_argument("--json", type=Path, help="write the figures here as JSON")
    args = parser.parse_args(argv)
    n = args.robots or (10 if args.small else 100)
    minutes = args.minutes or (1.0 if args.small else 2.0)
    out: dict[str, Any] = {"machine": describe(), "robots": n, "minutes_per_robot": minutes}

    import lance  # noqa: F401  (the fleet extra; fail before any work)
    import ray

    from robolethe.encoders.wae import TrainedEncoder, WAEConfig
    from robolethe.fleet.compute import sleep_many
    from robolethe.fleet.publish import publish
    from robolethe.fleet.store import FleetStore

    paths, gen_s = memories(n, minutes, args.workers)
    out["generate_s_not_measured"] = round(gen_s, 1)
    work = DATA / "work"
    work.mkdir(parents=True, exist_ok=True)
    encoder = work / "tiny.model"
    encoder.write_bytes(TrainedEncoder.untrained(
        WAEConfig(image_size=32, latent_dim=16, base_channels=8)).to_bytes())
    policy = work / "sleep.toml"
    policy.write_text(SLEEP_POLICY.format(a_min=1.3))

    # --- sleep: sequential against Ray ---------------------------------------------------
    seq = copies(paths, work / "seq")
    par = copies(paths, work / "ray")
    t0 = time.perf_counter()
    sleep_many([str(p) for p in seq], policy, encoder=str(encoder), progress=False)
    out["sleep_sequential_s"] = round(time.perf_counter() - t0, 2)
    ray_tmp = tempfile.mkdtemp(prefix="rl-ray-", dir="/tmp")
    t0 = time.perf_counter()
    ray.init(num_cpus=args.workers, _temp_dir=ray_tmp, include_dashboard=False,
             configure_logging=False, log_to_driver=False, object_store_memory=200 * 1024**2)
    out["ray_start_s"] = round(time.perf_counter() - t0, 2)
    try:
        t0 = time.perf_counter()
        sleep_many([str(p) for p in par], policy, encoder=str(encoder), progress=False,
                   ray_address="local")
        out["sleep_ray_s"] = round(time.perf_counter() - t0, 2)
    finally:
        ray.shutdown()
        shutil.rmtree(ray_tmp, ignore_errors=True)
    same = all(contents(a) == contents(b) for a, b in zip(seq, par, strict=True))
    out["sleep_ray_same_as_sequential"] = same
    out["sleep_speedup"] = round(out["sleep_sequential_s"] / out["sleep_ray_s"], 2)
    print(f"sleep {n} LTMs: sequential {out['sleep_sequential_s']} s, Ray "
          f"({args.workers} CPUs) {out['sleep_ray_s']} s (x{out['sleep_speedup']}; Ray "
          f"start {out['ray_start_s']} s not counted); same LTMs: {same}", flush=True)
    if not same:
        raise SystemExit("Ray and sequential sleeps differ")

    # --- publish ---------------------------------------------------------------------------
    import boto3

    server, endpoint = start_moto()
    client = boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1",
                          aws_access_key_id="bench", aws_secret_access_key="bench")
    client.create_bucket(Bucket="fleet")
    try:
        local_root = work / "file-store"
        if local_root.exists():
            shutil.rmtree(local_root)
        stores = {"s3 (moto, 127.0.0.1)": FleetStore("s3://fleet/site", endpoint=endpoint,
                                                     storage_options=CREDS, create=True),
                  "file://": FleetStore(f"file://{local_root.absolute()}", create=True)}
        for label, store in stores.items():
            sent = snaps = 0
            t0 = time.perf_counter()
            for i, p in enumerate(par):
                r = publish(p, store, f"robot-{i:03d}", compact=False)
                sent += r.uploaded_bytes
                snaps += r.uploaded
            wall = time.perf_counter() - t0
            key = "s3" if label.startswith("s3") else "file"
            out[f"publish_{key}"] = {"seconds": round(wall, 2), "bytes": sent,
                                     "snapshots": snaps,
                                     "MB_per_s": round(sent / wall / 1e6, 2),
                                     "snapshots_per_s": round(snaps / wall, 1)}
            print(f"publish {n} robots to {label}: {sent / 1e6:.1f} MB, {snaps} snapshots in "
                  f"{wall:.1f} s = {sent / wall / 1e6:.2f} MB/s, {snaps / wall:.0f} snapshots/s",
                  flush=True)
            if key == "s3":
                out["query_ms_uncompacted"] = queries(endpoint, par, n)
                print(f"  queries before compaction ({fragments(endpoint)} snapshot fragments)"
                      ", median of 20, ms: " + ", ".join(
                          f"{k} {v}" for k, v in out["query_ms_uncompacted"].items()),
                      flush=True)
            t0 = time.perf_counter()
            report = store.compact()
            out[f"compact_after_publish_{key}_s"] = round(time.perf_counter() - t0, 2)
            t0 = time.perf_counter()
            again = publish(par[0], store, "robot-000", compact=False)
            out[f"republish_nothing_new_{key}_s"] = round(time.perf_counter() - t0, 3)
            assert again.uploaded == again.updated == again.deleted == 0
            print(f"  then compaction {out[f'compact_after_publish_{key}_s']} s "
                  f"({sum(report.fragments_removed.values())} fragments merged into "
                  f"{sum(report.fragments_added.values())}); a re-publish with nothing new "
                  f"{out[f'republish_nothing_new_{key}_s']} s", flush=True)

        out["query_ms"] = queries(endpoint, par, n)
        print(f"queries after compaction ({fragments(endpoint)} snapshot fragments), median of "
              "20, ms: " + ", ".join(f"{k} {v}" for k, v in out["query_ms"].items()),
              flush=True)
        stats = {s.name: s for s in FleetStore("s3://fleet/site", endpoint=endpoint,
                                               storage_options=CREDS).stats()}
        out["fleet_rows"] = {name: s.rows for name, s in stats.items()}
        print("fleet rows: " + ", ".join(f"{k} {v}" for k, v in out["fleet_rows"].items()))

        # --- forgetting propagates: sleep ten robots harder, re-publish ----------------------
        # A second normalised decay judges only what arrived since the first, so the harder
        # pass is age mode: forget what is older than half the recording.
        harder = work / "harder.toml"
        span = minutes * 60.0
        harder.write_text('name = "bench-fleet-harder"\n[[rule]]\nmatch = "*"\n'
                          '[rule.offline.decay]\nmode = "age"\nfunction = "exponential"\n'
                          f'tau_s = {span}\na_min = {np.exp(-0.5):.6f}\n')
        store = stores["s3 (moto, 127.0.0.1)"]
        chosen = par[:min(10, n)]
        probes = []
        for p in chosen:
            with open_ltm(p) as m:
                first = int(m.times(IMAGE_ID)[0])
                blob = m._conn().execute(
                    "SELECT b.data FROM snapshots s JOIN blobs b ON b.snapshot = s.id WHERE "
                    "s.t = ? AND s.entity = (SELECT id FROM entities WHERE name = ?) AND "
                    "b.field = 'image'", (first, IMAGE_ID)).fetchone()[0]
            probes.append(bytes(blob)[len(blob) // 2:len(blob) // 2 + 48])
        sleep_many([str(p) for p in chosen], harder, progress=False)
        t0 = time.perf_counter()
        deleted = removed = 0
        for i, p in enumerate(chosen):
            r = publish(p, store, f"robot-{i:03d}")
            deleted += r.deleted
            removed += r.compaction.total_bytes_removed if r.compaction else 0
        wall = time.perf_counter() - t0
        bodies = []
        for page in client.get_paginator("list_objects_v2").paginate(Bucket="fleet"):
            for obj in page.get("Contents", []):
                bodies.append(client.get_object(Bucket="fleet", Key=obj["Key"])["Body"].read())
        left = sum(1 for probe in probes if any(probe in b for b in bodies))
        out["forget"] = {"robots": len(chosen), "snapshots_deleted": deleted,
                         "seconds_with_compaction": round(wall, 2),
                         "bytes_removed_by_cleanup": removed,
                         "forgotten_probes_still_in_store": left,
                         "objects_scanned": len(bodies)}
        print(f"forgetting on {len(chosen)} robots: {deleted} snapshots deleted and compacted "
              f"in {wall:.1f} s ({removed / 1e6:.1f} MB of old data removed); forgotten "
              f"images still in any of {len(bodies)} objects: {left}", flush=True)
    finally:
        server.terminate()
        server.wait()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    os.environ.setdefault("TQDM_DISABLE", "1")
    main(sys.argv[1:])
