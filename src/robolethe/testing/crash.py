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

Run ``python -m robolethe.testing.crash worker ...`` for the worker side; the trials are in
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

from robolethe.memory import Memory
from robolethe.store import copy_ltm, open_ltm, remove_ltm
from robolethe.store.check import check_ltm
from robolethe.testing.synthetic import IMAGE_ID, JOINTS_ID, StreamConfig, generate, stream_times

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


def consolidation_stream(seed: int) -> StreamConfig:
    """What a consolidation worker commits: small frames and joints, longer than any trial."""
    return StreamConfig(duration_s=1000.0, width=64, height=48, camera_hz=100 / 3, seed=seed)


def consolidate_worker(ltm: Path, seed: int, flush_every: int = 40) -> None:
    """Commit a stream and print ``ACK <t>`` after each flush: everything up to t is stored.

    Flushes after every ``flush_every`` joint states; frames come before the joint state
    at the same time, so every frame up to t is flushed too.
    """
    joints = 0
    with Memory(ltm, policy="none", capacity=10) as mem:
        for eid, t, fields in generate(consolidation_stream(seed)):
            mem.commit(eid, t, fields)
            if eid == JOINTS_ID:
                joints += 1
                if joints % flush_every == 0:
                    mem.flush()
                    print(f"ACK {t}", flush=True)


def sleep_worker(ltm: Path, encoder: Path) -> None:
    """Sleep ``ltm`` with :data:`SLEEP_POLICY`, printing ``START`` and ``DONE``."""
    from robolethe.offline.sleep import sleep
    from robolethe.policy import Policy

    print("START", flush=True)
    sleep(ltm, Policy.from_toml(SLEEP_POLICY), encoder=encoder, progress=False)
    print("DONE", flush=True)


@dataclass
class TrialResult:
    """How one kill went: when, what was acknowledged, what the check found."""

    mode: str
    killed_after_s: float
    acknowledged_ns: int | None
    finished: bool
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _worker_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "robolethe.testing.crash", "worker", *args]


def prepare_sleep_input(path: Path, encoder_path: Path, seconds: float = 20.0) -> None:
    """An LTM and a tiny encoder for sleep trials (deterministic)."""
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig

    with Memory(path, policy="none", ledger=False) as mem:
        for eid, t, fields in generate(StreamConfig(duration_s=seconds, width=64, height=48)):
            mem.commit(eid, t, fields)
    config = WAEConfig(image_size=32, latent_dim=8, base_channels=8)
    TrainedEncoder.untrained(config).save(encoder_path)


def crash_trial(mode: str, workdir: Path, rng: random.Random, max_delay_s: float = 3.0
                ) -> TrialResult:
    """One kill: start a worker, SIGKILL it after a random delay, check the LTM."""
    workdir.mkdir(parents=True, exist_ok=True)
    ltm = workdir / f"{mode}.ltm"
    remove_ltm(ltm)
    seed = rng.randrange(1 << 30)
    if mode == "consolidate":
        cmd = _worker_cmd("consolidate", str(ltm), str(seed))
    elif mode == "sleep":
        source, encoder = workdir / "sleep-input.ltm", workdir / "sleep-encoder.model"
        if not source.exists() or not encoder.exists():
            prepare_sleep_input(source, encoder)
        copy_ltm(source, ltm)
        cmd = _worker_cmd("sleep", str(ltm), str(encoder))
    else:
        raise ValueError(f"unknown mode {mode!r}")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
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
            result.problems += _lost(ltm, consolidation_stream(seed), acked)
    except Exception as err:  # noqa: BLE001 - any failure to open is the finding
        result.problems.append(f"cannot check the LTM after the kill: {err!r}")
    return result


def _lost(ltm: Path, stream: StreamConfig, acked_ns: int) -> list[str]:
    """Acknowledged snapshots of ``stream`` (time at most ``acked_ns``) missing from ``ltm``."""
    problems: list[str] = []
    with open_ltm(ltm) as store:
        for eid, times in zip((IMAGE_ID, JOINTS_ID), stream_times(stream), strict=True):
            stored = set(store.times(eid).tolist()) if store.has_entity(eid) else set()
            missing = set(times[times <= acked_ns].tolist()) - stored
            if missing:
                problems.append(f"{len(missing)} acknowledged snapshots of {eid} lost "
                                f"(e.g. t={min(missing)})")
    return problems


def main(argv: list[str]) -> None:
    """The worker side: ``worker consolidate LTM SEED`` or ``worker sleep LTM ENCODER``."""
    if len(argv) >= 2 and argv[0] == "worker":
        if argv[1] == "consolidate":
            print("READY", flush=True)
            consolidate_worker(Path(argv[2]), int(argv[3]))
            return
        if argv[1] == "sleep":
            sleep_worker(Path(argv[2]), Path(argv[3]))
            return
    sys.exit("usage: python -m robolethe.testing.crash worker consolidate LTM SEED | "
             "worker sleep LTM ENCODER")


if __name__ == "__main__":
    main(sys.argv[1:])
