"""All-or-nothing outputs: write under a temporary name beside the target, rename at the end.

Every file or folder robolethe produces (bags, LTMs, a recovered LTM, reports) goes through
:func:`atomic_output`, so an interrupted or failed run never leaves a half-written file under
the name a user (or a script waiting for it) expects. Each layer raises its own error class
(``error=``): the bag commands a ``BagError`` (:mod:`robolethe.io.atomic`), the store a
``StoreError``.

Standard library only (and :mod:`robolethe.paths`), so every layer may use it.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from robolethe import paths

__all__ = ["TEMP_PREFIX", "OutputError", "atomic_output", "clean_leftovers"]


class OutputError(OSError):
    """An output cannot be written where it was asked for."""


#: Prefix of the temporary folders: ``.robolethe-partial-<pid>-<random>``. A crash (kill -9)
#: can leave one behind; the next run in that folder removes those of dead processes.
TEMP_PREFIX = ".robolethe-partial-"

log = logging.getLogger("robolethe")


@contextmanager
def atomic_output(target: str | os.PathLike[str], overwrite: bool = False, *,
                  error: Callable[[str], Exception] = OutputError) -> Iterator[Path]:
    """Yield a path to write ``target``'s content to; move it into place on success.

    The yielded path lies in a fresh hidden folder in ``target``'s folder (same file system,
    so the final rename is atomic) and has ``target``'s own name, because ROS 2 bag writers
    derive inner file names from it. On any exception the temporary folder is deleted and
    ``target`` is left as it was.

    Args:
        target: the file or folder to produce.
        overwrite: replace an existing ``target`` (only once the new one is complete).
            A ``target`` that is a symbolic link is followed: the file it names is
            replaced and the link is kept.

    Yields:
        The path to write to (it does not exist yet).

    Raises:
        error: (the given class, :class:`OutputError` by default) ``target`` exists and
            ``overwrite`` is off, its folder is missing, an SQLite write-ahead log lies
            beside it, or nothing was written.
    """
    # Through a symbolic link the file it points to is written, and the link stays.
    target = paths.resolved(target) if Path(target).is_symlink() else Path(target)
    if target.exists() and not overwrite:
        raise error(f"{target} exists already; choose another name or remove it")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise error(f"cannot write {target}: folder {parent} does not exist")
    wal = Path(str(target) + "-wal")
    if wal.exists() and wal.stat().st_size > 0:
        # Replacing the main file would leave this log to be replayed onto the new one.
        raise error(f"cannot replace {target}: an SQLite write-ahead log ({wal.name}) lies "
                       "beside it (a writer has it open, or was killed)")
    clean_leftovers(parent)
    try:
        tmpdir = Path(tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-", dir=parent))
    except OSError as err:
        raise error(f"cannot write {target}: {err.strerror or err}") from err
    try:
        tmp = tmpdir / target.name
        yield tmp
        if not tmp.exists():
            raise error(f"internal error: nothing was written for {target}")
        if target.exists():
            old = tmpdir / (target.name + ".old")
            os.replace(target, old)
        os.replace(tmp, target)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def clean_leftovers(folder: Path) -> list[Path]:
    """Remove the temporary folders that killed runs left in ``folder``; returns them.

    A folder whose process still runs is left alone; one of an unknown process (an older
    name without a pid) is reported, not removed.
    """
    removed: list[Path] = []
    try:
        entries = [p for p in folder.iterdir() if p.name.startswith(TEMP_PREFIX) and p.is_dir()]
    except OSError:
        return removed
    for path in entries:
        pid_text = path.name[len(TEMP_PREFIX):].split("-", 1)[0]
        if not pid_text.isdigit():
            log.warning("%s is left from an interrupted robolethe run; it is safe to delete", path)
            continue
        if _alive(int(pid_text)):
            continue
        shutil.rmtree(path, ignore_errors=True)
        if not path.exists():
            removed.append(path)
            log.warning("removed %s, left by an interrupted robolethe run (pid %s)", path,
                        pid_text)
    return removed


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
