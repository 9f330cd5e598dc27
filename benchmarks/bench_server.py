"""Server benchmark: commits per second and query latency over loopback against in-process.

Run: ``.venv/bin/python benchmarks/bench_server.py`` (or ``benchmarks/run.py server``).

A memory server (policy ``none``) runs in its own process, as in use; the client commits
small joint vectors (7 float64 + an int) and 320×240 RGB frames, then queries ``latest`` and
``at_or_before`` with data. The same is done on an in-process :class:`Memory` in the same
run, and every line prints the ratio, so a noisy shared machine shifts both sides alike.
Commit rates are what a producer sees (``commit()`` returning; consolidation to disk runs in
the background on both sides); latencies are medians.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from robolethe import Memory  # noqa: E402
from robolethe.server import connect  # noqa: E402
from robolethe.server.auth import new_token  # noqa: E402

JOINTS = "RobotState/Proprioception/robot/joints"
IMG = "Vision/ImageRGB/head/rgb"
N_JOINTS = 2000
N_IMAGES = 200
N_QUERIES = 300
MS = 1_000_000


def _frames(n: int) -> list[np.ndarray]:
    """Smooth frames with a moving square: compress like camera images, not like noise."""
    y, x = np.mgrid[0:240, 0:320]
    base = np.stack([x * 255 // 320, y * 255 // 240, (x + y) * 255 // 560], -1).astype(np.uint8)
    out = []
    for i in range(n):
        f = base.copy()
        c = (i * 3) % 280
        f[100:140, c:c + 40] = 255
        out.append(f)
    return out


def _commits_per_second(mem: Any, entity: str, payloads: list[dict[str, Any]],
                        step_ns: int) -> float:
    start = time.perf_counter()
    for i, fields in enumerate(payloads):
        mem.commit(entity, (i + 1) * step_ns, fields)
    return len(payloads) / (time.perf_counter() - start)


def _median_latency(query: Callable[[int], Any], times: list[int]) -> float:
    samples = []
    for t in times:
        start = time.perf_counter()
        query(t)
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def _measure(mem: Any) -> dict[str, float]:
    rng = np.random.default_rng(0)
    joints = [{"q": rng.standard_normal(7), "seq": i} for i in range(N_JOINTS)]
    frames = [{"image": f} for f in _frames(N_IMAGES)]
    out = {
        "commit joints /s": _commits_per_second(mem, JOINTS, joints, 10 * MS),
        "commit 320x240 images /s": _commits_per_second(mem, IMG, frames, 33 * MS),
    }
    mem.flush()  # queries below read the LTM, as a search through the past would
    jt = [int(t) for t in rng.integers(10 * MS, N_JOINTS * 10 * MS, N_QUERIES)]
    it = [int(t) for t in rng.integers(33 * MS, N_IMAGES * 33 * MS, N_QUERIES // 3)]
    out["latest joints (µs)"] = _median_latency(lambda t: mem.latest(JOINTS), jt) * 1e6
    out["at_or_before joints (µs)"] = _median_latency(
        lambda t: mem.at_or_before(JOINTS, t), jt) * 1e6
    out["at_or_before image (µs)"] = _median_latency(lambda t: mem.at_or_before(IMG, t),
                                                     it) * 1e6
    out["range 100 joints, no data (µs)"] = _median_latency(
        lambda t: mem.range(JOINTS, t, t + 100 * 10 * MS, with_data=False), jt[:50]) * 1e6
    return out


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        with Memory(tmp_path / "local.ltm", policy="none") as local:
            in_process = _measure(local)
        token = new_token()
        env = {**os.environ, "ROBOLETHE_TOKEN": token}
        server = subprocess.Popen(
            [sys.executable, "-m", "robolethe.server", "serve", "--memory", "Bench", "--ltm",
             str(tmp_path / "served.ltm"), "--registry", str(tmp_path / "registry")],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            with connect("Bench", registry=tmp_path / "registry", token=token,
                         wait=60) as remote:
                loopback = _measure(remote)
                # The floor of any call: one round trip of a near-empty gRPC request.
                floor = _median_latency(lambda t: remote.info(), list(range(N_QUERIES))) * 1e6
        finally:
            server.terminate()
            server.wait(60)
    load = os.getloadavg()[0]
    print(f"memory server over loopback vs in-process (policy none; {os.cpu_count()} CPUs, "
          f"load {load:.1f}; server in its own process)")
    print(f"{'':34} {'in-process':>12} {'loopback':>12} {'ratio':>9}")
    for key, local_value in in_process.items():
        remote_value = loopback[key]
        # Ratio: how many times slower the network path is (higher = worse), for both kinds.
        ratio = local_value / remote_value if key.endswith("/s") else remote_value / local_value
        print(f"{key:34} {local_value:12.1f} {remote_value:12.1f} {ratio:8.1f}×")
    print(f"{'empty call, gRPC round trip (µs)':34} {'-':>12} {floor:12.1f}")
    print("ratio = loopback cost / in-process cost (commits: rate in-process / rate loopback);")
    print(f"a joint commit over loopback costs {1e6 / loopback['commit joints /s'] / floor:.1f}× "
          "the empty round trip")


if __name__ == "__main__":
    main()
