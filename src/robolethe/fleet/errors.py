"""The fleet layer's error classes, and the check that its extra is installed."""

from __future__ import annotations

from robolethe.errors import RoboletheError
from robolethe.extras import MissingExtraError, missing_extras

__all__ = ["FleetError", "FleetExtraError", "require_extra"]


class FleetError(RoboletheError):
    """A fleet store, a publish or a Ray run failed (the cause is kept as ``__cause__``)."""


class FleetExtraError(MissingExtraError, FleetError):
    """The ``fleet`` extra (Lance, PyArrow, Ray, boto3) is not installed: both a
    :class:`~robolethe.extras.MissingExtraError` and a :class:`FleetError`."""


def require_extra(what: str = "the fleet store") -> None:
    """Raise :class:`FleetExtraError` naming the install command if the ``fleet`` extra is
    missing.

    Args:
        what: the feature that needs it, for the message.

    Raises:
        FleetExtraError: ``lance`` (pylance), ``pyarrow``, ``ray`` or ``boto3`` cannot be
            found.
    """
    if missing_extras(["fleet"]):
        raise FleetExtraError("fleet", what)
