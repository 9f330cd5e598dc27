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
from robolethe.snapshot import Snapshot

__all__ = [
    "InvalidIDError",
    "MemoryID",
    "NotAnLTMError",
    "OutOfOrderError",
    "PolicyError",
    "RoboletheError",
    "Snapshot",
    "SnapshotError",
    "StoreError",
    "UnknownEntityError",
]
__version__ = "0.1.0"
