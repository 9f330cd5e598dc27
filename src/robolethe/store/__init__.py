"""The long-term memory on disk: one SQLite file per LTM, a reader and a writer.

- :func:`open_ltm` → :class:`SQLiteReader`: queries only, any number at once.
- :class:`SQLiteWriter`: the one writer of a file (an OS lock enforces it); used by
  :class:`~robolethe.Memory` and the offline pass.
- :mod:`.base`: the records both speak and the decoder protocol the reader is given.

Both implement :class:`robolethe.timeline.Timeline`, the interface every memory shares.
"""

from robolethe.store.base import (
    Decoder,
    DecoderFactory,
    EncoderRecord,
    EntityInfo,
    LedgerRow,
    PendingWrite,
)
from robolethe.store.reader import SQLiteReader, open_ltm
from robolethe.store.writer import (
    SQLiteWriter,
    copy_ltm,
    exclusive,
    open_writer,
    remove_ltm,
    settle,
)

__all__ = [
    "Decoder",
    "DecoderFactory",
    "EncoderRecord",
    "EntityInfo",
    "LedgerRow",
    "PendingWrite",
    "SQLiteReader",
    "SQLiteWriter",
    "copy_ltm",
    "exclusive",
    "open_ltm",
    "open_writer",
    "remove_ltm",
    "settle",
]
