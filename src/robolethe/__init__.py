"""robolethe: an episodic long-term memory for robots that forgets on purpose."""

from __future__ import annotations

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
from robolethe.ids import MemoryID
from robolethe.memory import Memory
from robolethe.policy import Policy
from robolethe.server import connect
from robolethe.snapshot import Snapshot
from robolethe.store import open_ltm

__all__ = [
    "InvalidIDError",
    "Memory",
    "MemoryID",
    "NotAnLTMError",
    "OutOfOrderError",
    "Policy",
    "PolicyError",
    "RoboletheError",
    "Snapshot",
    "SnapshotError",
    "StoreError",
    "UnknownEntityError",
    "connect",
    "open_ltm",
]
__version__ = "0.1.0"
