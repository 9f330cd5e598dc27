"""Bag benchmark: ingest and filter throughput, and filter memory on a bag larger than allowed.

Run: ``.venv/bin/python benchmarks/bench_bags.py`` (or ``make bench BENCH=bags``).

1. A generated MCAP bag (ROS 2): head-camera RGB 320×240 rgb8 at 30 Hz and JointState
   (7 joints) at 100 Hz, from :mod:`robolethe.testing.synthetic` (still phases and pans).
2. Throughput in messages/s and MB/s (serialized bytes read) of: a plain streaming read of
   every message (the floor: rosbags reading and nothing else), ``ingest`` with policy
   ``none`` (every image PNG-compressed into the LTM) and ``table1-6`` (frequency + MSE),
   and ``filter`` with ``table1-6``. Each is also given as a multiple of the read floor, the
   number that survives a noisy shared machine.
3. Peak memory of ``filter`` in a child process, on a small bag and on bags (MCAP and ROS 1)
   larger than the address space the child is allowed (``RLIMIT_AS``): the filter must
   finish under the limit, and its peak RSS must not grow with the bag.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from robolethe.io import BagReader, BagWriter, filter_bag, ingest  # noqa: E402
from robolethe.io import convert as C  # noqa: E402
from robolethe.io import types as T  # noqa: E402
from robolethe.testing.synthetic import IMAGE_ID, StreamConfig, generate  # noqa: E402

JOINT_NAMES = [f"joint_{i}" for i in range(7)]


def make_bag(path: Path, seconds: float, pool_s: float = 10.0) -> Path:
    """A bag of ``seconds`` of 30 Hz images and 100 Hz joints; the first ``pool_s`` seconds
    of the generated stream repeat (time keeps running), so large bags are quick to make."""
    cfg = StreamConfig(duration_s=min(seconds, pool_s), width=320, height=240)
    pool = list(generate(cfg))
    period = int(round(cfg.duration_s * 1e9))
    t0 = 1_700_000_000_000_000_000
    with BagWriter(path) as w:
        cam = w.add_topic("/head_camera/rgb", T.IMAGE)
        joints = w.add_topic("/joint_states", T.JOINT_STATE)
        # Serialize each pooled message once; a repeat only needs a new header stamp, so the
        # bytes are copied and the stamp patched (CDR: 4-byte encapsulation, then sec, nanosec).
        # ROS 1 has the stamp at the same offsets (after a 4-byte seq).
        serialize = w.typestore.serialize_ros1 if w.ros1 else w.typestore.serialize_cdr
        blobs = []
        for entity, t, fields in pool:
            if entity == IMAGE_ID:
                msg = C.image_msg(w.typestore, 0, "head_camera", fields["image"])
                blobs.append((cam, t, bytearray(serialize(msg, T.IMAGE))))
            else:
                msg = C.joint_state_msg(w.typestore, 0, JOINT_NAMES, fields)
                blobs.append((joints, t, bytearray(serialize(msg, T.JOINT_STATE))))
        rounds = int(np.ceil(seconds / cfg.duration_s))
        for r in range(rounds):
            for conn, t, blob in blobs:
                stamp = t0 + r * period + t
                if r * period + t >= seconds * 1e9:
                    break
                blob[4:8] = (stamp // 10**9).to_bytes(4, "little", signed=True)
                blob[8:12] = (stamp % 10**9).to_bytes(4, "little")
                w.write(conn, stamp, bytes(blob))
    return path


def read_floor(bag: Path) -> tuple[int, int, float]:
    start = time.perf_counter()
    n = nbytes = 0
    with BagReader(bag) as reader:
        for _, _, data in reader.messages():
            n += 1
            nbytes += len(data)
    return n, nbytes, time.perf_counter() - start


_CHILD = r"""
import json, resource, sys, time
limit = int(sys.argv[3])
if limit:
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
from robolethe.io import filter_bag
start = time.perf_counter()
report = filter_bag(sys.argv[1], sys.argv[2], "table1-6")
status = dict(l.split(":", 1) for l in open("/proc/self/status") if ":" in l)
print(json.dumps({"seconds": time.perf_counter() - start,
                  "hwm_kb": int(status["VmHWM"].split()[0]),
                  "peak_vm_kb": int(status["VmPeak"].split()[0]),
                  "kept": report.messages_out, "read": report.messages_in}))
