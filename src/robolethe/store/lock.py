"""One writer per LTM: an OS file lock held for the writer's whole lifetime.

SQLite's WAL mode lets any number of readers work beside one writer, but it does not stop a
second *program* from writing: two writers interleaving their own consolidation, or a tool
that replaces the file while a writer still has it open (and leaves the live ``-wal`` beside
a new main file), corrupt it. So every robolethe writer first takes an exclusive
``flock(2)`` on ``<ltm>-lock``, a small file beside the LTM holding the holder's pid.

- The lock is released by the kernel when the holder exits or is killed, so a crash never
  leaves a stale lock. A clean release deletes the ``-lock`` file; one a killed writer left
  is harmless and reused.
- It is per open file: a second writer in the same process is refused as well.
- It is taken on the resolved file: through a symbolic link, or through another mount of
  the same folder (a bind mount), a writer meets the same ``-lock`` file and is refused.
  A file with several hard links is refused to writers altogether (:func:`_refuse_hard_links`):
  SQLite would keep one write-ahead log per name. Not covered: a bind mount of the LTM file
  alone (not its folder), whose ``-lock`` and ``-wal`` then lie in two folders; and another
  machine writing over a network file system.
- Readers (:func:`~robolethe.store.open_ltm`) take no lock and stay concurrent.
- A rollback journal (``<ltm>-journal``) exists only while a writer rewrites a file outside
  WAL mode (:meth:`~robolethe.store.SQLiteWriter.reclaim` changing the page size); one a
  killed writer left is rolled back under this lock by the next reader or writer to open the
  file (:func:`recover_journal`), which finds the file as it was before that rewrite.
- Limits: ``flock`` is advisory (a program that ignores it, e.g. the ``sqlite3`` shell, is
  not stopped), and on NFS it is emulated with byte-range locks whose reliability depends on
  the server; keep live LTMs on a local file system.
"""

from __future__ import annotations

import fcntl
import os
import sqlite3
import stat
from pathlib import Path

from robolethe.errors import StoreError

SUFFIX = "-lock"
#: The rollback journal SQLite keeps beside a file while it rewrites it outside WAL mode.
JOURNAL_SUFFIX = "-journal"


class WriterLockHeld(StoreError):
    """Another writer holds the LTM's writer lock."""


def lock_path(ltm: str | os.PathLike[str]) -> Path:
    """The lock file of an LTM path: beside the file the path resolves to (symbolic links
    followed, as SQLite follows them to name its ``-wal``), so every name of the file that
    goes through links or bind-mounted folders meets the same lock."""
    return Path(os.path.realpath(os.fspath(ltm)) + SUFFIX)


def _refuse_hard_links(ltm: Path) -> None:
    try:
        st = os.stat(ltm)
    except OSError:
        return
    if stat.S_ISREG(st.st_mode) and st.st_nlink > 1:
        raise StoreError(
            f"{ltm} has {st.st_nlink} names (hard links); SQLite names its write-ahead log "
            "after the name a writer opens, so writing through one name corrupts the file "
            "for the others. Write to a copy (cp FILE NEW), or remove the other names")


class WriterLock:
    """An exclusive, non-blocking writer lock on one LTM path.

    Raises (from :meth:`acquire`):
        WriterLockHeld: another writer holds the LTM (naming its pid where known).
        StoreError: the lock file cannot be created.
    """

    def __init__(self, ltm: str | os.PathLike[str]) -> None:
        self.ltm = Path(ltm)
        self.path = lock_path(ltm)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> WriterLock:
        if self._fd is not None:
            return self
        folder = self.path.parent
        if not folder.is_dir():
            raise StoreError(f"{self.ltm}: folder {folder} does not exist")
        _refuse_hard_links(self.ltm)
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as err:
                raise StoreError(f"{self.ltm}: cannot create the writer lock {self.path}: "
                                 f"{err.strerror or err}") from err
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_pid(fd)
                os.close(fd)
                who = f"process {holder}" if holder else "another process"
                if holder == os.getpid():
                    who = "this process (another Memory or writer object)"
                raise WriterLockHeld(f"{self.ltm} is open for writing by {who}; an LTM has one "
                                 "writer at a time (readers may open it with open_ltm)") from None
            except OSError as err:
                os.close(fd)
                raise StoreError(f"{self.ltm}: cannot lock {self.path}: "
                                 f"{err.strerror or err}") from err
            # The holder may have released and deleted the lock file between our open and our
            # flock: then we hold a lock on a file nobody else will look at; try again on
            # the current one.
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            # Delete the file while still holding it: anyone who opened it meanwhile sees,
            # once they get the lock, that it is no longer the file at this path.
            if os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                os.unlink(self.path)
        except OSError:
            pass
        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def __enter__(self) -> WriterLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def recover_journal(ltm: str | os.PathLike[str]) -> None:
    """Roll back a rollback journal that a killed writer left beside an LTM.

    Readers open a file read-only, and SQLite cannot roll a hot journal back through a
    read-only connection ("attempt to write a readonly database"); so a reader first calls
    this. With no journal, or while a writer holds the file (it is mid-rewrite, and readers
    wait for it), it does nothing. Otherwise it takes the writer lock and opens the file
    read-write once: SQLite restores the pages the journal saved (the file as it was when
    the interrupted transaction began) and deletes the journal.

    Raises:
        StoreError: the journal cannot be rolled back (no write access to the file or its
            folder, say); the file is left as it is.
    """
    journal = Path(str(ltm) + JOURNAL_SUFFIX)
    try:
        if journal.stat().st_size == 0:
            return
    except OSError:
        return
    lock = WriterLock(ltm)
    try:
        lock.acquire()
    except WriterLockHeld:
        return  # a live writer owns the journal
    except StoreError as err:
        raise StoreError(f"{ltm}: a write was interrupted and its rollback journal {journal} "
                         f"must be rolled back by a writer, but the writer lock cannot be "
                         f"taken ({err})") from err
    try:
        conn = sqlite3.connect(ltm, isolation_level=None)
        try:
            conn.execute("PRAGMA schema_version").fetchone()  # the first read rolls back
        finally:
            conn.close()
    except sqlite3.Error as err:
        raise StoreError(f"{ltm}: a write was interrupted and its rollback journal "
                         f"{journal} cannot be rolled back: {err}") from err
    finally:
        lock.release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None
