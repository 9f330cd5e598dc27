"""Memory servers: each named memory (``Vision``, ``RobotState``…) as a gRPC server.

``robolethe serve --memory Vision --ltm vision.ltm`` serves one memory and registers its name;
:func:`connect` finds it by name and returns a :class:`RemoteMemory`, which has the commit and
query interface of the in-process :class:`~robolethe.Memory` (plus :meth:`RemoteMemory.subscribe`).
Wire format: :mod:`robolethe.server.wire`; names: :mod:`robolethe.server.registry`; tokens:
:mod:`robolethe.server.auth`.
"""

from __future__ import annotations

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
