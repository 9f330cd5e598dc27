"""The bag commands' outputs: :mod:`robolethe.outputs` and :mod:`robolethe.paths` with
their errors as :class:`~robolethe.io.errors.BagError`."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from robolethe import outputs, paths
from robolethe.io.errors import BagError
from robolethe.outputs import TEMP_PREFIX, clean_leftovers

__all__ = ["TEMP_PREFIX", "atomic_output", "clean_leftovers", "refuse_overlap"]

@contextmanager
def atomic_output(target: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """:func:`robolethe.outputs.atomic_output` for the bag commands.

    Raises:
        BagError: ``target`` exists and ``overwrite`` is off, or its folder is missing.
    """
    with outputs.atomic_output(target, overwrite, error=BagError) as tmp:
        yield tmp


def refuse_overlap(output: str | os.PathLike[str],
                   inputs: Iterable[str | os.PathLike[str]]) -> None:
    """Refuse an output that is one of the inputs (by any name: links, companions), or lies
    inside or holds one: replacing it at the end would destroy what is being read
    (:func:`robolethe.paths.refuse_overlap`).

    Raises:
        BagError: naming both paths.
    """
    try:
        paths.refuse_overlap(output, inputs)
    except paths.OverlapError as err:
        raise BagError(str(err)) from None
