"""The gRPC methods of one memory server, and the hub that feeds subscriptions.

Each method decodes its request itself (the gRPC deserialisers pass bytes through), so a
malformed request is answered with a clear ``INVALID_ARGUMENT`` naming the problem instead of
gRPC's generic "exception deserializing request", and is refused before the memory sees it.

Subscriptions (``Subscribe``) yield each snapshot of the entity *at commit time*: once
``commit()`` has accepted it into working memory, in commit order, before the online filters
decide whether the LTM keeps it (the subscriber sees the live stream, as the producers sent
it; ``source`` is ``"wm"``). Only snapshots committed after the subscription started are sent.
A subscriber more than ``subscriber_limit`` snapshots behind is cut off with
:class:`~robolethe.server.errors.SubscriptionOverflowError` rather than slowing producers or
growing without bound; a graceful shutdown ends every subscription with
:class:`~robolethe.server.errors.ServerUnavailableError`.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
from collections.abc import Callable, Iterator
from typing import Any

import grpc
import numpy as np

from robolethe.errors import RoboletheError
from robolethe.ids import MemoryID, entity_id
from robolethe.memory import Memory
from robolethe.server import wire
from robolethe.server.errors import (
    ERROR_KEY,
    ServerUnavailableError,
    SubscriptionOverflowError,
    error_name,
    status_of,
)
from robolethe.snapshot import Snapshot

log = logging.getLogger("robolethe.server")

_EMPTY = b""  # an encoded Empty message
# Replies carry at most this many bytes of array data or snapshots, so a long range streams in
# pieces the client decodes while the server reads the next ones.
_BATCH_BYTES = 4 << 20
_BATCH_SNAPSHOTS = 256

_CLOSED = object()
_CANCELLED = object()
_OVERFLOW = object()


class _Subscriber:
    """One subscription's queue of encoded replies."""

    def __init__(self, with_data: bool, limit: int) -> None:
        self.with_data = with_data
        self.limit = limit
        self.queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.overflowed = False

    def offer(self, item: Any) -> None:
        if self.overflowed:
            return
        if self.queue.qsize() >= self.limit:
            self.overflowed = True
            self.queue.put(_OVERFLOW)
        else:
            self.queue.put(item)


class SubscriptionHub:
    """Per-entity subscribers, and the per-entity lock that keeps commit and publish in order.

    Args:
        limit: how many snapshots a subscriber may fall behind before it is cut off.
    """

    def __init__(self, limit: int = 1024) -> None:
        self.limit = limit
        self._lock = threading.Lock()
        self._subscribers: dict[MemoryID, list[_Subscriber]] = {}
        self._entity_locks: dict[MemoryID, threading.Lock] = {}
        self._closed = False

    def entity_lock(self, eid: MemoryID) -> threading.Lock:
        """The lock held around committing and publishing one snapshot of ``eid``."""
        lock = self._entity_locks.get(eid)
        if lock is None:
            with self._lock:
                lock = self._entity_locks.setdefault(eid, threading.Lock())
        return lock

    def subscribe(self, eid: MemoryID, with_data: bool) -> _Subscriber:
        """Add a subscriber to ``eid`` (under the entity lock: no commit is half-published)."""
        sub = _Subscriber(with_data, self.limit)
        with self.entity_lock(eid), self._lock:
            if self._closed:
                sub.queue.put(_CLOSED)
            self._subscribers.setdefault(eid, []).append(sub)
        return sub

    def unsubscribe(self, eid: MemoryID, sub: _Subscriber) -> None:
        with self._lock:
            subs = self._subscribers.get(eid, [])
            if sub in subs:
                subs.remove(sub)

    def publish(self, eid: MemoryID, time_ns: int, fields: dict[str, Any]) -> None:
        """Send a just-committed snapshot to ``eid``'s subscribers (entity lock held).

        Each variant (with or without data) is encoded once, however many subscribe.
        """
        subs = self._subscribers.get(eid)
        if not subs:
            return
        encoded: dict[bool, bytes] = {}
        for sub in list(subs):
            data = encoded.get(sub.with_data)
            if data is None:
                snap = Snapshot(eid, time_ns, fields if sub.with_data else None, source="wm")
                data = encoded[sub.with_data] = wire.snapshots_reply([snap])
            sub.offer(data)

    def close(self) -> None:
        """End every subscription (the server is stopping)."""
        with self._lock:
            self._closed = True
            for subs in self._subscribers.values():
                for sub in subs:
                    sub.queue.put(_CLOSED)


