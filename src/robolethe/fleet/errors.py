"""The fleet layer's one error class, and the check that its extra is installed."""

from __future__ import annotations

from robolethe.errors import RoboletheError

__all__ = ["FleetError", "require_extra"]


class FleetError(RoboletheError):
    """A fleet store, a publish or a Ray run failed (the cause is kept as ``__cause__``)."""


def require_extra() -> None:
    """Raise :class:`FleetError` naming the install command if the ``fleet`` extra is missing.

    Raises:
        FleetError: ``lance`` (pylance) or ``pyarrow`` cannot be imported.
    """
    try:
        import lance  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError as err:
        raise FleetError(f"the fleet store needs the fleet extra ({err}): "
                         "pip install 'robolethe[fleet]'") from err
