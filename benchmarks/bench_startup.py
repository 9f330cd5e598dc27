"""Startup benchmark: how long the light commands take, against a bare ``python -c pass``.

Run: ``.venv/bin/python benchmarks/bench_startup.py [--repeats N]`` (or ``make bench
BENCH=startup``). Times ``robolethe --help``, ``robolethe info LTM`` (on a small LTM made here
with the public API) and ``robolethe policy list``, each as a fresh process, in interleaved
rounds with ``python -c pass``, so a noisy shared machine slows all of them alike. Prints the
median wall time of each, its ratio to the bare interpreter, and whether it meets the target
of at most 0.3 s. Then the packages that ``robolethe --help`` spends its import time on.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from robolethe import Memory  # noqa: E402
from robolethe.machine import describe  # noqa: E402

TARGET_S = 0.3


def robolethe_command() -> list[str]:
    """The installed ``robolethe`` script beside this interpreter, else ``python -m``."""
    script = Path(sys.executable).with_name("robolethe")
    return [str(script)] if script.exists() else [sys.executable, "-m", "robolethe.cli"]


def make_ltm(folder: Path) -> Path:
    """A small LTM: a second of 30 Hz camera frames and 100 Hz joints through a preset."""
    path = folder / "small.ltm"
    rng = np.random.default_rng(0)
    with Memory(path, policy="table1-1") as memory:
        for i in range(100):
            t = i * 10_000_000
            memory.commit("RobotState/Proprioception/robot/joints", t,
                          {"positions": rng.normal(size=7)})
            if i % 3 == 0:
                memory.commit("Vision/ImageRGB/head_camera/rgb", t,
                              {"image": rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)})
    return path


def wall_s(cmd: list[str]) -> float:
    """Seconds from start to exit of one run of ``cmd`` (output discarded; must succeed)."""
    start = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=True)
    return time.perf_counter() - start


def import_ms(cmd: list[str]) -> dict[str, float]:
    """Cumulative import time (ms) of each top-level package ``cmd`` imports (-X importtime).

    A package's first line is its outermost import and includes everything beneath it.
    """
    env = dict(os.environ, PYTHONPROFILEIMPORTTIME="1")
    out = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         env=env, check=True)
    cumulative: dict[str, float] = {}
    for line in out.stderr.splitlines():
        fields = line.removeprefix("import time:").split("|")
        if len(fields) == 3 and fields[1].strip().isdigit():
            root = fields[2].strip().split(".")[0]
            cumulative[root] = max(cumulative.get(root, 0.0), int(fields[1]) / 1000)
    return cumulative


def import_leaders(cmd: list[str], bare: list[str], top: int = 6) -> list[tuple[str, float]]:
    """The non-standard-library packages ``cmd`` imports beyond a bare interpreter, slowest
    first."""
    before = import_ms(bare)
    extra = {name: ms for name, ms in import_ms(cmd).items()
             if ms >= 1 and name not in before and name not in sys.stdlib_module_names}
    return sorted(extra.items(), key=lambda kv: -kv[1])[:top]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=9, help="Runs of each command.")
    args = parser.parse_args(argv)
    robolethe = robolethe_command()
    with tempfile.TemporaryDirectory() as tmp:
        ltm = make_ltm(Path(tmp))
        commands = {
            "python -c pass": [sys.executable, "-c", "pass"],
            "robolethe --help": [*robolethe, "--help"],
            "robolethe info LTM": [*robolethe, "info", str(ltm)],
            "robolethe policy list": [*robolethe, "policy", "list"],
        }
        for cmd in commands.values():  # warm the file cache; not timed
            wall_s(cmd)
        times: dict[str, list[float]] = {name: [] for name in commands}
        for _ in range(args.repeats):
            for name, cmd in commands.items():
                times[name].append(wall_s(cmd))
        leaders = import_leaders([*robolethe, "--help"], commands["python -c pass"])

    print(f"startup of the light commands — {describe()}, load average "
          f"{os.getloadavg()[0]:.1f}; {' '.join(robolethe)}; median of {args.repeats} runs")
    base = statistics.median(times["python -c pass"])
    print(f"{'command':<24} {'median s':>9} {'min s':>7} {'× python':>9} {'≤ 0.3 s':>8}")
    for name, ts in times.items():
        median = statistics.median(ts)
        meets = "" if name == "python -c pass" else ("yes" if median <= TARGET_S else "NO")
        print(f"{name:<24} {median:>9.3f} {min(ts):>7.3f} {median / base:>9.1f} {meets:>8}")
    print("import time of `robolethe --help` by package (cumulative ms; robolethe includes "
          "what it imports): " + ", ".join(f"{name} {ms:.0f}" for name, ms in leaders))


if __name__ == "__main__":
    main()
