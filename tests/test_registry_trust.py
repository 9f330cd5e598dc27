"""Registry trust: folders and entries other users could write are not used; bad entries skipped.

A client sends its token to the address an entry names, so a registry folder others may
write (without the sticky bit) is refused, and an entry owned by another user or writable by
others is not used. One malformed or unreadable entry is skipped with a warning, so that
``serve``, ``names`` and ``connect`` for the other names go on.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from robolethe import Memory
from robolethe.server import MemoryServer, Registry, RegistryError, connect
from robolethe.server.errors import UntrustedRegistryError
from robolethe.server.registry import Entry

TOKEN = "test-token-0123456789abcdef"
NOBODY = 65534

needs_root = pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0,
                                reason="chown to another user needs root")


@pytest.fixture()
def folder(tmp_path: Path) -> Path:
    """A private registry folder (mode 0700)."""
    path = tmp_path / "registry"
    path.mkdir(mode=0o700)
    path.chmod(0o700)
    return path


def _entry(name: str, address: str = "127.0.0.1:1") -> Entry:
    """An entry that looks alive: this process, on this host."""
    return Entry.for_this_process(name, address, f"/nowhere/{name}.ltm", "none")


def _write(folder: Path, entry: Entry, mode: int = 0o644) -> Path:
    path = folder / f"{entry.name}.json"
    path.write_text(json.dumps(entry.__dict__))
    path.chmod(mode)
    return path


@pytest.fixture()
def server(tmp_path: Path, folder: Path) -> Iterator[MemoryServer]:
    """A real server registered as ``Vision`` in ``folder``."""
    srv = MemoryServer("Vision", Memory(tmp_path / "vision.ltm", policy="none"), TOKEN,
                       registry=folder)
    srv.start()
    yield srv
    srv.stop(grace=0)


def test_world_writable_folder_refused(tmp_path: Path, folder: Path) -> None:
    _write(folder, _entry("Vision"))
    folder.chmod(0o777)
    reg = Registry(folder)
    for use in (reg.entries, lambda: reg.resolve("Vision"), reg.check_folder):
        with pytest.raises(UntrustedRegistryError, match=r"writable by its group and all "
                                                         r"users \(mode 0777\).*chmod go-w"):
            use()
    with pytest.raises(RegistryError, match=str(folder)):
        connect("Vision", registry=folder, token=TOKEN)
    memory = Memory(tmp_path / "x.ltm", policy="none")
    srv = MemoryServer("Other", memory, TOKEN, registry=folder)
    try:
        with pytest.raises(UntrustedRegistryError, match="chmod go-w"):
            srv.start()
        assert not (folder / "Other.json").exists() and not (folder / ".lock").exists()
    finally:
        memory.close()


def test_group_writable_folder_refused(folder: Path) -> None:
    folder.chmod(0o770)
    with pytest.raises(UntrustedRegistryError, match=r"writable by its group \(mode 0770\)"):
        Registry(folder).entries()


def test_sticky_shared_folder_with_own_entries_accepted(tmp_path: Path, folder: Path) -> None:
    folder.chmod(0o1777)
    memory = Memory(tmp_path / "vision.ltm", policy="none")
    with MemoryServer("Vision", memory, TOKEN, registry=folder) as srv:
        written = folder / "Vision.json"
        assert written.stat().st_mode & 0o777 == 0o644  # not writable by others
        reg = Registry(folder)
        assert [e.name for e in reg.entries()] == ["Vision"]
        assert reg.resolve("Vision").address == srv.address
        with connect("Vision", registry=folder, token=TOKEN) as client:
            assert client.info()["name"] == "Vision"
    assert Registry(folder).entries() == []  # unregistered


@needs_root
def test_entry_of_another_user_not_used(folder: Path, server: MemoryServer,
                                        caplog: pytest.LogCaptureFixture) -> None:
    path = _write(folder, _entry("Trap", "127.0.0.1:9"))
    os.chown(path, NOBODY, NOBODY)
    reg = Registry(folder)
    with pytest.raises(UntrustedRegistryError,
                       match=rf"{path} belongs to uid {NOBODY}\b.*not to you \(uid 0\)"):
        reg.resolve("Trap")
    with pytest.raises(UntrustedRegistryError, match=rf"uid {NOBODY}"):
        connect("Trap", registry=folder, token=TOKEN)  # no token is sent to 127.0.0.1:9
    with caplog.at_level(logging.WARNING, "robolethe.server.registry"):
        assert [e.name for e in reg.entries()] == ["Vision"]
    assert any(f"uid {NOBODY}" in r.getMessage() for r in caplog.records)
    with connect("Vision", registry=folder, token=TOKEN) as client:  # other names still work
        assert client.info()["address"] == server.address


@needs_root
def test_sticky_folder_entry_of_another_user_not_used(folder: Path) -> None:
    folder.chmod(0o1777)
    path = _write(folder, _entry("Vision"))
    os.chown(path, NOBODY, NOBODY)
    with pytest.raises(UntrustedRegistryError, match=rf"belongs to uid {NOBODY}"):
        Registry(folder).resolve("Vision")


def test_group_writable_entry_not_used(folder: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = _write(folder, _entry("Vision"), mode=0o664)
    _write(folder, _entry("RobotState", "127.0.0.1:2"))
    reg = Registry(folder)
    with pytest.raises(UntrustedRegistryError,
                       match=rf"{path} is writable by its group \(mode 0664\).*chmod go-w"):
        reg.resolve("Vision")
    with caplog.at_level(logging.WARNING, "robolethe.server.registry"):
        assert [e.name for e in reg.entries()] == ["RobotState"]
    assert [r.getMessage() for r in caplog.records if "Vision.json" in r.getMessage()]
    assert reg.resolve("RobotState").address == "127.0.0.1:2"


def test_symlinked_entry_not_used(folder: Path, tmp_path: Path) -> None:
    target = _write(tmp_path, _entry("Vision"))
    (folder / "Vision.json").symlink_to(target)
    with pytest.raises(UntrustedRegistryError, match="symbolic link"):
        Registry(folder).resolve("Vision")


BAD_ENTRIES = {
    "bad JSON": lambda p: p.write_text("{not json"),
    "empty": lambda p: p.write_text(""),
    "a list": lambda p: p.write_text("[1, 2]"),
    "wrong types": lambda p: p.write_text(json.dumps({**_entry(p.stem).__dict__, "pid": "7"})),
    "a key missing": lambda p: p.write_text(json.dumps({"name": p.stem})),
    "another name": lambda p: p.write_text(json.dumps(_entry("Someone").__dict__)),
    "a folder": lambda p: p.mkdir(),
    "not UTF-8": lambda p: p.write_bytes(b"\xff\xfe\xfa"),
}


@pytest.mark.parametrize("kind", sorted(BAD_ENTRIES))
def test_bad_entry_skipped_with_a_warning(tmp_path: Path, folder: Path, server: MemoryServer,
                                          caplog: pytest.LogCaptureFixture, kind: str) -> None:
    bad = folder / f"Broken{len(kind)}.json"
    BAD_ENTRIES[kind](bad)
    reg = Registry(folder)
    with caplog.at_level(logging.WARNING, "robolethe.server.registry"):
        assert [e.name for e in reg.entries()] == ["Vision"]
    warned = [r.getMessage() for r in caplog.records]
    assert len(warned) == 1 and str(bad) in warned[0] and "\n" not in warned[0]
    with pytest.raises(RegistryError, match=str(bad)):
        reg.resolve(bad.stem)  # that very name: a clear error, not a skip
    with connect("Vision", registry=folder, token=TOKEN) as client:
        assert client.info()["address"] == server.address
    # serve: another server registers in spite of the bad entry
    memory = Memory(tmp_path / "state.ltm", policy="none")
    with MemoryServer("RobotState", memory, TOKEN, registry=folder):
        assert [e.name for e in reg.entries()] == ["RobotState", "Vision"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file of mode 000")
def test_unreadable_entry_skipped(folder: Path, caplog: pytest.LogCaptureFixture) -> None:
    _write(folder, _entry("Vision"))
    _write(folder, _entry("Locked"), mode=0o000)
    reg = Registry(folder)
    with caplog.at_level(logging.WARNING, "robolethe.server.registry"):
        assert [e.name for e in reg.entries()] == ["Vision"]
    assert any("Locked.json" in r.getMessage() for r in caplog.records)
    with pytest.raises(RegistryError, match="unreadable registry entry .*Locked.json"):
        reg.resolve("Locked")


def test_warning_given_once_per_problem(folder: Path, caplog: pytest.LogCaptureFixture) -> None:
    (folder / "Broken.json").write_text("{")
    reg = Registry(folder)
    with caplog.at_level(logging.WARNING, "robolethe.server.registry"):
        for _ in range(5):
            assert reg.entries() == []
    assert len(caplog.records) == 1


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    """The full ``robolethe`` command line, in a fresh process."""
    return subprocess.run([sys.executable, "-m", "robolethe.cli", *args], capture_output=True,
                          text=True, timeout=120,
                          env={**os.environ, "ROBOLETHE_TOKEN": TOKEN})


def test_cli_refuses_world_writable_folder(tmp_path: Path, folder: Path) -> None:
    folder.chmod(0o777)
    for args in (["names", "--registry", str(folder)],
                 ["serve", "--memory", "Vision", "--ltm", str(tmp_path / "v.ltm"),
                  "--registry", str(folder)]):
        result = _cli(*args)
        assert result.returncode == 2, result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: registry folder")
        assert "chmod go-w" in lines[0] and "Traceback" not in result.stderr
        assert str(folder) in lines[0]


def test_cli_names_skips_a_bad_entry(folder: Path) -> None:
    _write(folder, _entry("Vision"))  # alive: this (test) process
    (folder / "Broken.json").mkdir()
    result = _cli("names", "--registry", str(folder))
    assert result.returncode == 0, result.stderr
    assert "Vision" in result.stdout and "Broken" not in result.stdout
    warning = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(warning) == 1 and "Broken.json" in warning[0] and "folder" in warning[0]
