"""The viewer's error class."""

from __future__ import annotations

from robolethe.errors import RoboletheError


class ViewerError(RoboletheError):
    """The viewer cannot show what was asked (an unusable episode folder, a port in use)."""


__all__ = ["ViewerError"]
