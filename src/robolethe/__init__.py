"""robolethe: an episodic long-term memory for robots that forgets on purpose.

The public names below resolve on first use, so ``import robolethe`` (and ``robolethe
--help``) costs nothing until a name is used: NumPy, OpenCV, PyTorch and gRPC load with the
part of the library that needs them. ``pip install robolethe`` installs the core; PyTorch,
the simulator, gRPC, the viewer and the fleet store come with extras
(:mod:`robolethe.extras`), and a name that needs a missing one says which to install.
"""

from __future__ import annotations

import importlib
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

if TYPE_CHECKING:
    from robolethe.ids import MemoryID
    from robolethe.memory import Memory
    from robolethe.policy import Policy
    from robolethe.server import connect
    from robolethe.snapshot import Snapshot
    from robolethe.store import SQLiteReader
    from robolethe.timeline import Timeline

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
#: The one place the version is set (pyproject.toml reads it; CHANGELOG.md says how it moves:
#: between releases it is the next release with ``.dev0``).
__version__ = "0.2.0.dev0"

#: Where each lazily resolved public name lives.
_HOMES = {
    "Memory": "robolethe.memory",
    "MemoryID": "robolethe.ids",
    "Policy": "robolethe.policy",
    "Snapshot": "robolethe.snapshot",
    "Timeline": "robolethe.timeline",
    "connect": "robolethe.server",
}
#: The extra a lazily resolved public name needs beyond the core (gRPC for the client).
_EXTRAS = {"connect": "server"}


def open_ltm(path: str | os.PathLike[str]) -> SQLiteReader:
    """Open an existing LTM read-only; images kept only as latents are recalled (decoded).

    Raises:
        StoreError: no such file; NotAnLTMError: the file is not an LTM.
    """
    from robolethe.recall import open_ltm as open_recalling

    return open_recalling(path)


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    if name in _EXTRAS:
        from robolethe.extras import require

        require(_EXTRAS[name], f"robolethe.{name}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value  # resolve once
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
