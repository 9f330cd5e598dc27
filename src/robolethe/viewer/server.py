"""Starting the viewer: open the memory, bind the address, run uvicorn.

Everything that can fail is done in :meth:`ViewerOptions.prepare`, before the URL is printed:
the memory is opened (read-only) and indexed, the episode read, the token checked and the
socket bound, so a port in use or a damaged LTM is one clear error and never a half-started
server. Binding follows ``robolethe serve``: loopback by default; any other address needs
``allow_remote`` and the server's token (:mod:`robolethe.server.auth`), which every request
must then carry. Every request must also be addressed to one of the viewer's names
(:mod:`.hosts`): the loopback names, and only with the token also the bound address and the
``allow_hosts``.
"""

from __future__ import annotations

import signal
import socket
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from robolethe.store.reader import SQLiteReader
from robolethe.viewer.errors import ViewerError


@dataclass
class Prepared:
    """A viewer ready to serve: the app, its bound socket and the URL to print."""

    app: Any
    sock: socket.socket
    url: str
    reader: SQLiteReader
    quiet: bool
    note: str = ""

    def banner(self) -> str:
        return (f"robolethe viewer: {self.url}  ({self.note}; Ctrl-C stops it)" if self.note
                else f"robolethe viewer: {self.url}  (Ctrl-C stops it)")


@dataclass
class ViewerOptions:
    """What ``robolethe view`` was asked for."""

    memory: Path | None = None
    connect: str | None = None
    episode: Path | None = None
    host: str = "127.0.0.1"
    port: int = 8765
    allow_remote: bool = False
    token_file: str | None = None
    registry: str | None = None
    live: bool | None = None
    quiet: bool = False
    policy: str | None = None
    allow_hosts: tuple[str, ...] = ()

    def _ltm_path(self) -> tuple[Path, str | None]:
        """The LTM file to open, and the served memory's name if ``connect``."""
        if self.connect is not None:
            from robolethe.server.client import connect

            with connect(self.connect, registry=self.registry,
                         token_file=self.token_file) as remote:
                info = remote.info()
            path = Path(info["ltm"])
            if not path.is_file():
                raise ViewerError(f"memory {self.connect} is served from {info['ltm']}, which "
                                  "is not a file on this machine: run the viewer where the "
                                  "server runs")
            return path, self.connect
        assert self.memory is not None
        path = self.memory
        if path.is_dir():
            if not (path / "raw.ltm").is_file():
                raise ViewerError(f"{path} is a folder without raw.ltm: give an LTM file or "
                                  "an episode folder of robolethe simulate")
            return path / "raw.ltm", None
        if not path.exists():
            raise ViewerError(f"{path}: no such LTM")
        return path, None

    def prepare(self) -> Prepared:
        """Open, index and bind.

        Raises:
            RoboletheError: an unusable memory, episode or token, a remote host or
                ``allow_hosts`` without ``allow_remote``, or an ``allow_hosts`` entry that is
                not a host name or IP address.
            OSError: the address cannot be bound (``errno.EADDRINUSE``: the port is in use).
        """
        from robolethe.viewer.hosts import LOOPBACK, HostPolicy

        token = None
        if self.allow_hosts:
            if not self.allow_remote:
                raise ViewerError("--allow-host needs --allow-remote (and the token): a name "
                                  "other than loopback could be a DNS rebinding page's")
            try:
                HostPolicy.remote(self.host, None, self.allow_hosts)
            except ValueError as err:
                raise ViewerError(f"--allow-host {err}") from None
        if not _is_loopback(self.host) or self.allow_hosts:
            if not self.allow_remote:
                raise ViewerError(f"--host {self.host} is not a loopback address: pass "
                                  "--allow-remote if you mean it (the page and its token "
                                  "cross the network in clear text)")
            from robolethe.server.auth import check_server_token, load_token

            token = check_server_token(load_token(token_file=self.token_file))
        loaded = None
        if self.policy is not None:
            from robolethe.policy import Policy

            loaded = Policy.load(self.policy)
        path, served = self._ltm_path()
        # an LTM's own folder is its episode if it is one; only --episode must be one
        episode_dir = self.episode

        from robolethe.recall import open_ltm
        from robolethe.viewer.index import MemoryIndex

        reader = open_ltm(path)
        sock: socket.socket | None = None
        try:
            # index the memory (mostly SQLite, which lets go of the GIL) while this thread
            # imports the web stack and reads the episode: on two cores that hides most of
            # either behind the other
            with ThreadPoolExecutor(1, thread_name_prefix="robolethe-viewer-index") as pool:
                indexing = pool.submit(MemoryIndex, reader)
                try:
                    from robolethe.viewer.app import Viewer, create_app
                    from robolethe.viewer.episode import EpisodeContext

                    episode = EpisodeContext.find(path, episode_dir)
                    import uvicorn  # noqa: F401  (run_viewer's import, done while waiting)
                finally:
                    index = indexing.result()
            live = self.live if self.live is not None else served is not None
            title = f"{served} ({path.name})" if served else str(path)
            viewer = Viewer(reader, episode, live=live, title=title, policy=loaded,
                            index=index)
            sock = _bind(self.host, self.port)
            hosts = LOOPBACK if token is None else HostPolicy.remote(
                self.host, sock.getsockname()[0], self.allow_hosts)
            app = create_app(viewer, token=token, hosts=hosts)
        except BaseException:
            if sock is not None:
                sock.close()
            reader.close()
            raise
        host = f"[{self.host}]" if ":" in self.host and not self.host.startswith("[") else \
            self.host
        url = f"http://{host}:{sock.getsockname()[1]}/"
        note = f"give ?token=TOKEN once; answers Host {hosts.describe()}" if token else ""
        counts = viewer.index.summary()
        snaps = sum(e["stored"] + e["forgotten"] for e in counts["entities"])
        n = len(counts["entities"])
        what = f"{n} {'entity' if n == 1 else 'entities'}, {snaps} snapshots"
        note = f"{what}; {note}" if note else what
        return Prepared(app, sock, url, reader, self.quiet, note)


