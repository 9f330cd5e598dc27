"""Errors of a damaged file, told apart from others and raised as one error naming the file.

SQLite reports a damaged file as ``sqlite3.DatabaseError`` ("database disk image is
malformed", "file is not a database"), and Python's module adds its own failures reading what
SQLite hands back: ``OperationalError: Could not decode to UTF-8 column …`` for a text value
whose bytes changed, and even a ``UnicodeDecodeError`` while it builds the message of an
error that quotes a damaged name. :func:`is_damage` recognises all of them (and only them:
a locked, full or read-only file is an ``OperationalError`` of its own, not damage), and
:func:`damaged` turns one into a :class:`~robolethe.errors.DamagedLTMError` whose message
names the file and what to do about it. :func:`guarded` does both for a store method.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import os
import shlex
import sqlite3
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NoReturn, TypeVar, cast

from robolethe.errors import DamagedLTMError, NotAnLTMError, StoreError

#: The first 16 bytes of every SQLite database file.
SQLITE_HEADER = b"SQLite format 3\x00"

F = TypeVar("F", bound=Callable[..., Any])


def is_damage(err: BaseException | None) -> bool:
    """Whether ``err`` says the file's bytes are not what SQLite or the store wrote.

    ``sqlite3.DatabaseError`` itself (not a subclass) is what SQLite's ``SQLITE_CORRUPT`` and
    ``SQLITE_NOTADB`` become; its subclasses are other failures (``OperationalError``: busy,
    locked, I/O, full; ``IntegrityError``: a constraint), except a text value that is not
    UTF-8 any more. A :class:`DamagedLTMError`, or a store error caused by damage, is damage
    too; a :class:`NotAnLTMError` (a file that is not an SQLite file at all, or another
    program's database) is not.
    """
    if err is None or isinstance(err, NotAnLTMError):  # a file that is no LTM at all
        return False
    if isinstance(err, DamagedLTMError):
        return True
    if type(err) is sqlite3.DatabaseError or isinstance(err, UnicodeDecodeError):
        return True
    if isinstance(err, sqlite3.OperationalError):
        return "could not decode to utf-8" in str(err).lower()
    if isinstance(err, StoreError):
        return is_damage(err.__cause__)
    return False


def hint(path: str | os.PathLike[str]) -> str:
    """What to run about a damaged file at ``path``."""
    name = shlex.quote(os.fspath(path))
    return (f"run `robolethe check {name}` to see what is still readable and "
            f"`robolethe recover {name} -o NEW` to copy it into a new LTM")


def damaged(path: str | os.PathLike[str], detail: BaseException | str) -> DamagedLTMError:
    """The error for a damaged file: ``PATH is damaged (DETAIL); run …``.

    Args:
        path: the LTM file.
        detail: what failed (an error's text, or a sentence such as "entity row 2 has an
            unreadable schema").
    """
    text = " ".join(str(detail).split()) or type(detail).__name__
    for prefix in (f"{os.fspath(path)}: ", f"{os.fspath(path)} "):
        if text.startswith(prefix):  # a store error that named the file already
            text = text[len(prefix):]
            break
    return DamagedLTMError(f"{os.fspath(path)} is damaged ({text}); {hint(path)}",
                           path=os.fspath(path), detail=text)


def has_sqlite_header(path: str | os.PathLike[str]) -> bool:
    """Whether the file starts as an SQLite database does (its first page is not destroyed)."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(SQLITE_HEADER)) == SQLITE_HEADER
    except OSError:
        return False


def translate(path: str | os.PathLike[str], err: BaseException) -> BaseException:
    """``err`` as a :class:`DamagedLTMError` naming ``path`` if it is damage (one that
    names the file already stays as it is); else ``err`` itself."""
    if isinstance(err, DamagedLTMError) and err.path is not None:
        return err  # made by damaged(): names its file and what to do
    if not is_damage(err):
        return err
    return damaged(path, err)


#: What a read of a damaged file can raise (see :func:`is_damage`).
_READ_ERRORS = (sqlite3.DatabaseError, UnicodeDecodeError, StoreError)


def _reraise(path: str | os.PathLike[str], err: BaseException) -> NoReturn:
    """Raise ``err`` as :func:`translate` has it: as itself, or as the damage naming
    ``path`` chained to it."""
    new = translate(path, err)
    if new is err:
        raise err
    raise new from err


def guarded(method: F) -> F:
    """Decorate a method of an object with a ``path``: an error of a damaged file that
    leaves it (also from a generator method, while it is iterated) is raised as a
    :class:`DamagedLTMError` naming ``self.path``, chained to the original (``from``)."""
    if inspect.isgeneratorfunction(method):
        @functools.wraps(method)
        def gen(self: Any, *args: Any, **kwargs: Any) -> Iterator[Any]:
            try:
                yield from method(self, *args, **kwargs)
            except _READ_ERRORS as err:
                _reraise(self.path, err)
        return cast(F, gen)

    @functools.wraps(method)
    def call(self: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return method(self, *args, **kwargs)
        except _READ_ERRORS as err:
            _reraise(self.path, err)
    return cast(F, call)


@contextlib.contextmanager
def naming(path: str | os.PathLike[str]) -> Iterator[None]:
    """Within the block, an error of a damaged file (raised by code that reads the store's
    connection itself) is raised as a :class:`DamagedLTMError` naming ``path``."""
    try:
        yield
    except _READ_ERRORS as err:
        _reraise(path, err)


def connection_path(conn: sqlite3.Connection) -> str:
    """The file of a connection's main database (``"LTM"`` if SQLite cannot say)."""
    try:
        for _, name, file in conn.execute("PRAGMA database_list"):
            if name == "main" and file:
                return str(Path(file))
    except sqlite3.Error:
        pass
    return "LTM"


__all__ = ["SQLITE_HEADER", "connection_path", "damaged", "guarded", "has_sqlite_header",
           "hint", "is_damage", "naming", "translate"]
