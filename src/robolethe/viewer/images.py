"""Pictures for the page: a field's pixels as PNG (full size) or JPEG (thumbnail), cached.

Thumbnails are made on request, one per frame the page asks for (the strip asks only for
the frames around the cursor, ``loading="lazy"``), and kept in a byte-bounded LRU cache
(:class:`ImageCache`), so scrolling back and forth costs nothing. Recall from a latent (the
Deep Episodic Memory's decoder) works for any encoded snapshot, also one whose raw image is
still stored, so the two can be compared.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robolethe.errors import StoreError
from robolethe.store.reader import SQLiteReader

#: Longest side of a thumbnail (pixels).
THUMB_SIDE = 160
#: JPEG quality of thumbnails.
THUMB_QUALITY = 80


def to_display(value: NDArray[Any]) -> NDArray[np.uint8]:
    """Any pixel array as uint8 RGB (grey and depth shown as grey, 16 bit scaled down,
    a float image stretched between its finite minimum and maximum)."""
    img = np.asarray(value)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.dtype == np.uint8:
        out = img
    elif img.dtype == np.uint16:
        out = (img >> 8).astype(np.uint8)
    else:
        f = img.astype(np.float64)
        finite = np.isfinite(f)
        if finite.any():
            lo, hi = float(f[finite].min()), float(f[finite].max())
            scale = 255.0 / (hi - lo) if hi > lo else 0.0
            out = np.where(finite, (f - lo) * scale, 0).clip(0, 255).astype(np.uint8)
        else:
            out = np.zeros(f.shape, np.uint8)
    if out.ndim == 2:
        out = np.repeat(out[:, :, None], 3, axis=2)
    return np.ascontiguousarray(out[:, :, :3])


def encode(rgb: NDArray[np.uint8], thumb: bool) -> bytes:
    """PNG of the full image, or a JPEG thumbnail at most :data:`THUMB_SIDE` wide/high."""
    import cv2

    bgr: NDArray[Any] = np.ascontiguousarray(rgb[:, :, ::-1])
    if thumb:
        h, w = bgr.shape[:2]
        scale = THUMB_SIDE / max(h, w)
        if scale < 1:
            bgr = cv2.resize(bgr, (max(1, round(w * scale)), max(1, round(h * scale))),
                             interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, THUMB_QUALITY])
    else:
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 RGB
        raise ValueError("the image could not be encoded")
    return bytes(buf)


class ImageCache:
    """Encoded pictures by key, least recently used dropped beyond ``max_bytes``."""

    def __init__(self, max_bytes: int = 64 << 20) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[tuple[Any, ...], bytes] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: tuple[Any, ...]) -> bytes | None:
        with self._lock:
            got = self._items.get(key)
            if got is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return got

    def put(self, key: tuple[Any, ...], data: bytes) -> None:
        with self._lock:
            if key in self._items:
                return
            self._items[key] = data
            self._bytes += len(data)
            while self._bytes > self.max_bytes and len(self._items) > 1:
                _, old = self._items.popitem(last=False)
                self._bytes -= len(old)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0


class LatentRecall:
    """Decodes a stored snapshot's latent vector into an image (on request, cached decoders).

    Args:
        reader: the LTM.
    """

    def __init__(self, reader: SQLiteReader) -> None:
        self.reader = reader
        self._decoders: dict[int, Any] = {}
        self._latents: dict[str, tuple[NDArray[np.int64], NDArray[np.float32], int | None]] = {}
        self._lock = threading.Lock()

    def forget_cache(self) -> None:
        with self._lock:
            self._latents.clear()

    def decode(self, entity: str, t: int, shape: tuple[int, ...]) -> NDArray[np.uint8]:
        """The image the decoder makes of the snapshot's latent, at the field's size.

        Raises:
            KeyError: the snapshot has no latent vector.
            StoreError: no decoder can be built for its encoder.
        """
        from robolethe.encoders import load_decoder

        with self._lock:
            got = self._latents.get(entity)
            if got is None:
                got = self.reader.latents(entity)
                self._latents[entity] = got
        times, vectors, encoder_id = got
        i = int(np.searchsorted(times, t))
        if i >= times.size or int(times[i]) != t or encoder_id is None:
            raise KeyError(f"{entity}@{t} has no latent vector")
        with self._lock:
            decoder = self._decoders.get(encoder_id)
            if decoder is None:
                record = next((e for e in self.reader.encoders() if e.id == encoder_id), None)
                if record is None:
                    raise StoreError(f"{self.reader.path} is damaged: its latents name encoder "
                                     f"{encoder_id}, which is not stored")
                decoder = load_decoder(record.kind, self.reader.encoder_weights(encoder_id))
                self._decoders[encoder_id] = decoder
        size = (int(shape[0]), int(shape[1]))
        images = decoder.decode(vectors[i:i + 1], size=size)
        return np.asarray(images[0], np.uint8)


__all__ = ["THUMB_SIDE", "ImageCache", "LatentRecall", "encode", "to_display"]