def _is_loopback(host: str) -> bool:
    """:func:`robolethe.server.memory_server.is_loopback`, without loading gRPC (half a
    second on a loaded machine) for the usual names."""
    if host in ("127.0.0.1", "localhost", "::1", "[::1]"):
        return True
    from robolethe.server.memory_server import is_loopback

    return is_loopback(host)


def _bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
    # proto given: accepted sockets inherit it, and asyncio turns Nagle off (TCP_NODELAY)
    # only for IPPROTO_TCP ones; without it every keep-alive request past the first waited
    # ~40 ms for the browser's delayed ACK (uvicorn issue 3149)
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        # no SO_REUSEADDR on purpose: a port another process listens on must be refused
        sock.bind((host.strip("[]"), port))
        sock.listen(128)
    except OSError:
        sock.close()
        raise
    sock.set_inheritable(True)
    return sock


def run_viewer(prepared: Prepared) -> None:
    """Serve until Ctrl-C or SIGTERM, then close the memory and return."""
    import uvicorn

    config = uvicorn.Config(prepared.app, log_level="warning" if prepared.quiet else "info",
                            access_log=not prepared.quiet, lifespan="off")
    server = uvicorn.Server(config)
    # uvicorn shuts down gracefully on SIGINT/SIGTERM and then raises the signal again for
    # the handler in place before it; a quiet one here makes that an ordinary return (exit
    # status 0, no KeyboardInterrupt traceback).
    quiet = {sig: signal.signal(sig, _ignore) for sig in (signal.SIGINT, signal.SIGTERM)} \
        if threading.current_thread() is threading.main_thread() else {}
    try:
        server.run(sockets=[prepared.sock])
    finally:
        for sig, handler in quiet.items():
            signal.signal(sig, handler)
        prepared.sock.close()
        prepared.reader.close()


def _ignore(signum: int, frame: FrameType | None) -> None:
    """Nothing: the signal has been handled (uvicorn stopped)."""


__all__ = ["Prepared", "ViewerOptions", "run_viewer"]