def _abort(context: grpc.ServicerContext, error: BaseException) -> None:
    name = error_name(error)
    if name:
        context.set_trailing_metadata(((ERROR_KEY, name),))
    context.abort(status_of(error), str(error))


def _unary(
    fn: Callable[[Any, bytes], bytes],
) -> Callable[[Any, bytes, grpc.ServicerContext], bytes]:
    def handler(self: Any, request: bytes, context: grpc.ServicerContext) -> bytes:
        try:
            return fn(self, request)
        except RoboletheError as err:
            failure: BaseException = err
        except Exception as err:  # noqa: BLE001 - a bug must not look like a network failure
            log.exception("unexpected error in %s", fn.__name__)
            failure = err
        _abort(context, failure)
        raise AssertionError("unreachable")  # abort raises
    handler.__name__ = fn.__name__
    handler.__doc__ = fn.__doc__
    return handler


def _stream(fn: Callable[..., Iterator[bytes]]) -> Callable[..., Iterator[bytes]]:
    def handler(self: Any, request: bytes, context: grpc.ServicerContext) -> Iterator[bytes]:
        try:
            yield from fn(self, request, context)
            return
        except RoboletheError as err:
            failure: BaseException = err
        except Exception as err:  # noqa: BLE001
            log.exception("unexpected error in %s", fn.__name__)
            failure = err
        _abort(context, failure)
    handler.__name__ = fn.__name__
    handler.__doc__ = fn.__doc__
    return handler


