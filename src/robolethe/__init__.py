"""robolethe: an episodic long-term memory for robots that forgets on purpose."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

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
from robolethe.snapshot import Snapshot
from robolethe.store import SQLiteReader
from robolethe.store import open_ltm as _open_store
from robolethe.timeline import Timeline

if TYPE_CHECKING:
    from robolethe.server import connect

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
    "Timeline",
    "UnknownEntityError",
    "connect",
    "open_ltm",
]
__version__ = "0.1.0"


def open_ltm(path: str | os.PathLike[str]) -> SQLiteReader:
    """Open an existing LTM read-only; images kept only as latents are recalled (decoded).

    Raises:
        StoreError: no such file; NotAnLTMError: the file is not an LTM.
    """
    from robolethe.encoders import load_decoder

    return _open_store(path, decoder=load_decoder)


def __getattr__(name: str) -> Any:
    # The network client pulls in gRPC: import it on first use of `robolethe.connect`.
    if name == "connect":
        from robolethe.server import connect

        return connect
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
