"""What every command module shares: how errors end a command, times, output paths, sizes.

Kept import-cheap (click and the standard library only), because every command module
imports it while ``robolethe --help`` is being built.
"""

from __future__ import annotations

import errno
import math
import os
import re
import sys
from pathlib import Path
from typing import Any, NoReturn

import click

from robolethe.units import format_size

__all__ = ["TIME", "TIME_MAX_NS", "FiniteFloat", "OutputPath", "TimeParam", "describe_error",
           "fail", "human_bytes", "output_name_problem", "refuse_outputs_over_inputs"]

#: Exit status of a command that failed with an error (click uses 2 for usage errors too).
ERROR_EXIT = 2

#: Times are stored as SQLite INTEGERs (signed 64 bit): every time lies in [0, 2**63) ns.
TIME_MAX_NS = 2**63 - 1

_TIME = re.compile(r"^\s*([-+]?)([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(ns|us|ms|s|min|h)?\s*$")
_UNIT_NS = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000, "min": 60_000_000_000,
            "h": 3_600_000_000_000}
#: Paths longer than this are shortened in error lines (the start and the end kept).
_SHOW_PATH_CHARS = 120


def _show_path(path: object) -> str:
    text = os.fsdecode(path) if isinstance(path, (str, bytes, os.PathLike)) else str(path)
    if len(text) <= _SHOW_PATH_CHARS:
        return text
    return f"{text[:70]}…{text[-40:]} ({len(text)} characters)"


