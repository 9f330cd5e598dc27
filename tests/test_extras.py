"""The extras (robolethe.extras): what pyproject.toml declares, and the one-line error of a
command or function whose extra is missing.

The developers' environment has every extra, so a missing one is simulated: a subprocess
whose import system refuses the extra's packages (a finder first on ``sys.meta_path`` that
raises ``ModuleNotFoundError`` for them, as Python does for a package that is not
installed). The core install itself is tested by ``make core-check`` (tests/core).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from robolethe import Memory, Policy, extras
from robolethe.extras import EXTRAS, MissingExtraError

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))

#: Top-level modules of each extra, as the blocker refuses them.
BLOCK = {
    "encoder": ["torch", "psutil"],
    "sim": ["pybullet", "matplotlib"],
    "server": ["grpc", "google", "psutil"],
    "viewer": ["starlette", "uvicorn"],
    "fleet": ["lance", "pyarrow", "ray", "boto3"],
    "plots": ["matplotlib"],
    "ros": ["cyclonedds"],
}
EVERY_EXTRA = sorted({m for mods in BLOCK.values() for m in mods} | {"imagecodecs"})

#: Run as ``python -c BOOT BLOCKED MODE ARGS...``: MODE ``cli`` runs the command line with
#: ARGS, ``py`` executes ARGS[0] as Python code.
BOOT = r"""
import sys, importlib.abc
blocked = set(filter(None, sys.argv[1].split(",")))
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in blocked:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Blocker())
mode, args = sys.argv[2], sys.argv[3:]
if mode == "cli":
    sys.argv = ["robolethe", *args]
    from robolethe.cli import main
    main()
else:
    exec(args[0])
