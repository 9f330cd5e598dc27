"""Errors of the network layer, and how a memory's own errors cross the wire.

A remote call raises the same exception class as the local :class:`~robolethe.Memory` would
for the same input: the server names the class in the ``robolethe-error`` trailing metadata and
the client maps that name back through a fixed table of the classes in
:mod:`robolethe.errors` (a name is looked up, never evaluated). What only the network can do
wrong has its own classes below, all under :class:`ServerError`.
"""

from __future__ import annotations

from typing import Any

import grpc

from robolethe import errors as core_errors
from robolethe.errors import (
    InvalidIDError,
    NotAnLTMError,
    OutOfOrderError,
    PolicyError,
    RoboletheError,
    SnapshotError,
    StoreError,
    UnknownEntityError,
)

#: Trailing-metadata key that carries the exception class name.
ERROR_KEY = "robolethe-error"


class ServerError(RoboletheError):
    """Base class of the errors that only a networked memory raises."""


class ServerUnavailableError(ServerError, ConnectionError):
    """The memory server cannot be reached, went away during a call, or did not answer in time.

    The client reconnects on its next call (re-resolving the name, in case a restarted
    server listens elsewhere); a commit that failed this way may or may not have reached the
    server, and retrying it is safe: a repeated time raises :class:`OutOfOrderError`, so a
    snapshot is never stored twice.
    """


class AuthenticationError(ServerError, PermissionError):
    """The server refused the request: no token, or the wrong one. Nothing was changed."""


class UnknownMemoryError(ServerError, LookupError):
    """No server is registered under that memory name."""


class RegistryError(ServerError):
    """The name registry cannot be read or written, or a name is already served."""


class UntrustedRegistryError(RegistryError):
    """The registry folder, or one entry in it, could have been written by another user.

    A client sends its token to the address an entry names, so such a folder or entry is not
    used: see "Trust" in :mod:`robolethe.server.registry` for the rules and the fixes.
    """


class SubscriptionOverflowError(ServerError):
    """A subscriber fell too far behind; the server ended its subscription.

    Nothing is lost from the memory: subscribe again and catch up with ``range()``.
    """


class RemoteError(ServerError):
    """The server failed in a way that is not one of robolethe's errors (a bug: see its log),
    or does not offer the call (a server older than the client: upgrade it)."""


def _core_classes() -> dict[str, type[RoboletheError]]:
    """Every public error class of the core, by name: the only names a server may send."""
    return {name: cls for name, cls in vars(core_errors).items()
            if isinstance(cls, type) and issubclass(cls, RoboletheError)}


_BY_NAME: dict[str, type[RoboletheError]] = {
    **_core_classes(),
    "AuthenticationError": AuthenticationError,
    "SubscriptionOverflowError": SubscriptionOverflowError,
}

# Most specific class first: isinstance() picks the first match.
_STATUS: list[tuple[type[BaseException], grpc.StatusCode]] = [
    (OutOfOrderError, grpc.StatusCode.FAILED_PRECONDITION),
    (SnapshotError, grpc.StatusCode.INVALID_ARGUMENT),
    (InvalidIDError, grpc.StatusCode.INVALID_ARGUMENT),
    (PolicyError, grpc.StatusCode.INVALID_ARGUMENT),
    (UnknownEntityError, grpc.StatusCode.NOT_FOUND),
    (NotAnLTMError, grpc.StatusCode.FAILED_PRECONDITION),
    (StoreError, grpc.StatusCode.FAILED_PRECONDITION),
    (AuthenticationError, grpc.StatusCode.UNAUTHENTICATED),
    (SubscriptionOverflowError, grpc.StatusCode.RESOURCE_EXHAUSTED),
    (ServerUnavailableError, grpc.StatusCode.UNAVAILABLE),
]


def status_of(error: BaseException) -> grpc.StatusCode:
    """The gRPC status a server answers ``error`` with (``INTERNAL`` for anything unexpected).

    Args:
        error: the exception the memory raised.

    Returns:
        The status code; gRPC clients in other languages can act on it without our metadata.
    """
    for cls, code in _STATUS:
        if isinstance(error, cls):
            return code
    return grpc.StatusCode.INTERNAL


def error_name(error: BaseException) -> str:
    """The class name sent in the ``robolethe-error`` metadata, or ``""`` if not mappable."""
    name = type(error).__name__
    return name if _BY_NAME.get(name) is type(error) else ""


def from_rpc_error(err: grpc.RpcError, where: str) -> RoboletheError:
    """Turn a failed call into the exception the local memory would have raised.

    Args:
        err: the failed call (a ``grpc.Call`` as well as an ``RpcError``).
        where: what was called, for the messages of network errors (``"Vision at host:port"``).

    Returns:
        The exception to raise (the caller raises it ``from err``).
    """
    code = err.code() if hasattr(err, "code") else grpc.StatusCode.UNKNOWN
    details = (err.details() if hasattr(err, "details") else None) or str(err)
    name = ""
    # (key, value) pairs at run time; the stubs type them as an opaque _Metadatum.
    trailing: Any = err.trailing_metadata() if hasattr(err, "trailing_metadata") else None
    for key, value in trailing or ():
        if key == ERROR_KEY:
            name = value if isinstance(value, str) else value.decode()
    cls = _BY_NAME.get(name)
    if cls is not None:
        return cls(f"{where}: {details}" if issubclass(cls, ServerError) else details)
    if code == grpc.StatusCode.UNAUTHENTICATED:
        return AuthenticationError(f"{where}: {details}")
    if code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED,
                grpc.StatusCode.CANCELLED):
        how = "" if code == grpc.StatusCode.UNAVAILABLE else f" ({code.name.lower()})"
        return ServerUnavailableError(f"{where} is unavailable{how}: {details}")
    if code == grpc.StatusCode.UNIMPLEMENTED:
        return RemoteError(f"{where} does not offer this call ({details}): it runs an older "
                           "robolethe than this client; upgrade the server")
    return RemoteError(f"{where} failed ({code.name}): {details}")