"""


def filter_in_child(bag: Path, out: Path, limit_bytes: int) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               PYTHONPATH=str(ROOT / "src"))
    done = subprocess.run([sys.executable, "-c", _CHILD, str(bag), str(out), str(limit_bytes)],
                          capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise SystemExit(f"filter child failed (limit {limit_bytes >> 20} MiB):\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="length of the throughput bag (s of recording)")
    parser.add_argument("--budget-mb", type=int, default=600,
                        help="address space the memory-test filter process may use (MiB)")
    parser.add_argument("--big-factor", type=float, default=2.0,
                        help="the large bag is this many times the budget")
    parser.add_argument("--workdir", default=str(ROOT / "data" / "bench_bags"))
    parser.add_argument("--keep", action="store_true", help="keep the generated bags")
    args = parser.parse_args()
    work = Path(args.workdir)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    print(f"machine: {os.cpu_count()} cores, shared; times are wall clock", flush=True)

    bag = make_bag(work / "bench.mcap", args.seconds)
    size = bag.stat().st_size
    n, nbytes, t_read = read_floor(bag)
    print(f"bag: {args.seconds:.0f} s, 320x240 rgb8 @ 30 Hz + JointState(7) @ 100 Hz, "
          f"{n} messages, {size / 1e6:.0f} MB (MCAP)")
    rows = [("read (floor)", t_read, "")]
    for policy in ("none", "table1-6"):
        ltm = work / f"ingest-{policy}.ltm"
        report = ingest([bag], ltm, policy=policy)
        kept = report.kept.get(IMAGE_ID, 0)
        rows.append((f"ingest {policy}", report.seconds,
                     f"images kept {kept}/{report.offered.get(IMAGE_ID, 0)}, "
                     f"LTM {ltm.stat().st_size / 1e6:.0f} MB"))
    report = filter_bag(bag, work / "filtered.mcap", "table1-6")
    rows.append(("filter table1-6", report.seconds,
                 f"kept {report.messages_out}/{report.messages_in} messages, "
                 f"{report.bytes_out / 1e6:.0f} MB"))
    print(f"{'':18} {'msg/s':>9} {'MB/s':>7} {'× read':>7}  notes")
    for name, seconds, note in rows:
        print(f"{name:18} {n / seconds:9.0f} {nbytes / 1e6 / seconds:7.1f} "
              f"{seconds / t_read:7.1f}  {note}", flush=True)

    budget = args.budget_mb << 20
    big_seconds = args.big_factor * budget / (size / args.seconds)
    small_seconds = big_seconds / 8
    print(f"\nmemory: filter table1-6 in a child process limited to RLIMIT_AS = "
          f"{args.budget_mb} MiB", flush=True)
    for label, secs, suffix in (("small MCAP", small_seconds, ".mcap"),
                                ("large MCAP", big_seconds, ".mcap"),
                                ("large ROS 1", big_seconds, ".bag")):
        path = make_bag(work / f"mem{suffix}", secs)
        out = work / f"mem-out{suffix}"
        bsize = path.stat().st_size
        got = filter_in_child(path, out, budget)
        print(f"  {label:11}: bag {bsize / 2**20:6.0f} MiB ({bsize / budget:.2f}× budget), "
              f"peak RSS {got['hwm_kb'] / 1024:6.0f} MiB ({got['hwm_kb'] * 1024 / bsize:.3f}× "
              f"bag), peak VM {got['peak_vm_kb'] / 1024:.0f} MiB, "
              f"{got['read'] / got['seconds']:.0f} msg/s, "
              f"{bsize / 1e6 / got['seconds']:.0f} MB/s", flush=True)
        for done in (path, out, out.with_name(out.name + ".ledger.csv")):
            done.unlink()
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
