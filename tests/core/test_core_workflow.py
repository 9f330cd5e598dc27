"""The core install (``pip install robolethe``, no extras) does a robot's whole memory workflow.

``make core-check`` (``.ci/core_wheel.sh``) builds the wheel, installs it into a fresh virtual
environment without extras and runs this file there with ``ROBOLETHE_CORE_ONLY=1``: then the
extras' packages must be absent and the commands that need them must say which extra to
install. In the developers' environment (``make test``) the workflow tests run as well, against
the source tree, and the absence checks are skipped (tests/test_extras.py covers the
missing-extra errors there with an import blocker).

Only core APIs are used here: a ``Memory`` through a budget policy, ``sleep`` with decay and a
budget (no encoder), queries, the ledger, a small ROS 2 bag ingested and exported, and
``robolethe check``.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import warnings
from pathlib import Path

import numpy as np
import pytest

import robolethe
from robolethe import Memory, Policy, Timeline, open_ltm

CORE_ONLY = os.environ.get("ROBOLETHE_CORE_ONLY") == "1"
core_only = pytest.mark.skipif(not CORE_ONLY, reason="only in the core-wheel job "
                               "(ROBOLETHE_CORE_ONLY=1, make core-check)")

CAM = "Vision/ImageRGB/head_camera/rgb"
POSE = "RobotState/Localization/robot/global_pose"
T0 = 1_765_000_000_000_000_000
MS = 1_000_000

#: A budget policy whose sleep decays and then evicts, with no encoding step.
POLICY = """
name = "core-budget"
description = "core workflow: online novelty under a budget, offline decay and eviction"
[budget]
bytes = "20%"

[[rule]]
match = "Vision"
[rule.budget]
bytes = "20%"
fill = 2
[rule.online.similarity]
d_min = "auto"
distance = "mse"
n = 2
fields = ["image"]
[rule.offline.decay]
mode = "normalized"
function = "exponential"
a_min = 1.679

[[rule]]
match = "RobotState"
[rule.budget]
bytes = "20%"
fill = 2
[rule.online.similarity]
d_min = "auto"
distance = "mse"
n = 2
"""


def _robolethe_cmd() -> list[str]:
    """The ``robolethe`` console script of the Python running the tests (the core venv's)."""
    script = Path(sysconfig.get_path("scripts")) / "robolethe"
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from robolethe.cli import main; main()"]


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*_robolethe_cmd(), *args], capture_output=True, text=True,
                          timeout=300, stdin=subprocess.DEVNULL)


