"""Memory servers: each named memory (``Vision``, ``RobotState``…) as a gRPC server.

``robolethe serve --memory Vision --ltm vision.ltm`` serves one memory and registers its name;
:func:`connect` finds it by name and returns a :class:`RemoteMemory`, which has the commit and
query interface of the in-process :class:`~robolethe.Memory` (plus :meth:`RemoteMemory.subscribe`).
Wire format: :mod:`robolethe.server.wire`; names: :mod:`robolethe.server.registry`; tokens:
:mod:`robolethe.server.auth`.

gRPC is imported on first use of a name below, so that importing a part of this package
(``robolethe.server.cli`` while ``robolethe --help`` is built) stays cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from robolethe.server.client import RemoteMemory, Subscription, connect
    from robolethe.server.errors import (
        AuthenticationError,
        RegistryError,
        RemoteError,
        ServerError,
        ServerUnavailableError,
        SubscriptionOverflowError,
        UnknownMemoryError,
    )
    from robolethe.server.memory_server import MemoryServer
    from robolethe.server.registry import Entry, Registry, default_registry

#: Each public name and the module that defines it.
_HOMES = {
    "RemoteMemory": "robolethe.server.client",
    "Subscription": "robolethe.server.client",
    "connect": "robolethe.server.client",
    "AuthenticationError": "robolethe.server.errors",
    "RegistryError": "robolethe.server.errors",
    "RemoteError": "robolethe.server.errors",
    "ServerError": "robolethe.server.errors",
    "ServerUnavailableError": "robolethe.server.errors",
    "SubscriptionOverflowError": "robolethe.server.errors",
    "UnknownMemoryError": "robolethe.server.errors",
    "MemoryServer": "robolethe.server.memory_server",
    "Entry": "robolethe.server.registry",
    "Registry": "robolethe.server.registry",
    "default_registry": "robolethe.server.registry",
}

__all__ = [
    "AuthenticationError",
    "Entry",
    "MemoryServer",
    "Registry",
    "RegistryError",
    "RemoteError",
    "RemoteMemory",
    "ServerError",
    "ServerUnavailableError",
    "Subscription",
    "SubscriptionOverflowError",
    "UnknownMemoryError",
    "connect",
    "default_registry",
]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from robolethe.extras import import_extra

    return getattr(import_extra(home, "server", f"robolethe.server.{name}"), name)
