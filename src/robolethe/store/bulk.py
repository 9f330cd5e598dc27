"""Bulk reads for the offline pass: many stored images decoded in parallel, in batches.

:meth:`~robolethe.store.reader.SQLiteReader.data_arrays` decodes one blob after another on
the calling thread, and in the encoding step of ``sleep`` the network would wait for that
decoding. :func:`decoded_batches`
reads a batch of blobs with one cursor, decodes them on a thread pool (the decoders and
OpenCV's ``resize`` release the GIL, so the threads really run at once), applies a per-frame
``prepare`` step there too (the encoder's resize to its input size), and reads and decodes
the next batch while the caller works on this one. Results and their order are those of
``data_arrays``. PNGs are decoded by imagecodecs (libpng and zlib built for speed, less CPU
than OpenCV's decoder for the same pixels) where it is installed; a frame it cannot decode,
or decodes to another shape or dtype than the field's, goes through the store's codec (which
names a damaged image). Why, and the times: docs/decisions/005_offline_pass_pipeline.md.

:func:`raw_vectors` reads an entity's numeric fields (a pose, a joint vector) as one float64
matrix: a whole column of raw arrays is one ``bytes.join`` and one ``np.frombuffer``, not one
decode per snapshot.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from robolethe.errors import StoreError
from robolethe.ids import IDLike, entity_id
from robolethe.machine import usable_cores
from robolethe.snapshot import FieldSpec
from robolethe.store import codec
from robolethe.store.reader import SQLiteReader

Prepare = Callable[[np.ndarray], np.ndarray]


def decode_workers() -> int:
    """Decoding threads for :func:`decoded_batches` by default: one per usable core. They
    decode at most one batch ahead of the caller, so while the caller works on a batch (an
    encoder) they take only the cores it leaves idle, and all of them while it waits."""
    return usable_cores()


def _png_decoder() -> tuple[Callable[[bytes], np.ndarray],
                            tuple[type[Exception], ...]] | None:
    """imagecodecs' PNG decoder and the errors it raises for bytes that are no PNG it can
    decode, or ``None`` without imagecodecs."""
    try:
        import imagecodecs
    except ImportError:  # pragma: no cover - a dependency; the codec's decoder is the same
        return None
    return imagecodecs.png_decode, (imagecodecs.PngError, ValueError)


def blob_decoder(spec: FieldSpec) -> Callable[[str, Any], Any]:
    """``decode(codec, stored value)`` for one field: :func:`codec.decode`'s result, PNGs
    through imagecodecs where it is installed (see the module's docstring); thread-safe.

    Raises (from ``decode``):
        StoreError: a damaged image, as :func:`codec.decode` raises it.
    """
    png = _png_decoder()
    size, dtype = int(np.prod(spec.shape)), np.dtype(spec.dtype or "u1")

    def decode(codec_name: str, data: Any) -> Any:
        if png is not None and codec_name == "png" and data:
            try:
                fast = png[0](data)
            except png[1]:
                fast = None  # the codec says what is wrong with it
            if fast is not None and fast.dtype == dtype and fast.size == size:
                return fast.reshape(spec.shape)
        return codec.decode(spec, codec_name, data)

    return decode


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

    decode = blob_decoder(spec)

    def decode_one(blob: tuple[str, Any]) -> np.ndarray:
        frame = decode(blob[0], blob[1])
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


def raw_vectors(reader: SQLiteReader, entity: IDLike) -> tuple[np.ndarray, np.ndarray]:
    """``(times, vectors)``: every numeric field of the entity's stored snapshots flattened
    into one float64 row per snapshot, fields in schema order (no numeric field: empty).

    The latent filter's "latents" of an entity without an image encoder, and the budget's
    redundancy features of robot state (``robolethe.offline.evict``), read per column in bulk.
    """
    eid = entity_id(entity)
    schema = reader.schema(eid)
    numeric = [(n, s) for n, s in schema.items() if s.kind in ("array", "int", "float", "bool")]
    if not numeric:
        return np.zeros(0, np.int64), np.zeros((0, 0))
    conn, row = reader._conn(), reader._row(eid)
    sql = ("SELECT s.t, b.codec, b.data FROM snapshots s JOIN blobs b ON b.snapshot = s.id "
           "WHERE s.entity = ? AND b.field = ? ORDER BY s.t")
    columns = []
    times = np.zeros(0, np.int64)
    for name, spec in numeric:
        rows = conn.execute(sql, (row, name)).fetchall()
        times = np.fromiter((r[0] for r in rows), np.int64, len(rows))
        if not rows:
            columns.append(np.zeros((0, 0)))
            continue
        if spec.kind == "array" and all(r[1] == "raw" for r in rows):
            flat = np.frombuffer(b"".join(r[2] for r in rows), dtype=np.dtype(spec.dtype))
            columns.append(flat.reshape(len(rows), -1).astype(np.float64))
        else:  # compressed arrays and scalars, one at a time
            columns.append(np.stack([np.asarray(codec.decode(spec, c, d), np.float64).ravel()
                                     for _, c, d in rows]))
    if not times.size:
        return times, np.zeros((0, 0))
    return times, np.concatenate(columns, axis=1)
