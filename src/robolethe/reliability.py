"""Crash-safety trials: kill a process (SIGKILL) while it consolidates or sleeps, then check.

What "acknowledged" means: a snapshot is acknowledged as stored once ``Memory.flush()`` (or
``close()``) has returned after its commit. By then its transaction is committed to the
SQLite write-ahead log, which a killed process cannot undo (``synchronous = NORMAL``; choose
``synchronous="FULL"`` to survive power cuts as well). A commit alone acknowledges nothing:
the snapshot may still be in working memory or on its way to disk.

A trial runs a worker process, kills it at a random moment and then checks that the LTM
opens, :func:`~robolethe.store.check.check_ltm` passes (integrity, counters, and the ledger
agreeing with the data, so that no entity is left half-forgotten by an offline step), and
every acknowledged snapshot is there.

Run ``python -m robolethe.reliability worker ...`` for the worker side; the trials are in
:func:`crash_trial`, the 50-kill stress in ``benchmarks/stress_crash.py``.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robolethe.memory import Memory
from robolethe.store.check import check_ltm
from robolethe.store.sqlite import SQLiteStore, open_ltm, remove_ltm

IMAGE = "Vision/ImageRGB/head_camera/rgb"
JOINTS = "RobotState/Proprioception/robot/joints"

SLEEP_POLICY = """
name = "crash-sleep"
[[rule]]
match = "*"
[rule.offline.decay]
a_min = 1.4
[[rule]]
match = "Vision"
[rule.offline.decay]
a_min = 1.4
[rule.offline.encoding]
encoder = "wae"
[rule.offline.latent]
a_min_latent = 0.0005
[[rule]]
match = "RobotState"
[rule.offline.decay]
a_min = 1.4
[rule.offline.latent]
a_min_latent = 0.001
"""


def _frame(i: int, rng: np.random.Generator) -> np.ndarray:
    img = np.full((48, 64, 3), (i * 3) % 256, np.uint8)
    img[:, (i % 64):] = rng.integers(0, 256, 3, dtype=np.uint8)
    return img


def consolidate_worker(ltm: Path, seed: int, n: int = 100_000, flush_every: int = 40) -> None:
    """Commit a stream and print ``ACK <t>`` after each flush: everything up to t is stored."""
    rng = np.random.default_rng(seed)
    with Memory(ltm, policy="none", capacity=10) as mem:
        for i in range(n):
            t = i * 10_000_000
            mem.commit(JOINTS, t, {"positions": rng.normal(size=7)})
            if i % 3 == 0:
                mem.commit(IMAGE, t, {"image": _frame(i, rng)})
            if i % flush_every == flush_every - 1:
                mem.flush()
                print(f"ACK {t}", flush=True)


def sleep_worker(ltm: Path, encoder: Path) -> None:
    from robolethe.policy import Policy
    from robolethe.sleep import sleep

    print("START", flush=True)
    sleep(ltm, Policy.from_toml(SLEEP_POLICY), encoder=encoder, progress=False)
    print("DONE", flush=True)


@dataclass
class TrialResult:
    mode: str
    killed_after_s: float
    acknowledged_ns: int | None
    finished: bool
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _worker_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "robolethe.reliability", "worker", *args]


def prepare_sleep_input(path: Path, encoder_path: Path, seconds: float = 20.0) -> None:
    """An LTM and a tiny encoder for sleep trials (deterministic)."""
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig

    rng = np.random.default_rng(0)
    with Memory(path, policy="none", ledger=False) as mem:
        for i in range(int(seconds * 100)):
            t = i * 10_000_000
            mem.commit(JOINTS, t, {"positions": np.sin(np.arange(7) + i / 50) + rng.normal(0, 0.01, 7)})
            if i % 3 == 0:
                mem.commit(IMAGE, t, {"image": _frame(i // 20, rng)})
    TrainedEncoder.untrained(WAEConfig(image_size=32, latent_dim=8, base_channels=8)).save(encoder_path)


def crash_trial(mode: str, workdir: Path, rng: random.Random, max_delay_s: float = 3.0
                ) -> TrialResult:
    """One kill: start a worker, SIGKILL it after a random delay, check the LTM."""
    workdir.mkdir(parents=True, exist_ok=True)
    ltm = workdir / f"{mode}.ltm"
    remove_ltm(ltm)
    if mode == "consolidate":
        cmd = _worker_cmd("consolidate", str(ltm), str(rng.randrange(1 << 30)))
    elif mode == "sleep":
        source, encoder = workdir / "sleep-input.ltm", workdir / "sleep-encoder.model"
        if not source.exists() or not encoder.exists():
            prepare_sleep_input(source, encoder)
        with SQLiteStore(source) as store:
            store._conn().execute("PRAGMA wal_checkpoint(TRUNCATE)")
        ltm.write_bytes(source.read_bytes())
        cmd = _worker_cmd("sleep", str(ltm), str(encoder))
    else:
        raise ValueError(f"unknown mode {mode!r}")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    # Wait until the worker has really started (imports take a while), then a random delay.
    first = proc.stdout.readline()
    delay = rng.uniform(0.0, max_delay_s)
    start = time.monotonic()
    acked: int | None = int(first.split()[1]) if first.startswith("ACK") else None
    os.set_blocking(proc.stdout.fileno(), False)
    finished = False
    while time.monotonic() - start < delay:
        if proc.poll() is not None:
            finished = True
            break
        time.sleep(0.005)
    if not finished:
        proc.send_signal(signal.SIGKILL)
    proc.wait()
    rest = proc.stdout.read() or ""
    for line in rest.splitlines():
        if line.startswith("ACK"):
            acked = int(line.split()[1])
        finished |= line.startswith("DONE")
    result = TrialResult(mode, delay, acked, finished)
    if finished and proc.returncode not in (0, -signal.SIGKILL):
        result.problems.append(f"worker failed: {proc.stderr.read() if proc.stderr else ''}")
    try:
        report = check_ltm(ltm, deep=True)
        result.problems += report.problems
        if mode == "consolidate" and acked is not None:
            with open_ltm(ltm) as store:
                times = set(store.times(JOINTS).tolist())
                expected = set(range(0, acked + 1, 10_000_000))
                missing = expected - times
                if missing:
                    result.problems.append(f"{len(missing)} acknowledged joint snapshots lost "
                                           f"(e.g. t={min(missing)})")
                img_times = set(store.times(IMAGE).tolist()) if store.has_entity(IMAGE) else set()
                img_missing = {t for t in range(0, acked + 1, 30_000_000)} - img_times
                if img_missing:
                    result.problems.append(f"{len(img_missing)} acknowledged images lost")
    except Exception as err:  # noqa: BLE001 - any failure to open is the finding
        result.problems.append(f"cannot check the LTM after the kill: {err!r}")
    return result


def main(argv: list[str]) -> None:
    if len(argv) >= 2 and argv[0] == "worker":
        if argv[1] == "consolidate":
            print("READY", flush=True)
            consolidate_worker(Path(argv[2]), int(argv[3]))
            return
        if argv[1] == "sleep":
            sleep_worker(Path(argv[2]), Path(argv[3]))
            return
    sys.exit("usage: python -m robolethe.reliability worker consolidate LTM SEED | "
             "worker sleep LTM ENCODER")


if __name__ == "__main__":
    main(sys.argv[1:])
