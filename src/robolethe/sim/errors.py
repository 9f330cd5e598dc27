"""The simulator's error class."""

from __future__ import annotations

from robolethe.errors import RoboletheError


class SimError(RoboletheError):
    """The household simulator cannot do what was asked (bad input, missing models, ...)."""