"""

# Distribution names of the modules EXTRAS lists (the import name differs for some).
DIST = {"torch": "torch", "psutil": "psutil", "pybullet": "pybullet",
        "dist:example-robot-data": "example-robot-data", "matplotlib": "matplotlib",
        "grpc": "grpcio", "google.protobuf": "protobuf", "starlette": "starlette",
        "uvicorn": "uvicorn", "cyclonedds": "cyclonedds", "lance": "pylance",
        "pyarrow": "pyarrow", "ray": "ray", "boto3": "boto3"}


def _names(requirements: list[str]) -> set[str]:
    out = set()
    for req in requirements:
        name = req.split(";")[0].strip()
        for sep in "<>=![ ":
            name = name.split(sep)[0]
        out.add(name.lower())
    return out


def blocked_run(blocked: list[str], *args: str, mode: str = "cli",
                cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", BOOT, ",".join(blocked), mode, *args],
                          capture_output=True, text=True, timeout=300, cwd=cwd,
                          stdin=subprocess.DEVNULL)


def one_error_line(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    # a policy that encodes images says at load which extra its sleeps need (one warning
    # line), before the command that would run them refuses
    while len(lines) > 1 and lines[0].startswith("warning: ") and "extra" in lines[0]:
        lines.pop(0)
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def ltm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("extras") / "m.ltm"
    with Memory(path, policy="none") as mem:
        for i in range(20):
            img = np.full((12, 16, 3), i * 10, np.uint8)
            mem.commit("Vision/ImageRGB/cam/rgb", 1_000_000_000 + i * 10**8, {"image": img})
            mem.commit("RobotState/Localization/r/pose", 1_000_000_000 + i * 10**8,
                       {"pose": np.array([0.1 * i, 0.0, 0.0])})
    return path


# --- what pyproject.toml declares ----------------------------------------------------------


def test_every_extra_is_declared_with_the_packages_it_needs() -> None:
    declared = PYPROJECT["project"]["optional-dependencies"]
    for extra, needs in EXTRAS.items():
        assert extra in declared, extra
        names = _names(declared[extra])
        for need in needs:
            assert DIST[need] in names, (extra, need)
    everything = {e.strip() for e in declared["all"][0].split("[")[1].rstrip("]").split(",")}
    assert everything == set(EXTRAS), everything
    assert _names(declared["all"]) == {"robolethe"}


def test_the_core_and_the_user_extras_carry_no_heavy_or_test_only_package() -> None:
    core = _names(PYPROJECT["project"]["dependencies"])
    assert core == {"numpy", "opencv-python-headless", "click", "tqdm", "rosbags", "transforms3d"}
    declared = PYPROJECT["project"]["optional-dependencies"]
    test_only = {"httpx", "moto", "pytest", "hypothesis", "playwright", "mcap"}
    for extra in EXTRAS:
        assert not _names(declared[extra]) & test_only, extra
    assert {"httpx", "moto", "build"} <= _names(declared["dev"])
    # torch stays within what the developers' guide installs (torch==2.13.0 first)
    assert "torch>=2.13,<2.15" in declared["encoder"]


def test_the_build_system_floor_and_license_metadata() -> None:
    assert PYPROJECT["build-system"]["requires"] == ["setuptools>=77"]
    project = PYPROJECT["project"]
    assert project["license"] == "BSD-3-Clause" and project["license-files"] == ["LICENSE"]
    assert project["dynamic"] == ["version"] and "version" not in project
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {
        "attr": "robolethe.__version__"}
    assert "Programming Language :: Python :: 3.11" in project["classifiers"]


def test_the_version_is_the_installed_metadata() -> None:
    import importlib.metadata

    import robolethe

    assert importlib.metadata.version("robolethe") == robolethe.__version__


# --- the messages --------------------------------------------------------------------------


def test_the_message_names_the_extra_and_the_pip_command() -> None:
    err = MissingExtraError("encoder", "robolethe train-encoder")
    assert str(err) == ("robolethe train-encoder needs the 'encoder' extra: "
                        "pip install 'robolethe[encoder]'")
    both = MissingExtraError(["sim", "encoder"], "robolethe experiment")
    assert str(both) == ("robolethe experiment needs the 'sim' and 'encoder' extras: "
                         "pip install 'robolethe[sim,encoder]'")
    assert isinstance(err, extras.RoboletheError)


def test_require_and_import_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    extras.require(list(EXTRAS), "everything")  # the dev environment has every extra
    monkeypatch.setitem(EXTRAS, "fake", ("robolethe_no_such_module",))
    assert not extras.is_installed("fake")
    assert extras.missing_extras(["encoder", "fake", "fake"]) == ["fake"]
    with pytest.raises(MissingExtraError, match=r"^x needs the 'fake' extra: pip install "):
        extras.require(["encoder", "fake"], "x")
    with pytest.raises(MissingExtraError) as caught:
        extras.import_extra("robolethe_no_such_module.sub", "fake", "y")
    assert caught.value.extras == ("fake",) and caught.value.what == "y"
    # a module the extra does not provide is an ordinary import error
    with pytest.raises(ModuleNotFoundError):
        extras.import_extra("robolethe_another_missing_module", "fake", "z")
    with pytest.raises(ValueError, match="unknown extra"):
        extras.is_installed("nonsense")


def test_a_policy_that_encodes_says_which_extra_at_load_and_refuses_to_run(
        monkeypatch: pytest.MonkeyPatch) -> None:
    table16, table6 = Policy.preset("table1-16"), Policy.preset("table1-6")
    assert table16.extras == ["encoder"]
    assert table6.extras == []
    assert Policy.preset("budget-1pct").extras == []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        table16.check_extras()  # installed here: silent
    monkeypatch.setitem(EXTRAS, "encoder", ("robolethe_no_such_torch",))
    from robolethe.policy import PolicyWarning

    with pytest.warns(PolicyWarning, match=r"policy 'table1-16' encodes images .* 'encoder' "
                                           r"extra \(pip install 'robolethe\[encoder\]'\)"):
        table16.check_extras()
    with pytest.warns(PolicyWarning, match=r"policy 'table1-16' encodes images .* 'encoder'"):
        Policy.preset("table1-16")  # said when it is loaded
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Policy.preset("table1-6")  # nothing to encode: silent
    with pytest.raises(MissingExtraError, match=r"^robolethe sleep with policy 'table1-16'"):
        table16.check_extras("robolethe sleep")
    table6.check_extras("robolethe sleep")  # nothing to encode


def test_sleep_refuses_an_encoding_step_without_torch_before_any_step(
        ltm: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from robolethe.offline.sleep import sleep

    copy = tmp_path / "m.ltm"
    shutil.copy(ltm, copy)
    before = copy.read_bytes()
    monkeypatch.setitem(EXTRAS, "encoder", ("robolethe_no_such_torch",))
    with pytest.raises(MissingExtraError, match=r"^the encoding step of policy 'table1-16' "
                                                r"needs the 'encoder' extra"):
        sleep(copy, "table1-16", progress=False)
    assert copy.read_bytes() == before


# --- with the extras' packages refused -----------------------------------------------------


def test_import_and_help_need_no_extra() -> None:
    code = ("import sys, robolethe\n"
            "from robolethe import Memory, Policy, Timeline, open_ltm, MemoryID\n"
            "import robolethe.cli, robolethe.offline.sleep, robolethe.io, robolethe.extras\n"
            f"heavy = {EVERY_EXTRA!r}\n"
            "loaded = sorted(m for m in heavy if m in sys.modules)\n"
            "assert not loaded, loaded\n"
            "print('ok')\n")
    result = blocked_run(EVERY_EXTRA, code, mode="py")
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr
    result = blocked_run(EVERY_EXTRA, "--help")
    assert result.returncode == 0, result.stderr
    assert "train-encoder" in result.stdout and "simulate" in result.stdout
    result = blocked_run(EVERY_EXTRA, "train-encoder", "--help")
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize(("extra", "args", "expected"), [
    ("encoder", ["train-encoder", "{ltm}", "-o", "{tmp}/wae.model"],
     "robolethe train-encoder needs the 'encoder' extra: pip install 'robolethe[encoder]'"),
    ("sim", ["simulate", "--duration", "1", "-o", "{tmp}/ep"],
     "robolethe simulate needs the 'sim' extra: pip install 'robolethe[sim]'"),
    ("sim", ["evaluate", "{tmp}/ep", "--policy", "table1-2"],
     "robolethe evaluate needs the 'sim' extra: pip install 'robolethe[sim]'"),
    ("sim", ["experiment", "--quick", "-o", "{tmp}/exp"],
     "robolethe experiment needs the 'sim' extra: pip install 'robolethe[sim]'"),
    ("sim", ["demo", "-o", "{tmp}/demo"],
     "robolethe demo needs the 'sim' extra: pip install 'robolethe[sim]'"),
    ("plots", ["demo", "--synthetic", "-o", "{tmp}/demo"],
     "robolethe demo --synthetic needs the 'plots' extra: pip install 'robolethe[plots]'"),
    ("plots", ["sweep", "{ltm}", "--param", "similarity.d_min=5,10", "-o", "{tmp}/sweep"],
     "robolethe sweep needs the 'plots' extra: pip install 'robolethe[plots]'"),
    ("server", ["serve", "--memory", "m", "--ltm", "{ltm}"],
     "robolethe serve needs the 'server' extra: pip install 'robolethe[server]'"),
    ("server", ["names"],
     "robolethe names needs the 'server' extra: pip install 'robolethe[server]'"),
    ("fleet", ["publish", "{ltm}", "--store", "file://{tmp}/fleet", "--robot", "r1"],
     "robolethe publish needs the 'fleet' extra: pip install 'robolethe[fleet]'"),
    ("fleet", ["fleet", "robots", "file://{tmp}/fleet"],
     "robolethe fleet needs the 'fleet' extra: pip install 'robolethe[fleet]'"),
    ("fleet", ["sleep", "{ltm}", "--policy", "table1-4", "--ray", "local"],
     "--ray needs the 'fleet' extra: pip install 'robolethe[fleet]'"),
    ("encoder", ["sleep", "{ltm}", "--policy", "table1-16"],
     "the encoding step of policy 'table1-16' needs the 'encoder' extra: "
     "pip install 'robolethe[encoder]'"),
    ("encoder", ["replay", "{ltm}", "--policy", "table1-16", "-o", "{tmp}/r.ltm"],
     "robolethe replay with policy 'table1-16' (it encodes images) needs the 'encoder' "
     "extra: pip install 'robolethe[encoder]'"),
    ("viewer", ["view", "{ltm}"],
     "robolethe view needs the 'viewer' extra: pip install 'robolethe[viewer]'"),
])
def test_a_command_whose_extra_is_missing_says_so_in_one_line(
        extra: str, args: list[str], expected: str, ltm: Path, tmp_path: Path) -> None:
    copy = tmp_path / "in.ltm"
    shutil.copy(ltm, copy)
    before = copy.read_bytes()
    work = tmp_path / "out"
    work.mkdir()
    filled = [a.format(ltm=copy, tmp=work) for a in args]
    result = blocked_run(BLOCK[extra], *filled, cwd=tmp_path)
    assert one_error_line(result) == f"error: {expected}"
    assert copy.read_bytes() == before
    assert not any(work.iterdir()), list(work.iterdir())


def test_with_every_extra_missing_a_command_names_them_all(tmp_path: Path) -> None:
    result = blocked_run(EVERY_EXTRA, "experiment", "--quick", "-o", str(tmp_path / "x"))
    assert one_error_line(result) == (
        "error: robolethe experiment needs the 'sim' and 'encoder' extras: "
        "pip install 'robolethe[sim,encoder]'")


def test_the_core_commands_run_with_every_extra_missing(ltm: Path, tmp_path: Path) -> None:
    copy = tmp_path / "m.ltm"
    shutil.copy(ltm, copy)
    for args in (["info", str(copy), "--json"], ["check", str(copy)],
                 ["sleep", str(copy), "--policy", "table1-4", "-q"],
                 ["ledger", str(copy), "--forgotten"],
                 ["export", str(copy), "-o", str(tmp_path / "m.mcap")],
                 ["ingest", str(tmp_path / "m.mcap"), "-o", str(tmp_path / "back.ltm")]):
        result = blocked_run(EVERY_EXTRA, *args)
        assert result.returncode == 0, (args, result.stderr)
    info = json.loads(blocked_run(EVERY_EXTRA, "info", str(tmp_path / "back.ltm"),
                                  "--json").stdout)
    assert info


def test_python_functions_that_need_an_extra_say_which() -> None:
    code = ("import robolethe\n"
            "from robolethe.extras import MissingExtraError\n"
            "def said(f):\n"
            "    try:\n"
            "        f()\n"
            "    except MissingExtraError as err:\n"
            "        print(err)\n"
            "said(lambda: robolethe.connect)\n"
            "import robolethe.server as server\n"
            "said(lambda: server.RemoteMemory)\n"
            "from robolethe import encoders\n"
            "said(lambda: encoders.load_decoder('wae', b''))\n"
            "said(lambda: encoders.TrainedEncoder)\n"
            "from robolethe import viewer\n"
            "said(lambda: viewer.create_app)\n"
            "from robolethe.sim import simulate\n"
            "said(lambda: simulate(1, 1, 1, 'nowhere'))\n")
    result = blocked_run(EVERY_EXTRA, code, mode="py")
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [
        "robolethe.connect needs the 'server' extra: pip install 'robolethe[server]'",
        "robolethe.server.RemoteMemory needs the 'server' extra: "
        "pip install 'robolethe[server]'",
        "recalling images kept only as latents needs the 'encoder' extra: "
        "pip install 'robolethe[encoder]'",
        "robolethe.encoders.TrainedEncoder needs the 'encoder' extra: "
        "pip install 'robolethe[encoder]'",
        "robolethe.viewer.create_app needs the 'viewer' extra: "
        "pip install 'robolethe[viewer]'",
        "robolethe.sim.simulate needs the 'sim' extra: pip install 'robolethe[sim]'",
    ]
