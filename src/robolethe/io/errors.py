"""Errors of the bag layer: one class a user sees for every bag problem, the cause kept."""

from __future__ import annotations

from robolethe.errors import RoboletheError


class BagError(RoboletheError):
    """A bag cannot be read or written (missing, truncated, corrupt, unsupported)."""


class MapError(BagError, ValueError):
    """A topic map file is invalid, or names a topic or frame in a way that cannot work."""
