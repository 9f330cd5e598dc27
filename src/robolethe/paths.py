"""Which paths name the same file: outputs that would destroy an input are refused.

A command that writes OUT while it reads IN must never replace, truncate or write inside IN,
whatever name each is given by: the same path spelled differently, a symbolic link, a hard
link (the same inode under two names) or a bind mount (the same inode under two mount points).
An LTM is more than its main file: SQLite keeps a write-ahead log (``-wal``), its index
(``-shm``) and during a rewrite a rollback journal (``-journal``) beside it, and robolethe
keeps its writer lock (``-lock``); writing any of these destroys the LTM just as well.

Standard library only, so every layer (the CLI included) may use it.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path

__all__ = ["COMPANION_SUFFIXES", "OverlapError", "overlap_problem", "refuse_overlap",
           "resolved", "same_file"]

#: Files SQLite and robolethe keep beside an LTM under its name plus one of these suffixes.
COMPANION_SUFFIXES = ("-wal", "-shm", "-journal", "-lock")

PathLike = str | os.PathLike[str]


class OverlapError(ValueError):
    """An output names one of the command's inputs (or a file or folder beside or within it).

    A :class:`ValueError` so that library callers can catch it without importing robolethe's
    error classes; the layers that raise their own errors wrap it.
    """


def _real(path: PathLike) -> str:
    return os.path.realpath(os.fspath(path))


def _stat(path: str) -> os.stat_result | None:
    try:
        return os.stat(path)
    except (OSError, ValueError):
        return None


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` name one file: the same resolved path (symbolic links
    followed), or, where both exist, the same device and inode (hard links, bind mounts)."""
    ra, rb = _real(a), _real(b)
    if ra == rb:
        return True
    sa, sb = _stat(ra), _stat(rb)
    return sa is not None and sb is not None and (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def _with_companions(path: PathLike) -> Iterator[str]:
    text = os.fspath(path)
    yield text
    for suffix in COMPANION_SUFFIXES:
        yield text + suffix
    # The companions are named after the resolved main file (SQLite follows links).
    real = _real(text)
    if real != os.path.abspath(text):
        for suffix in COMPANION_SUFFIXES:
            yield real + suffix


def _inside(child: str, folder: str) -> bool:
    return child != folder and child.startswith(folder.rstrip(os.sep) + os.sep)


def _inside_by_inode(child: str, folder: str) -> bool:
    """``child`` lies in ``folder`` reached by another name (a bind mount, a linked folder):
    some folder above the resolved ``child`` is the same inode as ``folder``."""
    target = _stat(folder)
    if target is None or not os.path.isdir(folder):
        return False
    here = os.path.dirname(child)
    while True:
        st = _stat(here)
        if st is not None and (st.st_dev, st.st_ino) == (target.st_dev, target.st_ino):
            return True
        parent = os.path.dirname(here)
        if parent == here:
            return False
        here = parent


def overlap_problem(output: PathLike, source: PathLike, *, inside: bool = True) -> str | None:
    """Why writing ``output`` would destroy or change ``source``, or None.

    Args:
        output: a file or folder a command writes (it need not exist yet).
        source: a file or folder the command reads.
        inside: also refuse an output within a source folder (and a source within an
            output folder, which replacing the output would delete).

    Returns:
        One line naming both paths, or None when they are apart.
    """
    out_text, src_text = os.fspath(output), os.fspath(source)
    for o in _with_companions(out_text):
        for s in _with_companions(src_text):
            if same_file(o, s):
                if o == out_text and s == src_text:
                    return (f"the output {out_text} would replace the input {src_text} "
                            "(the same file)")
                return (f"the output {out_text} would replace {s}, part of the input "
                        f"{src_text}")
    out_real, src_real = _real(out_text), _real(src_text)
    if inside:
        if _inside(out_real, src_real) or _inside_by_inode(out_real, src_real):
            return f"the output {out_text} would be written inside the input folder {src_text}"
        if _inside(src_real, out_real) or (os.path.isdir(out_real)
                                           and _inside_by_inode(src_real, out_real)):
            return f"the output {out_text} would replace the folder holding the input {src_text}"
        if os.path.isdir(src_real) and _stat(out_real) is not None:
            try:
                names = os.listdir(src_real)
            except OSError:
                names = []
            for name in names:
                if same_file(out_real, os.path.join(src_real, name)):
                    return (f"the output {out_text} would replace {name} of the input folder "
                            f"{src_text} (a hard link to it)")
    return None


def refuse_overlap(output: PathLike, inputs: Iterable[PathLike], *, inside: bool = True) -> None:
    """Raise :class:`OverlapError` if writing ``output`` would destroy any of ``inputs``.

    See :func:`overlap_problem` for what counts; ``--overwrite`` never lifts it.

    Raises:
        OverlapError: naming the output and the input, with the advice to write elsewhere.
    """
    for item in inputs:
        problem = overlap_problem(output, item, inside=inside)
        if problem:
            raise OverlapError(f"{problem}; write the output elsewhere (an output never "
                               "replaces what the command reads)")


def resolved(path: PathLike) -> Path:
    """``path`` with every symbolic link followed (the file a write through it reaches)."""
    return Path(_real(path))