def _show_value(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else f"{text[:40]}…{text[-10:]} ({len(text) - 2} characters)"


def describe_error(err: BaseException | str) -> str:
    """The text of an error as one line: an :class:`OSError` as ``PATH: reason``."""
    if isinstance(err, OSError) and err.strerror:
        names = [_show_path(n) for n in (err.filename, err.filename2) if n is not None]
        text = f"{' -> '.join(names)}: {err.strerror}" if names else err.strerror
    else:
        text = str(err) or type(err).__name__
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def fail(err: BaseException | str) -> NoReturn:
    """End the command: one line ``error: ...`` on stderr, exit status 2.

    Args:
        err: the error (its text is printed, an :class:`OSError` as ``PATH: reason``) or the
            message itself. A message of several lines is joined into one.
    """
    click.echo(f"error: {describe_error(err)}", err=True)
    sys.exit(ERROR_EXIT)


# click's ParamType is generic only in newer releases (pyproject allows click 8.1).
class TimeParam(click.ParamType):  # type: ignore[type-arg]
    """A time: integer nanoseconds, or a number with a unit (ns, us, ms, s, min, h).

    Every time is finite, not negative and below 2**63 ns (about 292 years), the range the
    store keeps.
    """

    name = "TIME"

    def convert(self, value: object, param: click.Parameter | None,
                ctx: click.Context | None) -> int:
        """The time in integer nanoseconds.

        Raises:
            click.BadParameter: not a time, a unitless number that is not an integer, a
                negative time, or one of 2**63 ns or more.
        """
        if isinstance(value, int) and not isinstance(value, bool):
            return self._in_range(value, str(value), param, ctx)
        m = _TIME.match(str(value))
        if not m:
            self.fail(f"{_show_value(value)} is not a time "
                      "(examples: 1700000000000000000, 12.5s, 300ms)", param, ctx)
        sign, number, unit = m.groups()
        if unit is None:
            if not number.isdigit():
                self.fail(f"{_show_value(value)}: a time without a unit must be integer "
                          "nanoseconds", param, ctx)
            digits = number.lstrip("0")
            if len(digits) > len(str(TIME_MAX_NS)):  # int() refuses > 4300 digits anyway
                self._too_large(value, param, ctx)
            ns = int(digits or "0")
        else:
            scaled = float(number) * _UNIT_NS[unit]
            if not math.isfinite(scaled) or scaled > TIME_MAX_NS:
                self._too_large(value, param, ctx)
            ns = int(round(scaled))
        return self._in_range(-ns if sign == "-" else ns, value, param, ctx)

    def _in_range(self, ns: int, value: object, param: click.Parameter | None,
                  ctx: click.Context | None) -> int:
        if ns < 0:
            self.fail(f"{_show_value(value)}: a time cannot be negative", param, ctx)
        if ns > TIME_MAX_NS:
            self._too_large(value, param, ctx)
        return ns

    def _too_large(self, value: object, param: click.Parameter | None,
                   ctx: click.Context | None) -> NoReturn:
        self.fail(f"{_show_value(value)}: a time must be below 2**63 ns (about 292 years)",
                  param, ctx)


TIME = TimeParam()


def _limit(folder: Path, name: str, default: int) -> int:
    """``pathconf`` of the nearest existing folder at or above ``folder``."""
    here = folder
    while True:
        try:
            if here.is_dir():
                return int(os.pathconf(here, name))
        except (OSError, ValueError):
            return default
        if here.parent == here:
            return default
        here = here.parent


def output_name_problem(path: str | os.PathLike[str], suffix_room: int = 0,
                        folder: bool = False) -> str | None:
    """Why the file system cannot hold ``path`` (plus a suffix the command adds), or None.

    Checks each part of the path against the folder's longest name (usually 255 bytes) and
    the whole against the longest path, so that a command refuses such an output before any
    work instead of failing at the end with ``File name too long``.

    Args:
        path: the output file or folder.
        suffix_room: characters the command appends to the last part (``-wal``, ``.tmp``,
            ``.ledger.csv``).
        folder: ``path`` is a folder; ``suffix_room`` is then the length of the names written
            in it, counted against the longest path only.
    """
    if os.fspath(path) in ("", b""):
        return "an empty name is not a file name"
    p = Path(path)
    try:
        parts = [os.fsencode(part) for part in p.parts]
        whole = os.fsencode(str(p.absolute()))
    except (UnicodeError, ValueError) as err:
        return f"{_show_path(path)!r} is not a usable file name ({err})"
    name_max = _limit(p.absolute().parent, "PC_NAME_MAX", 255)
    for i, part in enumerate(parts):
        room = suffix_room if i == len(parts) - 1 and not folder else 0
        if len(part) + room > name_max:
            extra = f" (robolethe adds up to {room} characters to it)" if room else ""
            return (f"{_show_path(path)}: {os.strerror(errno.ENAMETOOLONG)}: a name of "
                    f"{len(part)} bytes{extra}, at most {name_max} fit here")
    path_max = _limit(p.absolute().parent, "PC_PATH_MAX", 4096)
    if len(whole) + suffix_room >= path_max:
        return (f"{_show_path(path)}: {os.strerror(errno.ENAMETOOLONG)}: the path has "
                f"{len(whole)} bytes, at most {path_max - 1 - suffix_room} fit here")
    return None


class FiniteFloat(click.FloatRange):
    """A :class:`click.FloatRange` that also refuses nan and ±inf (FloatRange lets nan by)."""

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> Any:
        """The number, as :class:`click.FloatRange` converts it.

        Raises:
            click.BadParameter: not a number, out of range, or not finite.
        """
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{_show_value(value)} is not a finite number", param, ctx)
        return number


class OutputPath(click.Path):
    """A :class:`click.Path` for something a command writes: its name must fit the file system.

    Args:
        suffix_room: characters the command appends to the last part (see
            :func:`output_name_problem`); for a folder (``file_okay=False``), the length of
            the names written in it, counted against the longest path only.
        **kwargs: as for :class:`click.Path`.
    """

    def __init__(self, suffix_room: int = 16, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.suffix_room = suffix_room

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> Any:
        """The path, as :class:`click.Path` converts it.

        Raises:
            click.BadParameter: as :class:`click.Path`, or the name is too long to create.
        """
        converted = super().convert(value, param, ctx)
        problem = output_name_problem(os.fsdecode(converted), self.suffix_room,
                                      folder=not self.file_okay)
        if problem:
            self.fail(problem, param, ctx)
        return converted


#: A byte count for people, in the units every command and policy uses: the one formatter,
#: :func:`robolethe.units.format_size` (``512 B``, ``3.5 kB``, ``1.2 GB``; powers of 1000).
human_bytes = format_size


def describe_value(value: Any) -> str:
    """A field's value in one short line: a small array in full, a large one as its dtype,
    shape and range, anything else as its repr."""
    import numpy as np

    if isinstance(value, np.ndarray):
        if value.size <= 8:
            return np.array2string(value, precision=4, separator=", ")
        return (f"{value.dtype.name}{list(value.shape)} min={value.min():.4g} "
                f"max={value.max():.4g} mean={value.mean():.4g}")
    return repr(value)


#: Options that name folders a command reads as data (episode folders): an output inside one
#: is refused like one inside a positional input folder. Other folder options (a registry,
#: a cache) are places where the command may write.
_DATA_FOLDER_OPTIONS = frozenset({"episode", "train_eps", "test_eps"})


def _values(value: Any) -> list[str]:
    items = value if isinstance(value, (tuple, list)) else (value,)
    return [os.fsdecode(v) for v in items if isinstance(v, (str, bytes, os.PathLike)) and v]


def refuse_outputs_over_inputs(ctx: click.Context) -> None:
    """End the command before any work if one of its outputs would destroy one of its inputs.

    Outputs are the parameters of type :class:`OutputPath`. Inputs are every other parameter
    whose value names an existing file or folder (a recording, an LTM, a policy or map
    file, an encoder). An output that is an input by any name (symbolic link, hard link, an
    SQLite companion such as ``-wal``), or lies inside an input folder given as an argument
    or as an episode option, is refused with one ``error:`` line, whatever ``--overwrite``
    says (:func:`robolethe.paths.overlap_problem`).
    """
    from robolethe.paths import overlap_problem

    outputs: list[tuple[str, str]] = []
    inputs: list[tuple[str, bool]] = []
    for param in ctx.command.params:
        name = param.name or ""
        values = _values(ctx.params.get(name))
        if isinstance(param.type, OutputPath):
            outputs += [(v, name) for v in values]
            continue
        data_folder = isinstance(param, click.Argument) or name in _DATA_FOLDER_OPTIONS
        inputs += [(v, data_folder) for v in values if os.path.lexists(v)]
    for out, _ in outputs:
        for src, data_folder in inputs:
            problem = overlap_problem(out, src, inside=data_folder)
            if problem:
                fail(f"{problem}; write the output elsewhere (an output never replaces "
                     "what the command reads, whatever --overwrite says)")
