"""A client with the interface of the in-process :class:`~robolethe.Memory`.

::

    from robolethe.server import connect

    with connect("Vision") as mem:              # resolved through the name registry
        mem.commit("Vision/ImageRGB/head/rgb", t_ns, {"image": rgb})
        snap = mem.at_or_before("Vision/ImageRGB/head/rgb", t_ns)
        for snap in mem.subscribe("Vision/ImageRGB/head/rgb"):
            ...

The same input raises the same exception class as the local memory (validation that needs no
server runs here, the rest is mapped back from the server's answer). On top of those, calls
raise :class:`ServerUnavailableError` when the server cannot be reached or went away,
:class:`AuthenticationError` for a missing or wrong token and :class:`RemoteError` for a
server bug. A name is looked up only in entries this user may trust (see "Trust" in
:mod:`robolethe.server.registry`): an entry owned by another user, or in a folder others may
write, raises :class:`~robolethe.server.errors.UntrustedRegistryError` before the token is
sent anywhere. After a :class:`ServerUnavailableError` the next call reconnects by itself,
looking the name up again (a restarted server may listen on another port); calls are never
retried behind your back. :meth:`RemoteMemory.reconnect` waits until the server is back.

Differences from the local memory: arrays in query results are read-only views of the
received bytes (``.copy()`` one to modify it); :meth:`RemoteMemory.close` ends this
connection, not the memory (the server owns it, and other clients may be using it), so call
:meth:`~RemoteMemory.flush` first when you need everything on disk.

Results keep their fidelity: each snapshot's ``tiers`` (and ``reconstructed``) are the
server's, so :meth:`Snapshot.fidelity` answers as it does locally, and
``info(entity)`` is what ``open_ltm(ltm).info(entity)`` says beside the server (bytes per
storage tier, fields stored lossy).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, overload

import grpc
import numpy as np

from robolethe.ids import IDLike, MemoryID, entity_id
from robolethe.server import wire
from robolethe.server.auth import call_metadata, load_token
from robolethe.server.errors import (
    RegistryError,
    ServerUnavailableError,
    UnknownMemoryError,
    from_rpc_error,
)
from robolethe.server.memory_server import MAX_MESSAGE_BYTES
from robolethe.server.registry import Registry
from robolethe.snapshot import Snapshot, check_time, normalise_fields
from robolethe.store.base import EntityInfo

__all__ = ["RemoteMemory", "Subscription", "connect"]

_INT64_MAX = 2**63 - 1
_INT64_MIN = -(2**63)

_CHANNEL_OPTIONS = [
    ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
    ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
    # A robot's memory server restarts in seconds; do not back off for minutes.
    ("grpc.initial_reconnect_backoff_ms", 100),
    ("grpc.min_reconnect_backoff_ms", 100),
    ("grpc.max_reconnect_backoff_ms", 2000),
]


def connect(name: str, *, address: str | None = None,
            registry: Registry | str | Path | None = None, token: str | None = None,
            token_file: str | Path | None = None, timeout: float = 30.0,
            wait: float = 0.0) -> RemoteMemory:
    """Connect to the memory server named ``name``.

    Args:
        name: the memory's name, e.g. ``"Vision"``.
        address: ``host:port`` to use instead of looking the name up.
        registry: the name registry folder (default: see
            :func:`~robolethe.server.registry.default_registry`).
        token: the server's token; default ``token_file``, then ``$ROBOLETHE_TOKEN``, then
            the file named by ``$ROBOLETHE_TOKEN_FILE``.
        token_file: a file holding the token.
        timeout: seconds a call may take before it fails with
            :class:`ServerUnavailableError` (``flush`` and streams are not limited).
        wait: seconds to wait for the server to be registered and answer (one starting up).

    Returns:
        A connected client; the connection has been checked (name and token).

    Raises:
        UnknownMemoryError: ``name`` is not registered.
        UntrustedRegistryError: the registry folder, or the entry for ``name``, may have
            been written by another user; nothing was sent.
        RegistryError: the entry for ``name`` cannot be read or is malformed.
        ServerUnavailableError: the server does not answer within ``wait``.
        AuthenticationError: the server refused the token.
    """
    client = RemoteMemory(name, address=address, registry=registry,
                          token=load_token(token, token_file), timeout=timeout)
    client.reconnect(wait=wait)
    return client


class Subscription:
    """An iterator over the snapshots an entity receives from now on.

    Made by :meth:`RemoteMemory.subscribe`.

    Iteration raises :class:`ServerUnavailableError` when the server stops or dies and
    :class:`SubscriptionOverflowError` when this subscriber fell too far behind.
    """

    def __init__(self, call: Any, where: str, on_failure: Callable[[], None]) -> None:
        self._call = call
        self._where = where
        self._on_failure = on_failure
        self._pending: list[Snapshot] = []
        self._closed = False

    def __iter__(self) -> Subscription:
        return self

    def __next__(self) -> Snapshot:
        while not self._pending:
            if self._closed:
                raise StopIteration
            try:
                data = next(self._call)
            except StopIteration:
                self._closed = True
                raise
            except grpc.RpcError as err:
                self._closed = True
                if err.code() == grpc.StatusCode.CANCELLED and self._call.cancelled():
                    raise StopIteration from None  # we closed it ourselves
                error = from_rpc_error(err, self._where)
                if isinstance(error, ServerUnavailableError):
                    self._on_failure()
                raise error from None
            self._pending = wire.get_snapshots(data)
            self._pending.reverse()
        return self._pending.pop()

    def close(self) -> None:
        """End the subscription."""
        self._closed = True
        self._call.cancel()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class RemoteMemory:
    """A memory on a server, with the commit and query interface of :class:`~robolethe.Memory`.

    Use :func:`connect` to make one. Thread-safe: share one client between threads.

    Args:
        name: the memory's name.
        address: fixed ``host:port``, or ``None`` to look ``name`` up in ``registry``.
        registry: the name registry (a folder or :class:`Registry`).
        token: the token sent with every call.
        timeout: seconds per call.
    """

    def __init__(self, name: str, *, address: str | None = None,
                 registry: Registry | str | Path | None = None, token: str | None = None,
                 timeout: float = 30.0) -> None:
        self.name = name
        self._fixed_address = address
        self._registry = registry if isinstance(registry, Registry) else Registry(registry)
        self._metadata = call_metadata(token)
        self._timeout = timeout
        self._lock = threading.Lock()
        self._channel: grpc.Channel | None = None
        self._calls: dict[str, Any] = {}
        self._info: dict[str, Any] = {}
        self.address = address or ""
        self._closed = False

    # --- connection ----------------------------------------------------------------------

    @property
    def _where(self) -> str:
        return f"memory server {self.name!r} at {self.address or '?'}"

    def _open(self, handshake_timeout: float) -> dict[str, Any]:
        """Resolve the address, open a channel and check name and token (lock held)."""
        if self._fixed_address is None:
            # resolve() checks the entry's owner and mode (and the folder's) before the
            # token goes to the address it names.
            self.address = self._registry.resolve(self.name).address
        channel = grpc.insecure_channel(self.address, options=_CHANNEL_OPTIONS)
        calls: dict[str, Any] = {}
        for method, (_request, _reply, stream) in wire.METHODS.items():
            make = channel.unary_stream if stream else channel.unary_unary
            calls[method] = make(wire.method_path(method))
        try:
            reply = calls["Info"](b"", timeout=handshake_timeout, metadata=self._metadata)
        except grpc.RpcError as err:
            channel.close()
            raise from_rpc_error(err, self._where) from None
        info, _ = wire.decode("InfoReply", reply)
        if info.name != self.name:  # type: ignore[attr-defined]
            channel.close()
            raise RegistryError(f"{self.address} serves memory {info.name!r}, "  # type: ignore[attr-defined]
                                f"not {self.name!r}")
        self._channel, self._calls = channel, calls
        self._info = _server_info(info, self.address)
        return self._info

    def _drop_channel(self) -> None:
        with self._lock:
            if self._channel is not None:
                self._channel.close()
            self._channel, self._calls = None, {}

    def _call(self, method: str) -> Any:
        if self._closed:
            raise ServerUnavailableError(f"the connection to memory {self.name!r} is closed")
        with self._lock:
            if self._channel is None:
                try:
                    self._open(min(self._timeout, 5.0))
                except UnknownMemoryError as err:
                    # It was there when we connected: the server has stopped since.
                    raise ServerUnavailableError(
                        f"memory server {self.name!r} is unavailable: {err}") from None
            return self._calls[method]

    def reconnect(self, wait: float = 10.0) -> dict[str, Any]:
        """(Re)connect, waiting up to ``wait`` seconds for the server to be back.

        Returns:
            The server's info (see :meth:`info`).

        Raises:
            UnknownMemoryError: the name is still not registered after ``wait``.
            ServerUnavailableError: the server still does not answer after ``wait``.
            AuthenticationError: the token is refused.
        """
        self._drop_channel()
        deadline = time.monotonic() + wait
        while True:
            try:
                with self._lock:
                    return dict(self._open(max(0.5, min(5.0, deadline - time.monotonic()))))
            except (ServerUnavailableError, LookupError):
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.05)

    def _unary(self, method: str, request: bytes, timeout: float | None = -1.0) -> bytes:
        call = self._call(method)
        try:
            reply: bytes = call(request, timeout=self._timeout if timeout == -1.0 else timeout,
                                metadata=self._metadata)
            return reply
        except grpc.RpcError as err:
            error = from_rpc_error(err, self._where)
            if isinstance(error, ServerUnavailableError):
                self._drop_channel()
                raise error from err
            raise error from None

    def _stream(self, method: str, request: bytes) -> Iterator[bytes]:
        call = self._call(method)(request, metadata=self._metadata)
        try:
            yield from call
        except grpc.RpcError as err:
            error = from_rpc_error(err, self._where)
            if isinstance(error, ServerUnavailableError):
                self._drop_channel()
                raise error from err
            raise error from None
        finally:
            call.cancel()  # the consumer stopped early: free the server's thread

    @overload
    def info(self) -> dict[str, Any]: ...

    @overload
    def info(self, entity: IDLike) -> EntityInfo: ...

    def info(self, entity: IDLike | None = None) -> dict[str, Any] | EntityInfo:
        """The server's info, or with ``entity`` what the server's LTM holds of it.

        Args:
            entity: an entity; ``None`` for the server itself.

        Returns:
            Without ``entity``: the server's name, policy, LTM path, ``file_bytes`` (the LTM
            on disk, with its write-ahead log), version, pid and address (fetched now; an
            older server sends no ``file_bytes``: ``None``). With ``entity``: the
            :class:`~robolethe.store.base.EntityInfo` that ``open_ltm(ltm).info(entity)``
            gives beside the server (counts, bytes, bytes per storage tier, per field the
            snapshots at each tier and in each codec); snapshots still in working memory are
            not in it.

        Raises:
            UnknownEntityError: the LTM holds no such entity (one only in WM included).
            InvalidIDError: ``entity`` is not an entity ID.
            RemoteError: the server is older than this call.
        """
        if entity is not None:
            request = wire.MESSAGES["EntityRequest"](entity=str(entity_id(entity)))
            return wire.get_entity_info(self._unary("EntityInfo", request.SerializeToString()))
        reply, _ = wire.decode("InfoReply", self._unary("Info", b""))
        self._info = _server_info(reply, self.address)
        return dict(self._info)

    def close(self) -> None:
        """Close this connection (the server and its memory keep running)."""
        self._drop_channel()
        self._closed = True

    def __enter__(self) -> RemoteMemory:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"RemoteMemory({self.name!r}, {self.address or 'not connected'})"

    # --- committing ----------------------------------------------------------------------

    def commit(self, entity: IDLike, time_ns: int, fields: Mapping[str, Any]) -> None:
        """Commit one snapshot, as :meth:`Memory.commit`; returns once the server accepted it.

        Arrays are sent as raw bytes (copied once, into the request).

        Raises:
            InvalidIDError, SnapshotError, OutOfOrderError, StoreError: as the local memory.
            ServerUnavailableError: no answer; the commit may or may not have arrived
                (committing it again is safe, see the class docs).
            AuthenticationError: the token is refused; nothing was committed.
        """
        eid = entity_id(entity)
        time_ns, where = check_time(eid, time_ns)
        values = normalise_fields(fields, where)
        request = wire.MESSAGES["CommitRequest"](entity=str(eid), time_ns=time_ns)
        blobs: list[np.ndarray] = []
        wire.put_fields(request.fields, values, blobs)  # type: ignore[attr-defined]
        self._unary("Commit", wire.encode(request, blobs))

    def flush(self) -> None:
        """Offer every WM snapshot to the policy and wait until the kept ones are stored.

        Raises:
            StoreError: consolidation failed on the server.
        """
        self._unary("Flush", b"", timeout=None)

    # --- queries -------------------------------------------------------------------------

    def entities(self) -> list[MemoryID]:
        """Entities in the server's WM or LTM, in ID order."""
        reply, _ = wire.decode("EntitiesReply", self._unary("Entities", b""))
        return [MemoryID.parse(e) for e in reply.entities]  # type: ignore[attr-defined]

    def _find(self, method: str, entity: IDLike, time_ns: int, with_data: bool) -> Snapshot | None:
        eid = entity_id(entity)
        request = wire.MESSAGES["FindRequest"](entity=str(eid), time_ns=time_ns,
                                               with_data=bool(with_data))
        snaps = wire.get_snapshots(self._unary(method, request.SerializeToString()))
        return snaps[0] if snaps else None

    def latest(self, entity: IDLike, with_data: bool = True) -> Snapshot | None:
        """The newest snapshot of ``entity``, or ``None`` if it has none."""
        return self._find("Latest", entity, 0, with_data)

    def at_or_before(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        """The newest snapshot at or before ``time_ns``."""
        return self._find("AtOrBefore", entity, _bound(time_ns, math.floor), with_data)

    def at_or_after(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        """The oldest snapshot at or after ``time_ns``."""
        return self._find("AtOrAfter", entity, _bound(time_ns, math.ceil), with_data)

    def nearest(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        """The snapshot closest in time to ``time_ns`` (the earlier one on a tie)."""
        if isinstance(time_ns, float) and math.isfinite(time_ns) and time_ns % 1:
            # Between two integer times the answer depends on the fraction: decide here,
            # exactly as the local memory does.
            before = self.at_or_before(entity, time_ns, with_data=False)
            after = self.at_or_after(entity, time_ns, with_data=False)
            if before is None or (after is not None and
                                  after.time_ns - time_ns < time_ns - before.time_ns):
                before = after
            if before is None or not with_data:
                return before
            return self.at_or_before(entity, before.time_ns, with_data=True)
        return self._find("Nearest", entity, _bound(time_ns, math.floor), with_data)

    def range(self, entity: IDLike, start_ns: int, end_ns: int,
              with_data: bool = True) -> list[Snapshot]:
        """Snapshots with ``start_ns <= t <= end_ns``, ascending in time."""
        eid = entity_id(entity)
        request = wire.MESSAGES["RangeRequest"](
            entity=str(eid), start_ns=_bound(start_ns, math.ceil),
            end_ns=_bound(end_ns, math.floor), with_data=bool(with_data))
        out: list[Snapshot] = []
        for data in self._stream("Range", request.SerializeToString()):
            out.extend(wire.get_snapshots(data))
        return out

    def iter_backward(self, entity: IDLike, with_data: bool = True) -> Iterator[Snapshot]:
        """Lazily yield every snapshot newest first; the server reads ahead only a little.

        Stopping early (``break``, or closing the generator) cancels the server's side.
        """
        eid = entity_id(entity)
        request = wire.MESSAGES["EntityRequest"](entity=str(eid), with_data=bool(with_data))
        for data in self._stream("IterBackward", request.SerializeToString()):
            yield from wire.get_snapshots(data)

    def subscribe(self, entity: IDLike, with_data: bool = True) -> Subscription:
        """Snapshots of ``entity`` committed from now on, as they are committed.

        Each snapshot is sent once ``commit()`` has accepted it into the server's working
        memory, before forgetting decides whether the LTM keeps it (``source == "wm"``).
        When this returns the subscription is in place: every later commit is seen.

        Args:
            entity: the entity (it need not exist yet).
            with_data: send the fields too (else only times).

        Returns:
            An iterator of :class:`Snapshot`; close it (or use ``with``) to unsubscribe.
        """
        eid = entity_id(entity)
        request = wire.MESSAGES["EntityRequest"](entity=str(eid), with_data=bool(with_data))
        call = self._call("Subscribe")(request.SerializeToString(), metadata=self._metadata)
        sub = Subscription(call, self._where, self._drop_channel)
        try:
            # The server's first (empty) reply says the subscription is registered.
            try:
                first = next(call)
            except grpc.RpcError as err:
                error = from_rpc_error(err, self._where)
                if isinstance(error, ServerUnavailableError):
                    self._drop_channel()
                raise error from None
            sub._pending = wire.get_snapshots(first)[::-1]
        except BaseException:
            call.cancel()
            raise
        return sub


def _server_info(reply: Any, address: str) -> dict[str, Any]:
    """An ``InfoReply`` as :meth:`RemoteMemory.info` returns it."""
    # A server older than `file_bytes` sends none; the LTM is never empty on disk.
    return {"name": reply.name, "policy": reply.policy, "ltm": reply.ltm,
            "file_bytes": reply.file_bytes or None, "version": reply.version, "pid": reply.pid,
            "address": address}


def _bound(time_ns: Any, to_int: Callable[[float], int]) -> int:
    """A query time as int64: integral floats are exact, others rounded inward by ``to_int``.

    Times beyond int64 are clamped (no snapshot lies there), so a query means the same as
    locally.

    Raises:
        TypeError: the time is not a number.
    """
    if isinstance(time_ns, (bool, np.bool_)) or not isinstance(
            time_ns, (int, np.integer, float, np.floating)):
        raise TypeError(f"a time is integer nanoseconds, got {type(time_ns).__name__}")
    if isinstance(time_ns, (float, np.floating)):
        if math.isnan(time_ns):
            raise TypeError("a time cannot be NaN")
        if math.isinf(time_ns):
            return _INT64_MAX if time_ns > 0 else _INT64_MIN
        time_ns = to_int(float(time_ns))
    return max(_INT64_MIN, min(_INT64_MAX, int(time_ns)))
