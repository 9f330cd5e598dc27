"""One error class per concern; all derive from :class:`RoboletheError`."""

from __future__ import annotations

__all__ = [
    "DamagedLTMError",
    "InvalidIDError",
    "NotAnLTMError",
    "OutOfOrderError",
    "PolicyError",
    "RoboletheError",
    "SnapshotError",
    "StoreError",
    "UnknownEntityError",
]


class RoboletheError(Exception):
    """Base class of every error robolethe raises on purpose."""


class InvalidIDError(RoboletheError, ValueError):
    """A memory ID is malformed or names the wrong level."""


class SnapshotError(RoboletheError, ValueError):
    """A committed snapshot is invalid (bad fields, types, shapes, values or time)."""


class OutOfOrderError(SnapshotError):
    """A snapshot is not newer than the newest snapshot already held for its entity."""


class PolicyError(RoboletheError, ValueError):
    """A policy file or preset is invalid or unknown."""


class StoreError(RoboletheError):
    """The long-term memory store cannot be opened, read or written."""


class NotAnLTMError(StoreError):
    """A file is not a robolethe long-term memory."""


class DamagedLTMError(StoreError):
    """An LTM file is damaged: SQLite finds it malformed, or a stored row or value cannot be
    read back. The message names the file and how to see what is left of it (``robolethe
    check FILE``) and to salvage that (``robolethe recover FILE -o NEW``).

    Attributes:
        path: the damaged file (``None`` where the raiser could not tell).
        detail: what failed, without the file's name and the advice.
    """

    def __init__(self, message: str, *, path: str | None = None,
                 detail: str | None = None) -> None:
        super().__init__(message)
        self.path = path
        self.detail = message if detail is None else detail


class UnknownEntityError(RoboletheError, KeyError):
    """A query names an entity the memory does not hold."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""
