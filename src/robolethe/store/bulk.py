"""Bulk reads for the offline pass: many stored images decoded in parallel, in batches.

:meth:`~robolethe.store.reader.SQLiteReader.data_arrays` decodes one blob after another on
the calling thread; for the encoding step of ``sleep`` over a 512 s episode (15,360 PNGs)
that decoding is half the work. :func:`decoded_batches` reads a batch of blobs with one
cursor, decodes them on a thread pool (OpenCV's ``imdecode`` and ``resize`` release the GIL,
so the threads really run at once), applies a per-frame ``prepare`` step there too (the
encoder's resize to its input size), and reads and decodes the next batch while the caller
works on this one. Results and their order are those of ``data_arrays``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from robolethe.errors import StoreError
from robolethe.ids import IDLike, entity_id
from robolethe.machine import usable_cores
from robolethe.store import codec
from robolethe.store.reader import SQLiteReader

Prepare = Callable[[np.ndarray], np.ndarray]


def decode_workers() -> int:
    """Decoding threads for :func:`decoded_batches` by default: half the usable cores (at
    least 1), so that the caller's own work on a batch (an encoder) has the other half."""
    return max(1, usable_cores() // 2)


def decoded_batches(reader: SQLiteReader, entity: IDLike, field: str, times: Sequence[int],
                    batch_size: int = 256, prepare: Prepare | None = None,
                    workers: int | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``(times, frames)`` batches of one image field at the given stored times, ascending.

    Args:
        reader: the LTM (read through the calling thread's connection).
        entity: the entity.
        field: an image field (PNG, WebP, JPEG or raw array blobs).
        times: the stored times wanted (ns); times without a blob of ``field`` (a frame
            kept only as a latent, or not stored) are skipped, as ``data_arrays`` skips them.
        batch_size: frames per batch (>= 1).
        prepare: applied to every decoded frame on the decoding thread (e.g. a resize); all
            its outputs must share one shape and dtype. ``None`` keeps the decoded frames.
        workers: decoding threads (default :func:`decode_workers`).

    Yields:
        int64 times ``(k,)`` and the frames stacked ``(k, ...)``, ``k <= batch_size``.

    Raises:
        StoreError: a stored image is damaged, or ``prepare`` returned frames of different
            shapes; ``UnknownEntityError`` / ``KeyError`` as the reader raises them.
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    eid = entity_id(entity)
    spec = reader.schema(eid)[field]
    wanted = {int(t) for t in times}
    if not wanted:
        return
    n_workers = decode_workers() if workers is None else max(1, int(workers))

    def decode_one(blob: tuple[str, Any]) -> np.ndarray:
        frame = codec.decode(spec, blob[0], blob[1])
        return frame if prepare is None else prepare(frame)

    def decode_batch(batch_times: list[int], blobs: list[tuple[str, Any]],
                     pool: ThreadPoolExecutor) -> tuple[np.ndarray, np.ndarray]:
        frames = list(pool.map(decode_one, blobs))
        try:
            stacked = np.stack(frames)
        except ValueError as err:
            raise StoreError(f"{eid} field {field!r}: decoded frames differ in shape "
                             f"({err})") from err
        return np.asarray(batch_times, np.int64), stacked

    sql = ("SELECT s.t, b.codec, b.data FROM snapshots s JOIN blobs b ON b.snapshot = s.id "
           "WHERE s.entity = ? AND b.field = ? ORDER BY s.t")
    cursor = reader._conn().execute(sql, (reader._row(eid), field))
    with ThreadPoolExecutor(n_workers, thread_name_prefix="robolethe-decode") as pool, \
            ThreadPoolExecutor(1, thread_name_prefix="robolethe-batch") as batcher:
        pending: Future[tuple[np.ndarray, np.ndarray]] | None = None
        try:
            while True:
                batch_times: list[int] = []
                blobs: list[tuple[str, Any]] = []
                for t, c, data in cursor:
                    if t in wanted:
                        batch_times.append(t)
                        blobs.append((c, data))
                        if len(blobs) >= batch_size:
                            break
                # The next batch is decoded while the caller works on the previous one.
                nxt = batcher.submit(decode_batch, batch_times, blobs, pool) if blobs else None
                if pending is not None:
                    yield pending.result()
                pending = nxt
                if pending is None:
                    return
        finally:
            cursor.close()
            if pending is not None:
                pending.cancel()
