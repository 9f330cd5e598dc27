"""Live recording over DDS on this machine: a "robot" process publishes 1280×720 rgb8 and
640×480 rgb8 frames at 30 Hz each, joint states at 100 Hz and TF at 30 Hz (ROS 2 names,
types and QoS, loopback only); the recorder (this process) records them through a policy.

    python benchmarks/bench_record.py [--seconds 60] [--policy budget-1pct] [--best-effort]
                                      [--rss-every 10] [--tracemalloc] [--parts]

Prints, all measured in one run:

- messages sent, received and lost per topic;
- the recorder's CPU share (process CPU seconds over wall seconds, of one core), split by
  thread (Cyclone DDS's own threads, the recorder's thread, consolidation, the image
  encoders) and by stage, in thread CPU seconds: DDS/transport (Cyclone's threads and the
  take out of the readers), filters + conversion (CDR decode, conversion to snapshot
  fields, the online filters, the commit into working memory), encoding of kept frames
  (PNG, and the every-16th forgotten frame the size sample encodes), SQLite writes;
- the latency from publication (the source timestamp) to the commit into working memory
  (p50, p95; a fixed histogram, so measuring it does not grow the heap);
- the recorder's RSS sampled every ``--rss-every`` seconds, with the growth over the run
  after the first minute (working memory is full by then).

``--tracemalloc`` also traces the Python heap (slower) and prints what grew between a third
of the run and its end, and which object types grew in number. ``--parts`` measures only
the recorder's steps per 720p frame in this process, with no publisher beside it (the take,
the decode of a ``bytes`` payload against a ``memoryview``, page faults with and without
giving free memory back).
"""

from __future__ import annotations

import argparse
import collections
import gc
import os
import random
import resource
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

PUBLISHER = r'''
import sys, time
import numpy as np
from robolethe.io import convert as C, types as T
from robolethe.ros import dds
seconds, reliable = float(sys.argv[1]), sys.argv[2] == "reliable"
store = T.ros2_typestore()
rng = np.random.default_rng(0)
# a few frames to cycle through (scenes that change every second)
big = [rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8) for _ in range(4)]
small = [rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(4)]
p = dds.participant()
w = {t: dds.open_writer(p, t, m, reliable=reliable, depth=60, typestore=store)
     for t, m in [("/head/image_raw", T.IMAGE), ("/wrist/image_raw", T.IMAGE),
                  ("/joint_states", T.JOINT_STATE), ("/tf", T.TF_MESSAGE)]}
print("ready", flush=True)
time.sleep(3)
start = time.monotonic()
sent = {t: 0 for t in w}
k = 0
while time.monotonic() - start < seconds:
    now = time.time_ns()
    if k % 10 == 0:
        i = int(time.monotonic() - start) % 4
        m = C.image_msg(store, now, "head", big[i], "rgb8")
        dds.write_cdr(w["/head/image_raw"], store.serialize_cdr(m, T.IMAGE), now)
        m = C.image_msg(store, now, "wrist", small[i], "rgb8")
        dds.write_cdr(w["/wrist/image_raw"], store.serialize_cdr(m, T.IMAGE), now)
        pose = {"pose": np.array([0.01 * k, 0.0, 0.0])}
        m = C.tf_msg(store, now, "map", "base_link", pose)
        dds.write_cdr(w["/tf"], store.serialize_cdr(m, T.TF_MESSAGE), now)
        sent["/head/image_raw"] += 1; sent["/wrist/image_raw"] += 1; sent["/tf"] += 1
    if k % 3 == 0:
        m = C.joint_state_msg(store, now, [f"j{n}" for n in range(7)],
                              {"positions": np.sin(np.arange(7) + k * 0.01)})
        dds.write_cdr(w["/joint_states"], store.serialize_cdr(m, T.JOINT_STATE), now)
        sent["/joint_states"] += 1
    k += 1
    due = start + k / 300
    time.sleep(max(0.0, due - time.monotonic()))
print(" ".join(f"{t}={n}" for t, n in sent.items()), flush=True)
time.sleep(3)
'''

CLK_TCK = os.sysconf("SC_CLK_TCK")


