"""A 512 s episode opens in the viewer in under a second (issue 16).

Builds (once, in ``data/bench-viewer/``) a memory of the size of a 512 s simulated episode:
the generated stream (``robolethe.testing.synthetic``: a 30 Hz camera at 160×120, joints at
100 Hz) plus a 100 Hz robot pose, 117,760 snapshots offered through policy ``table1-6``
(frequency + MSE, so the ledger holds kept and forgotten rows for every one of them). Or
pass an LTM / episode folder: ``python benchmarks/bench_viewer.py data/t512``.

Measured, with the real server (uvicorn on a loopback port, httpx as the browser):

* **open**: ``robolethe view``'s work before it prints the URL (open read-only, index the
  stored times and the whole ledger);
* **first page**: everything the page fetches before it is complete: ``/``, its script and
  style sheet, ``/api/summary``, the whole-memory ``/api/timeline`` (600 bins), the strip
  around the cursor (``/api/frames``) and its 12 thumbnails, made on the server for the
  first time (cold), then the same again (warm: thumbnails from the cache) and a zoom (a new
  timeline window).

Prints each time and the ratio of the first page to the 1 s target.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
POSE_ID = "RobotState/Localization/tiago/global_pose"


def build(path: Path, duration_s: float) -> None:
    from robolethe import Memory
    from robolethe.testing.synthetic import StreamConfig, generate

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    for p in (tmp, Path(str(tmp) + "-wal"), Path(str(tmp) + "-shm")):
        p.unlink(missing_ok=True)
    cfg = StreamConfig(duration_s=duration_s, width=160, height=120, seed=7)
    step = 10_000_000  # pose at 100 Hz, like the joints
    next_pose = 0
    with Memory(tmp, policy="table1-6") as mem:
        for eid, t, fields in generate(cfg):
            while next_pose <= t:
                s = next_pose / 1e9
                mem.commit(POSE_ID, next_pose, {"pose": np.array(
                    [2 * np.cos(s / 20), 1.5 * np.sin(s / 20), s / 20])})
                next_pose += step
            mem.commit(eid, t, fields)
    os.replace(tmp, path)


def command_to_page(memory: Path, client: object, first_page: object) -> float:
    """Seconds from starting ``robolethe view MEMORY`` in a new process until the first page is
    complete (median of three starts), as a user sees it. The sources are byte-compiled first
    (an installed package is; an editable one under ``PYTHONDONTWRITEBYTECODE`` would compile
    them on every start)."""
    import re
    import subprocess

    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(ROOT / "src")
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "src")], env=env,
                   check=True, stdout=subprocess.DEVNULL)
    times = []
    for _ in range(3):
        start = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "robolethe.cli", "view", str(memory),
                                 "--port", "0"], stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, env=env)
        try:
            assert proc.stdout is not None
            url = None
            for line in proc.stdout:
                found = re.search(r"http://\S+/", line)
                if found:
                    url = found.group(0)
                    break
            if url is None:
                raise SystemExit(f"robolethe view printed no URL (exit {proc.wait()})")
            first_page(client, url)  # type: ignore[operator]
            times.append(time.perf_counter() - start)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("memory", nargs="?", help="an LTM or episode folder (default: build one)")
    ap.add_argument("--duration", type=float, default=512.0, help="seconds, when building")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "src"))
    import httpx
    import uvicorn

    from robolethe.viewer.server import ViewerOptions

    if args.memory:
        memory = Path(args.memory)
    else:
        memory = ROOT / "data" / "bench-viewer" / f"synthetic-{args.duration:g}s.ltm"
        if not memory.exists():
            t0 = time.perf_counter()
            print(f"building {memory} ({args.duration:g} s of stream)...", flush=True)
            build(memory, args.duration)
            print(f"  built in {time.perf_counter() - t0:.1f} s", flush=True)

    t0 = time.perf_counter()
    prepared = ViewerOptions(memory=memory, port=0, quiet=True).prepare()
    open_s = time.perf_counter() - t0
    summary = prepared.app.state.viewer.index.summary()
    n = sum(e["stored"] + e["forgotten"] for e in summary["entities"])
    stored = sum(e["stored"] for e in summary["entities"])
    server = uvicorn.Server(uvicorn.Config(prepared.app, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [prepared.sock]},
                              daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.01)
    url = prepared.url

    def first_page(client: httpx.Client, base: str | None = None) -> dict[str, float]:
        times: dict[str, float] = {}
        root = base or url

        def get(name: str, path: str, **params: object) -> httpx.Response:
            t = time.perf_counter()
            r = client.get(root + path, params=params)
            r.raise_for_status()
            times[name] = times.get(name, 0.0) + time.perf_counter() - t
            return r

        start = time.perf_counter()
        get("page+assets", "")
        get("page+assets", "static/app.js")
        get("page+assets", "static/style.css")
        s = get("summary", "api/summary").json()
        get("timeline", "api/timeline", start=s["start_ns"], end=s["end_ns"], bins=600)
        cam = max((e for e in s["entities"] if e["image_field"]), key=lambda e: e["stored"])
        frames = get("frames", "api/frames", entity=cam["id"], t=s["end_ns"], n=12).json()
        for f in frames["frames"]:
            get("thumbnails", "api/image", entity=cam["id"], t=f["t"], size="thumb")
        times["total"] = time.perf_counter() - start
        return times

    with httpx.Client(timeout=60) as client:
        command = command_to_page(memory, client, first_page)
        cold = first_page(client)
        warm = [first_page(client) for _ in range(5)]
        s = client.get(url + "api/summary").json()
        mid = (s["start_ns"] + s["end_ns"]) // 2
        zoom = []
        for k in range(5):
            t = time.perf_counter()
            client.get(url + "api/timeline", params={"start": mid - 10**9 * (k + 1),
                                                     "end": mid + 10**9 * (k + 1),
                                                     "bins": 600}).raise_for_status()
            zoom.append(time.perf_counter() - t)
    server.should_exit = True
    thread.join(timeout=10)
    prepared.reader.close()

    load = os.getloadavg()[0]
    print(f"memory: {memory} ({n} snapshots offered, {stored} stored, "
          f"{len(summary['entities'])} entities)")
    print(f"machine: {os.cpu_count()} cores, load average {load:.2f} (shared)")
    print(f"open (before the URL is printed): {open_s:.3f} s")
    print("first page, cold (thumbnails made now): " + ", ".join(
        f"{k} {v * 1000:.0f} ms" for k, v in cold.items()))
    warm_total = statistics.median(w["total"] for w in warm)
    print(f"first page, warm (median of 5): {warm_total * 1000:.0f} ms")
    print(f"zoomed timeline (median of 5): {statistics.median(zoom) * 1000:.1f} ms")
    print(f"`robolethe view` command to the first page complete (a new process, "
          f"bytecode compiled, thumbnails made now; median of 3): {command:.3f} s")
    print(f"ratio first page (cold) / 1 s target: {cold['total']:.2f}")
    print(f"ratio command to first page / 1 s target: {command:.2f}")
    print(f"ratio open + first page (cold) / 1 s target: {open_s + cold['total']:.2f}")


if __name__ == "__main__":
    main()