def _frame(i: int) -> np.ndarray:
    """A 32×24 colour frame: a few still phases, with a moving bar in between."""
    rng = np.random.default_rng(i // 10)
    img = np.full((24, 32, 3), (i // 10) * 40 % 256, np.uint8)
    img[:, (i * 3) % 32] = rng.integers(0, 256, 3, dtype=np.uint8)
    return img


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("policy") / "core-budget.toml"
    path.write_text(POLICY)
    return path


@pytest.fixture(scope="module")
def memory_ltm(tmp_path_factory: pytest.TempPathFactory, policy_file: Path) -> Path:
    """60 frames and 200 poses committed through the budget policy."""
    path = tmp_path_factory.mktemp("mem") / "robot.ltm"
    with Memory(path, policy=Policy.load(policy_file), capacity=20) as mem:
        for i in range(200):
            t = T0 + i * 10 * MS
            if i % 3 == 0:
                mem.commit(CAM, t, {"image": _frame(i // 3)})
            step = i // 25
            mem.commit(POSE, t, {"pose": np.array([0.1 * step, -0.05 * step, 0.2 * step])})
        assert isinstance(mem, Timeline)
        assert mem.latest(POSE) is not None
    return path


def test_the_package_is_the_installed_one() -> None:
    if CORE_ONLY:  # the wheel in site-packages, not the source tree
        assert "site-packages" in Path(robolethe.__file__).parts, robolethe.__file__
    assert robolethe.__version__[0].isdigit()


def test_commit_sleep_query_ledger(memory_ltm: Path, policy_file: Path,
                                   tmp_path: Path) -> None:
    from robolethe.offline.sleep import sleep

    ltm = tmp_path / "robot.ltm"
    shutil.copy(memory_ltm, ltm)
    with open_ltm(ltm) as reader:
        before = {str(e): reader.count(e) for e in reader.entities()}
    assert set(before) == {CAM, POSE}
    assert 0 < before[CAM] < 60  # the online filters forgot some frames already
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a budget share of a small stream may not be met
        report = sleep(ltm, Policy.load(policy_file), progress=False)
    assert report.encoder_hash is None  # no encoder involved
    assert "decay" in report.seconds or any(e.forgotten for e in report.entities)
    with open_ltm(ltm) as reader:
        after = {str(e): reader.count(e) for e in reader.entities()}
        assert all(after[e] <= before[e] for e in before)
        assert sum(after.values()) < sum(before.values())
        # queries: WM-free reader, one Timeline interface
        assert isinstance(reader, Timeline)
        newest = reader.latest(POSE)
        assert newest is not None and T0 < newest.time_ns <= T0 + 199 * 10 * MS
        snap = reader.at_or_before(CAM, T0 + 100 * 10 * MS)
        assert snap is not None and snap.fields["image"].shape == (24, 32, 3)
        assert snap.fidelity("image") == "raw"
        times = [s.time_ns for s in reader.range(POSE, T0, T0 + 50 * 10 * MS,
                                                 with_data=False)]
        assert times == sorted(times) and times
        # the ledger says why each forgotten snapshot is gone
        rows = reader.ledger(POSE)
        assert any(not r.kept for r in rows)
        mechanisms = {r.mechanism for r in reader.ledger() if not r.kept}
        assert mechanisms & {"decay", "budget"}, mechanisms

    result = run_cli("ledger", str(ltm), "--forgotten", "--limit", "5")
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip()
    result = run_cli("query", str(ltm), POSE, "--before", "+1s", "--no-data")
    assert result.returncode == 0, result.stderr
    result = run_cli("check", str(ltm))
    assert result.returncode == 0, result.stdout + result.stderr


def test_small_bag_ingest_export_check(tmp_path: Path) -> None:
    from robolethe.io import BagReader, BagWriter, export, ingest
    from robolethe.io import convert as C
    from robolethe.io import types as T

    bag = tmp_path / "small.mcap"
    with BagWriter(bag) as writer:
        cam = writer.add_topic("/camera/image_raw", T.IMAGE)
        pose = writer.add_topic("/robot/pose", T.POSE_STAMPED)
        for i in range(30):
            t = T0 + i * 33 * MS
            writer.write_msg(cam, t, C.image_msg(writer.typestore, t, "camera", _frame(i)))
            fields = {"pose": np.array([0.01 * i, 0.0, 0.0])}
            writer.write_msg(pose, t, C.pose_stamped_msg(writer.typestore, t, "map", fields))

    ltm = tmp_path / "small.ltm"
    report = ingest([bag], ltm, policy="table1-2")
    assert sum(report.offered.values()) == 60
    assert 0 < sum(report.kept.values()) <= 60

    out = tmp_path / "kept.mcap"
    exported = export(ltm, out)
    assert out.is_file() and exported.topics
    with BagReader(out) as reader:
        assert reader.message_count >= sum(report.kept.values())

    back = tmp_path / "back.ltm"
    result = run_cli("ingest", str(out), "-o", str(back))
    assert result.returncode == 0, result.stderr
    for path in (ltm, back):
        result = run_cli("check", str(path))
        assert result.returncode == 0, result.stdout + result.stderr
    result = run_cli("info", str(back), "--json")
    assert result.returncode == 0, result.stderr


def test_help_and_version() -> None:
    result = run_cli("--help")
    assert result.returncode == 0, result.stderr
    assert "train-encoder" in result.stdout and "sleep" in result.stdout
    result = run_cli("--version")
    assert result.returncode == 0 and robolethe.__version__ in result.stdout


# --- only in the core install -----------------------------------------------------------


@core_only
def test_the_c_extension_is_there_or_the_pure_path_runs() -> None:
    """``ROBOLETHE_EXPECT_KERNELS``: 1 where the wheel was built with a compiler, 0 for the
    run with the extension removed (the commit and sleep tests above ran that way too)."""
    from robolethe.filters import distance

    expected = os.environ.get("ROBOLETHE_EXPECT_KERNELS")
    if expected not in ("0", "1"):
        pytest.skip("ROBOLETHE_EXPECT_KERNELS is not set")
    assert (distance.STATE_KERNELS is not None) == (expected == "1")


@core_only
@pytest.mark.parametrize("module", ["torch", "pybullet", "grpc", "google.protobuf",
                                    "example_robot_data", "matplotlib", "starlette",
                                    "uvicorn", "lance", "ray", "boto3", "imagecodecs",
                                    "cyclonedds"])
def test_extras_are_not_installed(module: str) -> None:
    top = module.split(".")[0]
    assert importlib.util.find_spec(top) is None or (
        top == "google" and importlib.util.find_spec("google.protobuf") is None), module


@core_only
@pytest.mark.parametrize(("args", "extra"), [
    (["train-encoder", "{ltm}", "-o", "{tmp}/wae.model"], "encoder"),
    (["simulate", "--duration", "1", "--seed", "1", "--objects", "2", "-o", "{tmp}/ep"],
     "sim"),
    (["serve", "--memory", "m", "--ltm", "{ltm}"], "server"),
    (["view", "{ltm}"], "viewer"),
    (["names"], "server"),
    (["sweep", "{ltm}", "--param", "similarity.d_min=5,10", "-o", "{tmp}/sweep"], "plots"),
    (["fleet", "robots", "file://{tmp}/fleet"], "fleet"),
    (["publish", "{ltm}", "--store", "{tmp}/fleet", "--robot", "r1"], "fleet"),
])
def test_a_command_names_its_missing_extra(args: list[str], extra: str, memory_ltm: Path,
                                           tmp_path: Path) -> None:
    filled = [a.format(ltm=memory_ltm, tmp=tmp_path) for a in args]
    result = run_cli(*filled)
    assert result.returncode == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0] == (f"error: robolethe {args[0]} needs the '{extra}' extra: "
                        f"pip install 'robolethe[{extra}]'"), lines[0]
    assert not any(tmp_path.iterdir()), list(tmp_path.iterdir())  # nothing written


@core_only
def test_an_encoder_policy_needs_the_encoder_extra_to_sleep(memory_ltm: Path,
                                                            tmp_path: Path) -> None:
    ltm = tmp_path / "m.ltm"
    shutil.copy(memory_ltm, ltm)
    result = run_cli("sleep", str(ltm), "--policy", "table1-16")
    assert result.returncode == 2, (result.stdout, result.stderr)
    assert "'encoder' extra: pip install 'robolethe[encoder]'" in result.stderr, result.stderr
    result = run_cli("check", str(ltm))
    assert result.returncode == 0, result.stdout + result.stderr
