"""Lossless encoding of snapshot fields into SQLite values.

Images (uint8/uint16, HxW[xC] with C in 1, 3, 4) become PNG: OpenCV's encoder at zlib level 1
with the "up" filter is about 0.6 ms for a rendered 320×240 RGB frame and shrinks it ~15×.
Other arrays are their raw C-order bytes, zlib-compressed when large; dtype and shape come
from the entity's :class:`~robolethe.snapshot.FieldSpec`, so a blob carries no header.
Numbers and strings are stored as SQLite values.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np

from robolethe.errors import StoreError
from robolethe.snapshot import FieldSpec

# OpenCV is imported on the first image, not with the store: `robolethe info` never needs it.
_PNG_PARAMS: list[int] = []
#: Raw arrays at least this large are zlib-compressed (small joint vectors are not worth it).
_ZLIB_MIN_BYTES = 4096


def encode(spec: FieldSpec, value: Any) -> tuple[str, Any]:
    """Encode ``value`` (valid for ``spec``) as ``(codec, sqlite value)``."""
    if spec.kind != "array":
        return spec.kind, int(value) if spec.kind == "bool" else value
    arr = np.ascontiguousarray(value)
    if spec.is_image:
        import cv2

        if not _PNG_PARAMS:
            _PNG_PARAMS[:] = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER,
                              cv2.IMWRITE_PNG_FILTER_UP]
        img = arr
        if img.dtype.byteorder == ">":
            img = img.astype(img.dtype.newbyteorder("="))
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        elif img.ndim == 3:
            # Store a true PNG (RGB order on disk), so the blob opens correctly elsewhere.
            img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR if img.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
        ok, buf = cv2.imencode(".png", img, _PNG_PARAMS)
        if not ok:  # pragma: no cover - OpenCV fails only on unsupported layouts
            raise StoreError(f"PNG encoding failed for {spec.describe()}")
        return "png", buf.tobytes()
    raw = arr.tobytes()
    if len(raw) >= _ZLIB_MIN_BYTES:
        return "zlib", zlib.compress(raw, 1)
    return "raw", raw


def decode(spec: FieldSpec, codec: str, data: Any) -> Any:
    """Inverse of :func:`encode`."""
    if codec == "bool":
        return bool(data)
    if codec == "float":
        # SQLite stores a NaN REAL as NULL; a float field is never NULL otherwise.
        return float("nan") if data is None else data
    if codec in ("int", "str"):
        return data
    if codec == "png":
        import cv2

        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise StoreError("stored PNG is damaged")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB if img.shape[2] == 3 else cv2.COLOR_BGRA2RGBA)
        return img.reshape(spec.shape).astype(np.dtype(spec.dtype), copy=False)
    if codec == "zlib":
        data = zlib.decompress(data)
    elif codec != "raw":
        raise StoreError(f"unknown codec {codec!r}")
    return np.frombuffer(data, dtype=np.dtype(spec.dtype)).reshape(spec.shape).copy()


def stored_size(value: Any) -> int:
    """Bytes a stored SQLite value takes (payload only)."""
    if isinstance(value, bytes):
        return len(value)
    if isinstance(value, str):
        return len(value.encode("utf-8"))
    return 8
