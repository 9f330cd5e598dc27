"""All-or-nothing outputs: write under a temporary name beside the target, rename at the end.

Every file or folder robolethe's bag commands produce goes through :func:`atomic_output`, so
an interrupted or failed run never leaves a half-written bag, LTM or ledger under the name a
user (or a script waiting for it) expects.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from robolethe.io.errors import BagError

#: Prefix of the temporary folders; a crash (kill -9) can leave one behind, safe to delete.
TEMP_PREFIX = ".robolethe-partial-"


@contextmanager
def atomic_output(target: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """Yield a path to write ``target``'s content to; move it into place on success.

    The yielded path lies in a fresh hidden folder in ``target``'s folder (same file system,
    so the final rename is atomic) and has ``target``'s own name, because ROS 2 bag writers
    derive inner file names from it. On any exception the temporary folder is deleted and
    ``target`` is left as it was.

    Args:
        target: the file or folder to produce.
        overwrite: replace an existing ``target`` (only once the new one is complete).

    Yields:
        The path to write to (it does not exist yet).

    Raises:
        BagError: ``target`` exists and ``overwrite`` is off, or its folder is missing.
    """
    target = Path(target)
    if target.exists() and not overwrite:
        raise BagError(f"{target} exists already; choose another name or remove it")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise BagError(f"cannot write {target}: folder {parent} does not exist")
    tmpdir = Path(tempfile.mkdtemp(prefix=TEMP_PREFIX, dir=parent))
    try:
        tmp = tmpdir / target.name
        yield tmp
        if not tmp.exists():
            raise BagError(f"internal error: nothing was written for {target}")
        if target.exists():
            old = tmpdir / (target.name + ".old")
            os.replace(target, old)
        os.replace(tmp, target)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
