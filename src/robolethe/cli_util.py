"""What every command module shares: how errors end a command, time options, byte sizes.

Kept import-cheap (click and the standard library only), because every command module
imports it while ``robolethe --help`` is being built.
"""

from __future__ import annotations

import re
import sys
from typing import NoReturn

import click

__all__ = ["TIME", "TimeParam", "fail", "human_bytes"]

#: Exit status of a command that failed with an error (click uses 2 for usage errors too).
ERROR_EXIT = 2

_TIME = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(ns|us|ms|s|min|h)?\s*$")
_UNIT_NS = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000, "min": 60_000_000_000,
            "h": 3_600_000_000_000}


def fail(err: Exception | str) -> NoReturn:
    """End the command: one line ``error: ...`` on stderr, exit status 2.

    Args:
        err: the error (its text is printed) or the message itself.
    """
    click.echo(f"error: {err}", err=True)
    sys.exit(ERROR_EXIT)


# click's ParamType is generic only in newer releases (pyproject allows click 8.1).
class TimeParam(click.ParamType):  # type: ignore[type-arg]
    """A time: integer nanoseconds, or a number with a unit (ns, us, ms, s, min, h)."""

    name = "TIME"

    def convert(self, value: object, param: click.Parameter | None,
                ctx: click.Context | None) -> int:
        """The time in integer nanoseconds.

        Raises:
            click.BadParameter: not a time, or a unitless number that is not an integer.
        """
        if isinstance(value, int):
            return value
        m = _TIME.match(str(value))
        if not m:
            self.fail(f"{value!r} is not a time (examples: 1700000000000000000, 12.5s, 300ms)",
                      param, ctx)
        number, unit = m.groups()
        if unit is None:
            if not number.isdigit():
                self.fail(f"{value!r}: a time without a unit must be integer nanoseconds",
                          param, ctx)
            return int(number)
        return int(round(float(number) * _UNIT_NS[unit]))


TIME = TimeParam()


def human_bytes(n: float) -> str:
    """A byte count for people: ``512 B``, ``3.4 KB``, ``1.2 GB`` (powers of 1024)."""
    for unit in ("B", "KB", "MB"):
        if abs(n) < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GB"
