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

Trust: a client sends its token to the address an entry names, so whoever can write an entry
could collect tokens. A registry folder that its group or all users may write is therefore
refused (:class:`~robolethe.server.errors.UntrustedRegistryError`: ``chmod go-w FOLDER``, or
use a private folder), unless it has the sticky bit, as ``/tmp`` has, where no user can
replace or remove another's files. In any folder an entry is used only if it is a regular
file (not a symbolic link), owned by the current user (or by root, who could read the token
anyway) and not writable by its group or others; servers write theirs so (mode 0644, in a
folder created 0700). An entry that fails these checks, or cannot be read or parsed, is
skipped with a one-line warning by ``robolethe names`` and ``serve``, so that one bad file does
not stop everyone; resolving that very name raises
:class:`~robolethe.server.errors.RegistryError` naming the file (and, for a foreign entry, its
owner's uid) before any token is sent. In a shared sticky folder another user can still take
a name first or hold the lock (so block a server from starting), but not redirect clients.
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import os
import pwd
import socket
import stat
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import psutil

from robolethe.errors import InvalidIDError
from robolethe.ids import MemoryID
from robolethe.server.errors import RegistryError, UnknownMemoryError, UntrustedRegistryError

REGISTRY_ENV = "ROBOLETHE_REGISTRY"

#: Mode bits that let users other than the owner write a file or folder.
_OTHERS_WRITE = stat.S_IWGRP | stat.S_IWOTH
#: Mode of the entry files a server writes (the umask can only take bits away).
_ENTRY_MODE = 0o644
#: An entry is a few hundred bytes; anything much larger is not one.
_MAX_ENTRY_BYTES = 64 * 1024

log = logging.getLogger(__name__)

_warned: set[tuple[str, str]] = set()
_warned_lock = threading.Lock()


def _warn_once(path: Path, message: str) -> None:
    """Log ``message`` about ``path`` once per process (clients poll while they wait)."""
    key = (str(path), message)
    with _warned_lock:
        if key in _warned:
            return
        if len(_warned) > 10_000:
            _warned.clear()
        _warned.add(key)
    log.warning("%s", message)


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


def _user(uid: int) -> str:
    """``uid 1000 (alice)``, or ``uid 1000`` when the uid has no name."""
    try:
        return f"uid {uid} ({pwd.getpwuid(uid).pw_name})"
    except KeyError:
        return f"uid {uid}"


def _writers(mode: int) -> str:
    """Who besides the owner may write, for messages: ``its group``, ``all users``, or both."""
    who = []
    if mode & stat.S_IWGRP:
        who.append("its group")
    if mode & stat.S_IWOTH:
        who.append("all users")
    return " and ".join(who)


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

    @classmethod
    def from_json(cls, data: object) -> Entry:
        """The entry a parsed JSON document describes, its types checked.

        Keys other than the attributes are ignored (a newer version may add some).

        Raises:
            ValueError: not an object, a key missing, or a value of the wrong type.
        """
        if not isinstance(data, dict):
            raise ValueError(f"expected a JSON object, got {type(data).__name__}")
        missing = [f.name for f in fields(cls) if f.name not in data]
        if missing:
            raise ValueError(f"missing {', '.join(missing)}")
        for key in ("name", "address", "host", "ltm", "policy"):
            if not isinstance(data[key], str):
                raise ValueError(f"{key} must be a string, got {type(data[key]).__name__}")
        pid, started = data["pid"], data["started"]
        if isinstance(pid, bool) or not isinstance(pid, int) or pid <= 0:
            raise ValueError(f"pid must be a positive integer, got {pid!r}")
        if isinstance(started, bool) or not isinstance(started, (int, float)):
            raise ValueError(f"started must be a number, got {type(started).__name__}")
        return cls(data["name"], data["address"], data["host"], pid, float(started),
                   data["ltm"], data["policy"])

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
            ``None`` for :func:`default_registry`. Nothing is checked until it is used.
    """

    def __init__(self, folder: str | Path | None = None) -> None:
        self.folder = Path(folder) if folder is not None else default_registry()

    def __repr__(self) -> str:
        return f"Registry({str(self.folder)!r})"

    def _path(self, name: str) -> Path:
        MemoryID(name)  # a memory name: letters, digits, _ . - only, so never a path
        return self.folder / f"{name}.json"

    def check_folder(self) -> None:
        """Refuse a folder other users may write (unless sticky); a missing one is fine.

        Raises:
            UntrustedRegistryError: the folder is group- or world-writable without the
                sticky bit.
            RegistryError: it cannot be examined, or is not a folder.
        """
        try:
            st = os.stat(self.folder)
        except FileNotFoundError:
            return
        except OSError as err:
            raise RegistryError(f"cannot use registry {self.folder}: {err.strerror}") from err
        if not stat.S_ISDIR(st.st_mode):
            raise RegistryError(f"registry {self.folder} is not a folder")
        if st.st_mode & _OTHERS_WRITE and not st.st_mode & stat.S_ISVTX:
            raise UntrustedRegistryError(
                f"registry folder {self.folder} is writable by {_writers(st.st_mode)} "
                f"(mode {stat.S_IMODE(st.st_mode):04o}), so anyone could point clients at "
                f"an address of their own and collect tokens; run 'chmod go-w "
                f"{self.folder}' or use a private folder (--registry, ${REGISTRY_ENV})")

    @contextmanager
    def _locked(self, check: bool = True) -> Iterator[None]:
        """Serialise registrations, so two servers starting at once cannot both take a name.

        Args:
            check: refuse an untrusted folder first (:meth:`check_folder`).
        """
        try:
            self.folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        except OSError as err:
            raise RegistryError(f"cannot use registry {self.folder}: {err}") from err
        if check:
            self.check_folder()
        try:
            fd = os.open(self.folder / ".lock",
                         os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        except OSError as err:
            raise RegistryError(f"cannot use registry {self.folder}: {err}") from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    def _read(self, path: Path) -> Entry | None:
        """The entry in ``path`` if it is there and may be trusted.

        The checks run on the opened file (``fstat``), so it cannot be swapped between
        checking and reading.

        Returns:
            The entry, or ``None`` when there is no such file.

        Raises:
            UntrustedRegistryError: a symbolic link, another user's file, or one that others
                may write.
            RegistryError: not a regular file, unreadable, or not an entry (JSON, types, a
                name other than the file's).
        """
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        except FileNotFoundError:
            return None
        except OSError as err:
            if err.errno == errno.ELOOP:
                raise UntrustedRegistryError(
                    f"registry entry {path} is a symbolic link; not used (servers write "
                    f"plain files)") from None
            raise RegistryError(f"unreadable registry entry {path}: {err.strerror}") from None
        try:
            st = os.fstat(fd)
            if stat.S_ISDIR(st.st_mode):
                raise RegistryError(f"registry entry {path} is a folder, not a file")
            if not stat.S_ISREG(st.st_mode):
                raise RegistryError(f"registry entry {path} is not a regular file")
            me = os.geteuid()
            if st.st_uid not in (me, 0):
                raise UntrustedRegistryError(
                    f"registry entry {path} belongs to {_user(st.st_uid)}, not to you "
                    f"(uid {me}); not used, so that no token is sent to an address "
                    f"another user chose (remove the file if it is stale)")
            if st.st_mode & _OTHERS_WRITE:
                raise UntrustedRegistryError(
                    f"registry entry {path} is writable by {_writers(st.st_mode)} (mode "
                    f"{stat.S_IMODE(st.st_mode):04o}); not used, so that no token is sent "
                    f"to an address another user chose (run 'chmod go-w {path}')")
            raw = os.read(fd, _MAX_ENTRY_BYTES + 1)
        except OSError as err:
            raise RegistryError(f"unreadable registry entry {path}: {err.strerror}") from None
        finally:
            os.close(fd)
        try:
            if len(raw) > _MAX_ENTRY_BYTES:
                raise ValueError(f"over {_MAX_ENTRY_BYTES} bytes")
            entry = Entry.from_json(json.loads(raw))
        except (ValueError, RecursionError) as err:  # JSONDecodeError, UnicodeDecodeError too
            raise RegistryError(f"malformed registry entry {path}: {err}") from None
        if f"{entry.name}.json" != path.name:
            raise RegistryError(f"malformed registry entry {path}: it names memory "
                                f"{entry.name!r}")
        return entry

    def _read_or_skip(self, path: Path) -> Entry | None:
        """:meth:`_read`, but a bad entry is logged (once) and skipped instead of raised."""
        try:
            return self._read(path)
        except RegistryError as err:
            _warn_once(path, f"skipped: {err}")
            return None

    def register(self, entry: Entry) -> None:
        """Register a server, taking the name over from a dead one.

        Raises:
            UntrustedRegistryError: other users may write the folder (see the module docs).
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
            tmp: Path | None = None
            try:
                # An unpredictable name, created exclusively: nothing planted in a shared
                # folder is followed or written through.
                fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp",
                                                dir=self.folder)
                tmp = Path(tmp_name)
                with os.fdopen(fd, "w") as out:
                    os.fchmod(out.fileno(), _ENTRY_MODE)
                    out.write(json.dumps(asdict(entry), indent=1) + "\n")
                os.replace(tmp, path)  # readers see the old entry or the new, never half
            except OSError as err:
                if tmp is not None:
                    tmp.unlink(missing_ok=True)
                hint = ""
                try:
                    self._read(path)
                except RegistryError as bad:
                    hint = f" ({bad})"
                raise RegistryError(f"cannot register {entry.name!r} in {self.folder}: "
                                    f"{err.strerror}{hint}") from err

    def unregister(self, entry: Entry) -> None:
        """Remove ``entry``'s name if it still belongs to that server (a no-op otherwise)."""
        path = self._path(entry.name)
        with self._locked(check=False):  # only our own entry is removed: safe anywhere
            try:
                current = self._read(path)
            except RegistryError:
                return  # not ours any more
            if current is not None and (current.pid, current.host) == (entry.pid, entry.host):
                path.unlink(missing_ok=True)

    def entries(self, prune: bool = True) -> list[Entry]:
        """All registered servers whose entries may be trusted, by name.

        Bad entries (see the module docs) are skipped with a warning.

        Args:
            prune: drop (and delete) entries whose process is known to be dead; skipped
                when the folder is not writable.

        Raises:
            UntrustedRegistryError: other users may write the folder.
            RegistryError: the folder cannot be listed.
        """
        self.check_folder()
        if not self.folder.is_dir():
            return []
        if not prune:
            return self._scan(prune=False)
        try:
            with self._locked():
                return self._scan(prune=True)
        except UntrustedRegistryError:
            raise
        except RegistryError:
            return self._scan(prune=False)

    def _scan(self, prune: bool) -> list[Entry]:
        """Read every entry, skipping bad ones; with ``prune`` (lock held) delete dead ones.

        Under the lock no server can replace an entry between reading it and deleting it.
        """
        try:
            paths = sorted(self.folder.glob("*.json"))
        except OSError as err:
            raise RegistryError(f"cannot list registry {self.folder}: {err.strerror}") from err
        out = []
        for path in paths:
            try:
                MemoryID(path.stem)
            except InvalidIDError:
                _warn_once(path, f"skipped: registry entry {path}: {path.stem!r} is not a "
                                 f"memory name")
                continue
            entry = self._read_or_skip(path)
            if entry is None:
                continue
            if prune and entry.alive() is False:
                path.unlink(missing_ok=True)
                continue
            out.append(entry)
        return out

    def resolve(self, name: str, wait: float = 0.0) -> Entry:
        """The live entry for memory ``name``, checked before anyone sends it a token.

        Args:
            name: the memory name.
            wait: seconds to wait for the name to appear (a server that is starting).

        Raises:
            UnknownMemoryError: nothing (alive) is registered under ``name``; the message
                lists the names that are.
            UntrustedRegistryError: the folder may be written by other users, or the entry
                for ``name`` belongs to another user (the message names file and uid) or may
                be written by others.
            RegistryError: the entry for ``name`` cannot be read or is malformed.
        """
        self.check_folder()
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