def rss_mib() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def thread_cpu() -> dict[int, tuple[str, float]]:
    """CPU seconds (user + system) of each thread of this process, with its kernel name."""
    out: dict[int, tuple[str, float]] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        rest = stat[stat.rindex(")") + 2:].split()
        out[int(tid)] = (name, (int(rest[11]) + int(rest[12])) / CLK_TCK)
    return out


class Stages:
    """Thread CPU seconds spent in wrapped functions, per stage, over every thread."""

    def __init__(self) -> None:
        self.cpu: collections.Counter[str] = collections.Counter()
        self.calls: collections.Counter[str] = collections.Counter()
        self._lock = threading.Lock()

    def add(self, stage: str, seconds: float, calls: int = 1) -> None:
        with self._lock:
            self.cpu[stage] += seconds
            self.calls[stage] += calls

    def wrap(self, stage: str | Callable[..., str], fn: Callable[..., Any]) -> Callable[..., Any]:
        clock = time.thread_time

        def timed(*args: Any, **kwargs: Any) -> Any:
            t = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                self.add(stage(*args) if callable(stage) else stage, clock() - t)

        return timed


class Latency:
    """Publication → commit latencies in a fixed histogram (0.05 ms bins up to 5 s)."""

    BIN_NS = 50_000
    BINS = 100_000

    def __init__(self) -> None:
        self.counts = np.zeros(self.BINS + 1, dtype=np.int64)

    def add(self, ns: list[int]) -> None:
        idx = np.minimum(np.maximum(np.asarray(ns, dtype=np.int64), 0) // self.BIN_NS,
                         self.BINS)
        np.add.at(self.counts, idx, 1)

    def percentile(self, q: float) -> float:
        """In ms (the upper edge of the bin)."""
        cum = np.cumsum(self.counts)
        i = int(np.searchsorted(cum, q / 100 * cum[-1]))
        return (i + 1) * self.BIN_NS / 1e6