class MemoryService:
    """The handlers of the ``robolethe.v1.Memory`` service over one :class:`Memory`.

    Args:
        name: the memory's name (what clients resolve).
        memory: the memory served; the service does not close it.
        hub: where commits are published to subscribers.
    """

    def __init__(self, name: str, memory: Memory, hub: SubscriptionHub) -> None:
        self.name = name
        self.memory = memory
        self.hub = hub
        self.version = _version()

    def generic_handler(self) -> grpc.GenericRpcHandler:
        """The service's methods for :meth:`grpc.Server.add_generic_rpc_handlers`."""
        methods: dict[str, grpc.RpcMethodHandler[Any, Any]] = {}
        for method, (_request, _reply, stream) in wire.METHODS.items():
            fn = getattr(self, _snake(method))
            make = grpc.unary_stream_rpc_method_handler if stream else \
                grpc.unary_unary_rpc_method_handler
            methods[method] = make(fn)
        return grpc.method_handlers_generic_handler(f"{wire.PACKAGE}.{wire.SERVICE}", methods)

    # --- unary methods -------------------------------------------------------------------

    @_unary
    def info(self, request: bytes) -> bytes:
        """Name, policy, LTM path and size on disk, version and pid of the server."""
        store = self.memory.store
        return wire.MESSAGES["InfoReply"](
            name=self.name, policy=self.memory.policy.name, ltm=str(store.path),
            version=self.version, pid=os.getpid(),
            file_bytes=store.file_size()).SerializeToString()

    @_unary
    def entity_info(self, request: bytes) -> bytes:
        """What the LTM holds of one entity, as ``open_ltm(...).info(entity)`` says it."""
        msg, _ = wire.decode("EntityRequest", request)
        return wire.entity_info_reply(self.memory.store.info(msg.entity))  # type: ignore[attr-defined]

    @_unary
    def commit(self, request: bytes) -> bytes:
        """Commit one snapshot; its arrays are views of the request bytes (no copy)."""
        msg, blobs = wire.decode("CommitRequest", request)
        eid = entity_id(msg.entity)  # type: ignore[attr-defined]
        where = f"snapshot {eid}@{msg.time_ns}"  # type: ignore[attr-defined]
        fields = wire.get_fields(msg.fields, blobs, where)  # type: ignore[attr-defined]
        with self.hub.entity_lock(eid):
            self.memory.commit(eid, msg.time_ns, fields)  # type: ignore[attr-defined]
            self.hub.publish(eid, msg.time_ns, fields)  # type: ignore[attr-defined]
        return _EMPTY

    @_unary
    def flush(self, request: bytes) -> bytes:
        """Offer WM to the policy and wait until everything kept is on disk."""
        self.memory.flush()
        return _EMPTY

    @_unary
    def entities(self, request: bytes) -> bytes:
        """Every entity ID, in ID order."""
        return wire.MESSAGES["EntitiesReply"](
            entities=[str(e) for e in self.memory.entities()]).SerializeToString()

    def _find(self, request: bytes, query: Callable[..., Snapshot | None],
              timed: bool = True) -> bytes:
        msg, _ = wire.decode("FindRequest", request)
        if timed:
            snap = query(msg.entity, msg.time_ns, with_data=msg.with_data)  # type: ignore[attr-defined]
        else:
            snap = query(msg.entity, with_data=msg.with_data)  # type: ignore[attr-defined]
        return wire.snapshots_reply([snap] if snap is not None else [])

    @_unary
    def latest(self, request: bytes) -> bytes:
        """The entity's newest snapshot (zero or one in the reply)."""
        return self._find(request, self.memory.latest, timed=False)

    @_unary
    def at_or_before(self, request: bytes) -> bytes:
        """The newest snapshot at or before the time."""
        return self._find(request, self.memory.at_or_before)

    @_unary
    def at_or_after(self, request: bytes) -> bytes:
        """The oldest snapshot at or after the time."""
        return self._find(request, self.memory.at_or_after)

    @_unary
    def nearest(self, request: bytes) -> bytes:
        """The snapshot closest in time."""
        return self._find(request, self.memory.nearest)

    # --- streaming methods ---------------------------------------------------------------

    @staticmethod
    def _batches(snaps: Iterator[Snapshot]) -> Iterator[bytes]:
        batch: list[Snapshot] = []
        size = 0
        for snap in snaps:
            batch.append(snap)
            if snap.fields:
                size += sum(v.nbytes for v in snap.fields.values() if isinstance(v, np.ndarray))
            if size >= _BATCH_BYTES or len(batch) >= _BATCH_SNAPSHOTS:
                yield wire.snapshots_reply(batch)
                batch, size = [], 0
        if batch:
            yield wire.snapshots_reply(batch)

    @_stream
    def range(self, request: bytes, context: grpc.ServicerContext) -> Iterator[bytes]:
        """Snapshots with ``start_ns <= t <= end_ns``, ascending, in batches."""
        msg, _ = wire.decode("RangeRequest", request)
        snaps = self.memory.range(msg.entity, msg.start_ns, msg.end_ns,  # type: ignore[attr-defined]
                                  with_data=msg.with_data)  # type: ignore[attr-defined]
        yield from self._batches(iter(snaps))

    @_stream
    def iter_backward(self, request: bytes, context: grpc.ServicerContext) -> Iterator[bytes]:
        """Every snapshot newest first; read lazily, as gRPC flow control asks for more."""
        msg, _ = wire.decode("EntityRequest", request)
        snaps = self.memory.iter_backward(msg.entity, with_data=msg.with_data)  # type: ignore[attr-defined]
        # A small first batch: a backward search often stops after the first few snapshots.
        first = [s for _, s in zip(range(8), snaps, strict=False)]
        if first:
            yield wire.snapshots_reply(first)
            yield from self._batches(snaps)

    @_stream
    def subscribe(self, request: bytes, context: grpc.ServicerContext) -> Iterator[bytes]:
        """Each snapshot of the entity committed from now on (see the module docstring)."""
        msg, _ = wire.decode("EntityRequest", request)
        eid = entity_id(msg.entity)  # type: ignore[attr-defined]
        sub = self.hub.subscribe(eid, bool(msg.with_data))  # type: ignore[attr-defined]
        context.add_callback(lambda: sub.queue.put(_CANCELLED))
        try:
            # Tell the client the subscription is in place, so it knows which commits it sees.
            yield wire.snapshots_reply([])
            while True:
                item = sub.queue.get()
                if item is _CANCELLED:
                    return
                if item is _CLOSED:
                    raise ServerUnavailableError(f"memory server {self.name!r} is shutting down")
                if item is _OVERFLOW:
                    raise SubscriptionOverflowError(
                        f"subscriber to {eid} fell {sub.limit} snapshots behind; subscribe "
                        "again and catch up with range()")
                yield item
        finally:
            self.hub.unsubscribe(eid, sub)


def _snake(name: str) -> str:
    return "".join(f"_{c.lower()}" if c.isupper() else c for c in name).lstrip("_")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("robolethe")
    except PackageNotFoundError:
        return "unknown"
