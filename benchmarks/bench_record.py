"""Live recording over DDS on this machine: a "robot" process publishes 1280×720 rgb8 and
640×480 rgb8 frames at 30 Hz each, joint states at 100 Hz and TF at 30 Hz (ROS 2 names,
types and QoS, loopback only); the recorder (this process) records them through a policy.

    python benchmarks/bench_record.py [--seconds 60] [--policy budget-1pct] [--best-effort]

Prints messages sent, received and lost per topic; the recorder's CPU share (process CPU
seconds over wall seconds, of one core: DDS's receive threads, conversion, the online
filters and the PNG encoding of kept frames); how much of it PNG encoding of the kept frames
takes, measured apart on the same frames; the latency from publication (the source
timestamp) to the commit into working memory (p50, p95); and the recorder's RSS at the
start and end of the run. One run, ratios measured in it.
"""

from __future__ import annotations

import argparse
import os
import random
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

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


def rss_mib() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    from robolethe.ros import dds
    from robolethe.ros.recorder import Recorder

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--policy", default="budget-1pct")
    ap.add_argument("--best-effort", action="store_true")
    ap.add_argument("--default-buffers", action="store_true",
                    help="Cyclone DDS's own socket buffers and message size (without the "
                         "large-data tuning of dds.loopback_config)")
    args = ap.parse_args()

    config = dds.loopback_config()
    if args.default_buffers:
        config = (config.replace("<MaxMessageSize>65500B</MaxMessageSize>", "")
                  .split("<Internal>")[0] + "</Domain></CycloneDDS>")
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(100, 200)),
               CYCLONEDDS_URI=config)
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "CYCLONEDDS_URI")})
    latencies: list[int] = []

    class Timed(Recorder):
        def _commit(self, samples, conn, stream):  # type: ignore[no-untyped-def]
            now = time.time_ns()
            latencies.extend(now - ts for _, ts in samples)
            return super()._commit(samples, conn, stream)

    with tempfile.TemporaryDirectory(prefix="robolethe-bench-record-") as tmp:
        pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(args.seconds),
                                "best-effort" if args.best_effort else "reliable"],
                               stdout=subprocess.PIPE, text=True, env=env)
        assert pub.stdout is not None and pub.stdout.readline().strip() == "ready"
        rec = Timed(Path(tmp) / "bench.ltm", args.policy, reliable=not args.best_effort,
                    discover_s=2.0, depth=60)
        rec.open()
        rss0 = rss_mib()
        stop = threading.Event()
        cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        wall0 = time.monotonic()
        worker = threading.Thread(target=rec.run, args=(stop,), daemon=True)
        worker.start()
        sent_line = pub.stdout.readline().strip()
        time.sleep(2.0)
        stop.set()
        worker.join()
        wall = time.monotonic() - wall0
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        rss1 = rss_mib()
        rec.close()
        pub.wait()
        cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
        sent = dict(item.split("=") for item in sent_line.split())
        print(f"{args.seconds:.0f} s of data, policy {args.policy}, "
              f"{'best effort' if args.best_effort else 'reliable'}")
        for topic in sorted(sent):
            got = rec.report.received.get(topic, 0)
            print(f"  {topic}: sent {sent[topic]}, received {got}, "
                  f"lost {int(sent[topic]) - got} (DDS says {rec.report.lost.get(topic, 0)}; "
                  f"reader history full {rec.report.overflows.get(topic, 0)}×)")
        print(f"  kept {rec.report.kept} of {rec.report.offered} snapshots")
        print(f"recorder CPU: {cpu:.1f} s over {wall:.1f} s = {100 * cpu / wall:.0f} % of one "
              "core")
        lat = np.array(latencies) / 1e6
        print(f"publication → commit latency: p50 {np.percentile(lat, 50):.1f} ms, "
              f"p95 {np.percentile(lat, 95):.1f} ms")
        print(f"RSS: {rss0:.0f} MiB after opening, {rss1:.0f} MiB at the end")
        # what encoding a kept 720p frame as PNG costs, apart
        import cv2

        frame = np.random.default_rng(0).integers(0, 255, (720, 1280, 3), dtype=np.uint8)
        t = time.process_time()
        for _ in range(5):
            cv2.imencode(".png", frame)
        png_ms = (time.process_time() - t) / 5 * 1e3
        kept_frames = sum(st.snapshots for topic, st in rec.report.topics.items()
                          if "image" in topic)
        print(f"PNG encoding of one 1280×720 frame: {png_ms:.0f} ms CPU; the run offered "
              f"{kept_frames} frames to the filters")


if __name__ == "__main__":
    main()
