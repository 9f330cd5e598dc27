"""One named memory served over gRPC: start, register, serve, stop gracefully.

A graceful stop (``stop()``, SIGTERM or SIGINT under :meth:`MemoryServer.serve_forever`)
unregisters the name, ends subscriptions, stops accepting calls and lets running ones finish
(up to ``grace`` seconds), then closes the memory, which offers everything still in working
memory to the policy and writes what it keeps. A server started again on the same LTM file
continues it (the filters pick up where the last kept snapshot left them).
"""

from __future__ import annotations

import ipaddress
import logging
import signal
import socket
import threading
from concurrent import futures
from pathlib import Path
from types import FrameType
from typing import Any

import grpc

from robolethe.ids import MemoryID
from robolethe.memory import Memory
from robolethe.server.auth import TokenInterceptor, check_server_token
from robolethe.server.errors import ServerError
from robolethe.server.registry import Entry, Registry
from robolethe.server.service import MemoryService, SubscriptionHub

log = logging.getLogger("robolethe.server")

#: Largest message either side accepts: a few uncompressed 4K frames in one reply.
MAX_MESSAGE_BYTES = 256 << 20
DEFAULT_HOST = "127.0.0.1"


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (``localhost``, 127.0.0.0/8, ``::1``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def format_address(host: str, port: int) -> str:
    """``host:port``, with IPv6 literals in brackets."""
    return f"[{host}]:{port}" if ":" in host and not host.startswith("[") else f"{host}:{port}"


class MemoryServer:
    """Serves one :class:`Memory` under a name, with token authentication.

    Args:
        name: the memory's name, e.g. ``"Vision"`` (a memory-level ID).
        memory: the memory to serve; the server closes it when it stops.
        token: the shared secret clients must send (at least 16 characters).
        host: address to bind; loopback by default.
        port: TCP port; 0 picks a free one (see :attr:`address`).
        registry: where to register the name; ``None`` for the default folder, ``False`` not
            to register.
        allow_remote: required to bind anything but a loopback address, since the token
            then crosses the network in clear text.
        max_workers: threads serving calls; each open subscription or backward iteration
            holds one.
        subscriber_limit: snapshots a subscriber may fall behind before it is cut off.

    Raises:
        AuthenticationError: no usable token.
        ServerError: a non-loopback host without ``allow_remote``.
        InvalidIDError: ``name`` is not a valid memory name.
    """

    def __init__(self, name: str, memory: Memory, token: str | None, host: str = DEFAULT_HOST,
                 port: int = 0, registry: Registry | str | Path | None | bool = None,
                 allow_remote: bool = False, max_workers: int = 16,
                 subscriber_limit: int = 1024) -> None:
        mid = MemoryID.parse(name)
        if mid.level != "memory":
            raise ServerError(f"a server serves a whole memory; {name!r} is a {mid.level}")
        if not is_loopback(host) and not allow_remote:
            raise ServerError(f"binding {host} would expose memory {name!r} to the network; "
                              "pass --allow-remote (allow_remote=True) if you mean it")
        self.name = name
        self.memory = memory
        self._token = check_server_token(token)
        self.host = host
        self.port = port
        if registry is False:
            self.registry: Registry | None = None
        elif isinstance(registry, Registry):
            self.registry = registry
        else:
            self.registry = Registry(registry)  # type: ignore[arg-type]
        self._max_workers = max_workers
        self.hub = SubscriptionHub(subscriber_limit)
        self._server: grpc.Server | None = None
        self._entry: Entry | None = None
        self._stopped = threading.Event()
        self._stop_lock = threading.Lock()
        self.address = ""

    def start(self) -> str:
        """Bind, start serving and register the name.

        Returns:
            The address clients connect to (``host:port``).

        Raises:
            ServerError: the address cannot be bound.
            RegistryError: the name (or the LTM) is already served by a live server.
        """
        server = grpc.server(
            futures.ThreadPoolExecutor(self._max_workers, thread_name_prefix="robolethe-rpc"),
            interceptors=[TokenInterceptor(self._token)],
            options=[
                # gRPC sets SO_REUSEPORT by default: a second server on the same port would
                # silently share it. One port, one memory.
                ("grpc.so_reuseport", 0),
                ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
                ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
            ])
        server.add_generic_rpc_handlers(
            (MemoryService(self.name, self.memory, self.hub).generic_handler(),))
        try:
            port = server.add_insecure_port(format_address(self.host, self.port))
        except RuntimeError as err:
            raise ServerError(f"cannot bind {format_address(self.host, self.port)}: {err}") from err
        if not port:
            raise ServerError(f"cannot bind {format_address(self.host, self.port)}")
        self.port = port
        shown = socket.gethostname() if self.host in ("0.0.0.0", "::", "[::]") else self.host
        self.address = format_address(shown, port)
        server.start()
        self._server = server
        if not is_loopback(self.host):
            log.warning("memory %s listens on %s beyond this machine: the token travels in "
                        "clear text, so use it on a trusted network only", self.name, self.host)
        if self.registry is not None:
            entry = Entry.for_this_process(self.name, self.address,
                                           str(Path(self.memory.store.path).resolve()),
                                           self.memory.policy.name)
            try:
                self.registry.register(entry)
            except BaseException:
                server.stop(0)
                raise
            self._entry = entry
        log.info("memory %s (%s, policy %s) served at %s", self.name, self.memory.store.path,
                 self.memory.policy.name, self.address)
        return self.address

    def stop(self, grace: float = 5.0) -> None:
        """Stop gracefully: unregister, end subscriptions, finish calls, close the memory.

        Args:
            grace: seconds running calls may take to finish before they are cancelled.
        """
        with self._stop_lock:
            if self._stopped.is_set():
                return
            try:
                if self.registry is not None and self._entry is not None:
                    self.registry.unregister(self._entry)
                self.hub.close()
                if self._server is not None:
                    self._server.stop(grace).wait()
            finally:
                try:
                    self.memory.close()  # flushes WM through the policy
                finally:
                    self._stopped.set()
            log.info("memory %s stopped; LTM %s closed", self.name, self.memory.store.path)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the server has stopped; ``False`` if ``timeout`` passed first."""
        return self._stopped.wait(timeout)

    def serve_forever(self, grace: float = 5.0) -> None:
        """Start (if needed) and serve until SIGTERM or SIGINT, then stop gracefully.

        Must run in the main thread (signal handlers live there).
        """
        if self._server is None:
            self.start()
        requested = threading.Event()

        def on_signal(signum: int, frame: FrameType | None) -> None:
            log.info("signal %s: stopping", signal.Signals(signum).name)
            requested.set()

        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            while not requested.wait(0.5) and not self._stopped.is_set():
                pass
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            self.stop(grace)

    def __enter__(self) -> MemoryServer:
        if self._server is None:
            self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def __repr__(self) -> str:
        return f"MemoryServer({self.name!r}, {self.address or 'not started'})"