def parts(frames: int = 900) -> None:
    """The recorder's own steps on 1280×720 rgb8 frames in this process, with no publisher
    beside it: a writer and a reader on loopback, working memory as a deque of the newest
    100 frames. Per frame: the take (copy out of the reader), the decode of a ``bytes``
    payload against a ``memoryview`` of it, and minor page faults with and without giving
    free memory back every 300 frames (every 10 s at 30 Hz)."""
    from robolethe.io import convert as C
    from robolethe.io import types as T
    from robolethe.ros import dds
    from robolethe.ros.recorder import release_free_memory

    store = T.ros2_typestore()
    p = dds.participant()
    w = dds.open_writer(p, "/parts", T.IMAGE, typestore=store, depth=10)
    r = dds.open_reader(p, "/parts", T.IMAGE, reliable=True, typestore=store, depth=60)
    wait = dds.DataWait(p)
    wait.add(r)
    time.sleep(0.5)
    rng = np.random.default_rng(0)
    cdrs = [bytes(store.serialize_cdr(C.image_msg(
        store, 0, "head", rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8), "rgb8"),
        T.IMAGE)) for _ in range(4)]
    print(f"the recorder's steps per 1280×720 frame, {frames} frames in this process:")
    for label, view, trim in [("bytes payload, no release", False, 0),
                              ("memoryview, no release", True, 0),
                              ("memoryview, release every 300", True, 300)]:
        wm: collections.deque[np.ndarray] = collections.deque(maxlen=100)
        take = decode = release = 0.0
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for i in range(frames):
            dds.write_cdr(w, cdrs[i % 4], time.time_ns())
            wait.wait(1.0)
            t = time.thread_time()
            got = dds.take_cdr(r, 60)
            take += time.thread_time() - t
            for data, _ in got:
                t = time.thread_time()
                msg = store.deserialize_cdr(memoryview(data) if view else data, T.IMAGE)
                wm.append(C.decode_image(msg))
                decode += time.thread_time() - t
            if trim and i % trim == 0:
                t = time.thread_time()
                release_free_memory()
                release += time.thread_time() - t
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
        calls = -(-frames // trim) if trim else 0
        print(f"  {label:30s} take {take / frames * 1e3:.2f} ms, decode "
              f"{decode / frames * 1e3:.3f} ms, {faults / frames:.0f} page faults"
              + (f"; release {release / calls * 1e3:.1f} ms a call" if calls else ""))


def main() -> None:
    from robolethe.memory import Memory
    from robolethe.ros import dds
    from robolethe.ros import recorder as R
    from robolethe.store import codec, writer
    from robolethe.store.schema import SAMPLE_EVERY

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--policy", default="budget-1pct")
    ap.add_argument("--best-effort", action="store_true")
    ap.add_argument("--default-buffers", action="store_true",
                    help="Cyclone DDS's own socket buffers and message size (without the "
                         "large-data tuning of dds.loopback_config)")
    ap.add_argument("--rss-every", type=float, default=10.0, help="RSS sample period (s)")
    ap.add_argument("--release-every", type=float, default=None,
                    help="Recorder.release_every_s (default the recorder's own; 0: never)")
    ap.add_argument("--parts", action="store_true",
                    help="only the recorder's steps per frame, in this process (no publisher)")
    ap.add_argument("--tracemalloc", action="store_true",
                    help="trace the Python heap and print what grew (slows the recorder)")
    args = ap.parse_args()

    config = dds.loopback_config()
    if args.parts:
        os.environ.update(ROS_DOMAIN_ID=str(random.randint(100, 200)), CYCLONEDDS_URI=config)
        parts()
        return
    if args.default_buffers:
        config = (config.replace("<MaxMessageSize>65500B</MaxMessageSize>", "")
                  .split("<Internal>")[0] + "</Domain></CycloneDDS>")
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(100, 200)),
               CYCLONEDDS_URI=config)
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "CYCLONEDDS_URI")})
    latency = Latency()
    stages = Stages()

    # --- stage clocks (thread CPU time) around the recorder's steps ------------------------
    dds.take_cdr = stages.wrap("take", dds.take_cdr)
    R.LiveGraph.deserialize = stages.wrap("decode", R.LiveGraph.deserialize)  # type: ignore
    commit = Memory.commit
    Memory.commit = stages.wrap("commit", commit)  # type: ignore[method-assign]
    R.release_free_memory = stages.wrap("release", R.release_free_memory)

    def encode_stage(what: str, spec: Any) -> str:
        here = threading.current_thread().name.startswith("robolethe-consolidate")
        return f"encode {what} {'image' if spec.is_image else 'other'}{' here' if here else ''}"

    plain_encode = codec.encode
    kept_encode = stages.wrap(lambda spec, value: encode_stage("kept", spec), plain_encode)
    sample_encode = stages.wrap(lambda spec, value: encode_stage("sample", spec), plain_encode)
    codec.encode = kept_encode  # looked up at each call by the writer and its pool's jobs
    encoded_size = writer.SQLiteWriter.encoded_size

    def sized(self: Any, snapshots: Any) -> Any:
        # the size sample of forgotten snapshots: the consolidation thread encodes it (with
        # the pool) and waits, so nothing else is encoded meanwhile
        codec.encode = sample_encode
        try:
            return encoded_size(self, snapshots)
        finally:
            codec.encode = kept_encode

    writer.SQLiteWriter.encoded_size = sized  # type: ignore[method-assign]

    class Timed(R.Recorder):
        def _commit(self, samples, conn, stream):  # type: ignore[no-untyped-def]
            now = time.time_ns()
            latency.add([now - ts for _, ts in samples])
            t = time.thread_time()
            try:
                return super()._commit(samples, conn, stream)
            finally:
                stages.add("_commit", time.thread_time() - t, len(samples))

    with tempfile.TemporaryDirectory(prefix="robolethe-bench-record-") as tmp:
        pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(args.seconds),
                                "best-effort" if args.best_effort else "reliable"],
                               stdout=subprocess.PIPE, text=True, env=env)
        assert pub.stdout is not None and pub.stdout.readline().strip() == "ready"
        rec = Timed(Path(tmp) / "bench.ltm", args.policy, reliable=not args.best_effort,
                    discover_s=2.0, depth=60,
                    release_every_s=(R.RELEASE_EVERY_S if args.release_every is None
                                     else args.release_every or None))
        rec.open()
        assert rec.memory is not None
        rec.memory.clock = time.thread_time  # filter_seconds: the filters' CPU time
        if args.tracemalloc:
            import tracemalloc

            tracemalloc.start(8)
        stop = threading.Event()
        sent_line: list[str] = []

        def read_sent() -> None:
            assert pub.stdout is not None
            sent_line.append(pub.stdout.readline().strip())

        reader = threading.Thread(target=read_sent, daemon=True)
        reader.start()
        worker = threading.Thread(target=rec.run, args=(stop,), name="recorder", daemon=True)
        gc.collect()
        rss: list[tuple[float, float]] = [(0.0, rss_mib())]
        waiting: list[int] = [0]  # offers queued for the consolidation thread, at each sample
        cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        threads0 = thread_cpu()
        wall0 = time.monotonic()
        worker.start()
        snap1: Any = None
        types1: collections.Counter[str] | None = None
        while reader.is_alive():
            reader.join(args.rss_every - (time.monotonic() - wall0) % args.rss_every)
            elapsed = time.monotonic() - wall0
            rss.append((elapsed, rss_mib()))
            waiting.append(rec.memory._queue.qsize())
            if args.tracemalloc and snap1 is None and elapsed >= args.seconds / 3:
                snap1 = tracemalloc.take_snapshot()
                types1 = collections.Counter(type(o).__name__ for o in gc.get_objects())
        time.sleep(2.0)  # the last messages arrive
        # the window closes with every thread still alive (a finished one leaves /proc)
        wall = time.monotonic() - wall0
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        threads1 = thread_cpu()
        names = {t.native_id: t.name for t in threading.enumerate()}
        spent = collections.Counter(stages.cpu)
        calls = collections.Counter(stages.calls)
        filters = rec.memory.filter_seconds
        stop.set()
        worker.join()
        rss.append((wall, rss_mib()))
        waiting.append(rec.memory._queue.qsize())
        if args.tracemalloc:
            snap2 = tracemalloc.take_snapshot()
            types2 = collections.Counter(type(o).__name__ for o in gc.get_objects())
            traced = tracemalloc.get_traced_memory()
            tracemalloc.stop()
        rec.close()
        pub.wait()
        # what the status line's counts cost on the LTM as the run left it: the sums of
        # store.info() (what the recorder read every second before) and the counters
        from robolethe.store import open_ltm

        with open_ltm(Path(tmp) / "bench.ltm") as ltm:
            t = time.perf_counter()
            by_info = [ltm.info(e) for e in ltm.entities()]
            info_s = time.perf_counter() - t
            t = time.perf_counter()
            counts = ltm.online_counts()
            counts_s = time.perf_counter() - t
            assert counts == (sum(i.offered for i in by_info), sum(i.kept_online for i in by_info))

    # --- what was received ---------------------------------------------------------------
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    sent = dict(item.split("=") for item in sent_line[0].split())
    print(f"{args.seconds:.0f} s of data, policy {args.policy}, "
          f"{'best effort' if args.best_effort else 'reliable'}")
    for topic in sorted(sent):
        got = rec.report.received.get(topic, 0)
        print(f"  {topic}: sent {sent[topic]}, received {got}, "
              f"lost {int(sent[topic]) - got} (DDS says {rec.report.lost.get(topic, 0)}; "
              f"reader history full {rec.report.overflows.get(topic, 0)}×)")
    print(f"  kept {rec.report.kept} of {rec.report.offered} snapshots")

    # --- CPU by thread ---------------------------------------------------------------------
    by_thread: collections.Counter[str] = collections.Counter()
    dds_threads = set()
    for tid, (comm, after) in threads1.items():
        used = after - threads0.get(tid, (comm, 0.0))[1]
        name = names.get(tid)
        if name is None:
            group = "dds"
            dds_threads.add(comm)
        elif name == "recorder":
            group = "recorder"
        elif name.startswith("robolethe-consolidate"):
            group = "consolidate"
        elif name.startswith("robolethe-encode"):
            group = "encoders"
        else:
            group = "benchmark"  # the main thread (RSS samples) and the publisher's reader
        by_thread[group] += used
    pct = 100 / wall
    print(f"recorder CPU: {cpu:.1f} s over {wall:.1f} s = {cpu * pct:.0f} % of one core")
    print("  by thread: " + ", ".join(
        f"{label} {by_thread[g] * pct:.1f} %" for g, label in [
            ("dds", f"Cyclone DDS ({len(dds_threads)} threads)"), ("recorder", "recorder"),
            ("consolidate", "consolidation"), ("encoders", "image encoders"),
            ("benchmark", "benchmark")]))

    # --- CPU by stage ----------------------------------------------------------------------
    take, decode, commit_s = spent["take"], spent["decode"], spent["commit"]
    convert = spent["_commit"] - decode - commit_s

    def enc(what: str, kind: str = "") -> float:
        return sum(v for k, v in spent.items()
                   if k.startswith(f"encode {what} {kind}".rstrip()))

    def n_enc(what: str) -> int:
        return sum(v for k, v in calls.items() if k.startswith(f"encode {what} image"))

    enc_kept, enc_sample = enc("kept"), enc("sample")
    sqlite_s = by_thread["consolidate"] - sum(v for k, v in spent.items()
                                              if k.startswith("encode") and k.endswith("here"))
    fc = spent["_commit"]  # decode + conversion + filters + the rest of the commit
    rows = [
        ("DDS/transport", by_thread["dds"] + take,
         f"Cyclone's threads {by_thread['dds'] * pct:.1f} %, take {take * pct:.1f} %"),
        ("filters + conversion", fc,
         f"CDR decode {decode * pct:.1f} %, conversion {convert * pct:.1f} %, online filters "
         f"{filters * pct:.1f} %, commit into WM {(commit_s - filters) * pct:.1f} % "
         "(goal ≤ 15 %)"),
        ("encoding of kept frames", enc_kept,
         f"PNG of {n_enc('kept')} images, {1e3 * enc('kept', 'image') / max(1, n_enc('kept')):.0f}"
         " ms each; other fields zlib"),
        ("size sample of forgotten frames", enc_sample,
         f"PNG of {n_enc('sample')} images, every {SAMPLE_EVERY}th offered"),
        ("SQLite writes", sqlite_s, "consolidation thread less its own encoding"),
        ("free memory back to the system", spent["release"],
         f"malloc_trim, {calls['release']} calls"),
    ]
    other = cpu - sum(r[1] for r in rows)
    rows.append(("other", other, "the recorder loop's rest, GC, the benchmark's threads"))
    print("  by stage:")
    for label, seconds, detail in rows:
        print(f"    {label:32s} {seconds * pct:5.1f} %  ({detail})")
    print(f"status line's counts on the final LTM ({rec.report.kept} kept): store.info() of every "
          f"entity {info_s * 1e3:.0f} ms, the entities' counters {counts_s * 1e3:.2f} ms")
    print(f"publication → commit latency: p50 {latency.percentile(50):.1f} ms, "
          f"p95 {latency.percentile(95):.1f} ms")

    # --- RSS over the run ------------------------------------------------------------------
    print(f"RSS (MiB) every {args.rss_every:g} s: "
          + " ".join(f"{r:.0f}" for _, r in rss))
    print("snapshots queued for the consolidation thread at the same times: "
          + " ".join(str(n) for n in waiting))
    later = [(t, r) for t, r in rss if t >= 60.0]
    if len(later) >= 2:
        t_a, r_a = later[0]
        t_b, r_b = later[-1]
        slope = np.polyfit([t for t, _ in later], [r for _, r in later], 1)[0]
        print(f"RSS after the first minute: {r_a:.0f} MiB at {t_a:.0f} s → {r_b:.0f} MiB at "
              f"{t_b:.0f} s ({r_b - r_a:+.0f} MiB; fitted slope {slope * 60:+.1f} MiB/min); "
              f"max {max(r for _, r in rss):.0f} MiB")
    if args.tracemalloc:
        print(f"traced Python heap: {traced[0] / 2**20:.0f} MiB now, peak "
              f"{traced[1] / 2**20:.0f} MiB")
        if snap1 is not None:
            print("grew most since a third of the run (tracemalloc):")
            for stat in snap2.compare_to(snap1, "traceback")[:8]:
                print(f"  {stat.size_diff / 2**20:+.1f} MiB, {stat.count_diff:+d} blocks")
                for line in stat.traceback.format()[-6:]:
                    print("     " + line)
            assert types1 is not None
            grown = (types2 - types1).most_common(8)
            print("object types that grew in number: "
                  + ", ".join(f"{name} +{n}" for name, n in grown))


if __name__ == "__main__":
    main()
