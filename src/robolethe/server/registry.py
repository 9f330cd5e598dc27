"""The name service: memory names → server addresses, one small JSON file per name.

A memory server registers when it starts and unregisters when it stops gracefully;
:func:`robolethe.server.connect` resolves a name here. The registry is a folder rather than a
service of its own because a robot's memories and their users run on one computer (or share
one file system): there is no extra process to start, secure or keep alive, the folder's
permissions decide who may register, and ``ls`` shows what is served.

Entries of servers that died without unregistering (``kill -9``, a crash, a power cut) are
detected: an entry records the server's host, process id and process start time, so on the
same host a dead or reused pid is recognised and the entry is dropped when it is read.
A server on another host cannot be checked that way; the client's connection attempt then
tells (:class:`~robolethe.server.errors.ServerUnavailableError`).

Default folder: ``$ROBOLETHE_REGISTRY``, else ``$XDG_RUNTIME_DIR/robolethe/servers`` (per user,
emptied at logout, which suits addresses of running processes), else
``~/.local/state/robolethe/servers``.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterator

import psutil

from robolethe.ids import MemoryID
from robolethe.server.errors import RegistryError, UnknownMemoryError

REGISTRY_ENV = "ROBOLETHE_REGISTRY"


def default_registry() -> Path:
    """The registry folder used when none is given (see the module docstring)."""
    if os.environ.get(REGISTRY_ENV):
        return Path(os.environ[REGISTRY_ENV])
    if os.environ.get("XDG_RUNTIME_DIR"):
        return Path(os.environ["XDG_RUNTIME_DIR"]) / "robolethe" / "servers"
    return Path.home() / ".local" / "state" / "robolethe" / "servers"


def _process_start(pid: int) -> float | None:
    try:
        return psutil.Process(pid).create_time()
    except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
        return None


@dataclass(frozen=True)
class Entry:
    """One registered server.

    Attributes:
        name: the memory name, e.g. ``Vision``.
        address: ``host:port`` to connect to.
        host: the host name of the machine the server runs on.
        pid: the server's process id.
        started: the server process's start time (seconds since the epoch), so that a
            reused pid is not mistaken for the server.
        ltm: absolute path of the LTM file it serves.
        policy: the forgetting policy's name.
    """

    name: str
    address: str
    host: str
    pid: int
    started: float
    ltm: str
    policy: str

    @classmethod
    def for_this_process(cls, name: str, address: str, ltm: str, policy: str) -> Entry:
        """An entry describing a server in the calling process."""
        pid = os.getpid()
        return cls(name, address, socket.gethostname(), pid, _process_start(pid) or 0.0,
                   ltm, policy)

    def alive(self) -> bool | None:
        """Whether the server process still runs: ``None`` when it is on another host."""
        if self.host != socket.gethostname():
            return None
        started = _process_start(self.pid)
        return started is not None and abs(started - self.started) < 1.0


class Registry:
    """A folder of ``NAME.json`` entries.

    Args:
        folder: the registry folder (created, private to the user, when first written);
            ``None`` for :func:`default_registry`.
    """

    def __init__(self, folder: str | Path | None = None) -> None:
        self.folder = Path(folder) if folder is not None else default_registry()

    def __repr__(self) -> str:
        return f"Registry({str(self.folder)!r})"

    def _path(self, name: str) -> Path:
        MemoryID(name)  # a memory name: letters, digits, _ . - only, so never a path
        return self.folder / f"{name}.json"

    @contextmanager
    def _locked(self) -> Iterator[None]:
        """Serialise registrations, so two servers starting at once cannot both take a name."""
        try:
            self.folder.mkdir(parents=True, exist_ok=True, mode=0o700)
            fd = os.open(self.folder / ".lock", os.O_RDWR | os.O_CREAT, 0o600)
        except OSError as err:
            raise RegistryError(f"cannot use registry {self.folder}: {err}") from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    def _read(self, path: Path) -> Entry | None:
        try:
            data: dict[str, Any] = json.loads(path.read_text())
            return Entry(**data)
        except FileNotFoundError:
            return None
        except (OSError, ValueError, TypeError) as err:
            raise RegistryError(f"unreadable registry entry {path}: {err}") from err

    def register(self, entry: Entry) -> None:
        """Register a server, taking the name over from a dead one.

        Raises:
            RegistryError: a live server already serves this name or this LTM, or the folder
                cannot be written.
        """
        path = self._path(entry.name)
        with self._locked():
            for other in self._scan(prune=True):
                if other.name == entry.name:
                    raise RegistryError(f"memory {entry.name!r} is already served at "
                                        f"{other.address} (pid {other.pid} on {other.host})")
                if other.ltm == entry.ltm and other.host == entry.host:
                    raise RegistryError(f"{entry.ltm} is already served as {other.name!r} "
                                        f"(pid {other.pid}); one server per LTM")
            tmp = path.with_suffix(f".json.{os.getpid()}.tmp")
            try:
                tmp.write_text(json.dumps(asdict(entry), indent=1) + "\n")
                os.replace(tmp, path)  # readers see the old entry or the new, never half
            except OSError as err:
                raise RegistryError(f"cannot register {entry.name!r} in {self.folder}: "
                                    f"{err}") from err

    def unregister(self, entry: Entry) -> None:
        """Remove ``entry``'s name if it still belongs to that server (a no-op otherwise)."""
        path = self._path(entry.name)
        with self._locked():
            current = self._read(path)
            if current is not None and (current.pid, current.host) == (entry.pid, entry.host):
                path.unlink(missing_ok=True)

    def entries(self, prune: bool = True) -> list[Entry]:
        """All registered servers, by name.

        Args:
            prune: drop (and delete) entries whose process is known to be dead; skipped
                when the folder is not writable.
        """
        if not self.folder.is_dir():
            return []
        if not prune:
            return self._scan(prune=False)
        try:
            with self._locked():
                return self._scan(prune=True)
        except RegistryError:
            return self._scan(prune=False)

    def _scan(self, prune: bool) -> list[Entry]:
        """Read every entry; with ``prune`` (registry lock held) delete the dead ones.

        Under the lock no server can replace an entry between reading it and deleting it.
        """
        out = []
        for path in sorted(self.folder.glob("*.json")):
            entry = self._read(path)
            if entry is None:
                continue
            if prune and entry.alive() is False:
                path.unlink(missing_ok=True)
                continue
            out.append(entry)
        return out

    def resolve(self, name: str, wait: float = 0.0) -> Entry:
        """The live entry for memory ``name``.

        Args:
            name: the memory name.
            wait: seconds to wait for the name to appear (a server that is starting).

        Raises:
            UnknownMemoryError: nothing (alive) is registered under ``name``; the message
                lists the names that are.
        """
        path = self._path(name)
        deadline = time.monotonic() + wait
        while True:
            entry = self._read(path)
            if entry is not None and entry.alive() is not False:
                return entry
            if time.monotonic() >= deadline:
                break
            time.sleep(0.05)
        dead = f" (its server, pid {entry.pid}, has died)" if entry is not None else ""
        known = ", ".join(e.name for e in self.entries()) or "none"
        raise UnknownMemoryError(f"no memory server named {name!r} in {self.folder}{dead}; "
                                 f"registered: {known}")
