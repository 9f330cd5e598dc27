"""Encoding of snapshot fields into SQLite values, and the fidelity tier each codec gives.

Images (uint8/uint16, HxW[xC] with C in 1, 3, 4) are stored as images:

=================  ======  =======================================================
codec              tier    what it is
=================  ======  =======================================================
``png``            raw     true PNG (RGB order), OpenCV zlib level 1, "up" filter:
                           what consolidation writes
``webp-lossless``  raw     lossless WebP, 8-bit only: smaller than ``png`` but much
                           slower to encode, so ``sleep`` writes it (the tiers step),
                           not the robot's consolidation thread
``webp``           lossy   lossy WebP at a quality (1–100), 8-bit
``jpeg``           lossy   baseline JPEG at a quality (1–100), 8-bit grey or RGB;
                           also what a JPEG ``CompressedImage`` arrived as
=================  ======  =======================================================

Why PNG online and lossless WebP only at sleep, with the sizes and times measured:
docs/decisions/001_png_online_webp_at_sleep.md.

A field kept only as a latent vector has no blob at all (tier ``latent``); one forgotten has
no snapshot. Other arrays are their raw C-order bytes, zlib-compressed when large; dtype and
shape come from the entity's :class:`~robolethe.snapshot.FieldSpec`, so a blob carries no
header. Numbers and strings are stored as SQLite values (tier ``raw``).

An image that arrived compressed (a ``sensor_msgs/CompressedImage``) is committed as a
:class:`Compressed` array: the decoded pixels the filters judge, carrying the bytes they were
decoded from. :func:`encode` stores those bytes as they came (JPEG: tier ``lossy``), so a
compressed stream does not grow in the memory and exports byte for byte.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np

from robolethe.errors import StoreError
from robolethe.snapshot import FieldSpec

#: Fidelity tiers, best first. ``raw``: the recorded value, losslessly; ``lossy``: a lossy
#: image codec's version of it; ``latent``: decoded from the stored encoder's latent vector.
#: Below the last tier a snapshot is forgotten (deleted).
TIERS = ("raw", "lossy", "latent")
#: Image codecs by tier (the values of ``blobs.codec``).
LOSSLESS_IMAGE_CODECS = ("png", "webp-lossless")
LOSSY_CODECS = ("webp", "jpeg")
_SCALAR_CODECS = ("int", "float", "bool", "str")
#: The tier of every codec a blob may name.
CODEC_TIERS: dict[str, str] = {
    **dict.fromkeys((*LOSSLESS_IMAGE_CODECS, "zlib", "raw", *_SCALAR_CODECS), "raw"),
    **dict.fromkeys(LOSSY_CODECS, "lossy"),
}
#: Lossless image codec a sleep's tiers step rewrites raw 8-bit images to (the smaller of
#: the two); 16-bit images stay PNG.
RAW_IMAGE_CODEC = "webp-lossless"
DEFAULT_QUALITY = 80

# OpenCV is imported on the first image, not with the store: `robolethe info` never needs it.
_PNG_PARAMS: list[int] = []
#: Raw arrays at least this large are zlib-compressed (small joint vectors are not worth it).
_ZLIB_MIN_BYTES = 4096
_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def tier_of(codec: str) -> str:
    """The fidelity tier of a stored codec.

    Raises:
        StoreError: the codec is unknown (a damaged file, or one from a newer robolethe).
    """
    try:
        return CODEC_TIERS[codec]
    except KeyError:
        raise StoreError(f"unknown codec {codec!r}") from None


class Compressed(np.ndarray):
    """Decoded image pixels that carry the compressed bytes they were decoded from.

    Made by :func:`with_original`; read-only, so the pixels cannot drift from the bytes.
    Arrays derived from one (slices, arithmetic) are plain pixels again: they carry nothing.
    """

    original: tuple[str, bytes] | None

    def __array_finalize__(self, obj: Any) -> None:
        self.original = None


def with_original(pixels: np.ndarray, data: bytes) -> np.ndarray:
    """``pixels`` marked with the JPEG or PNG ``data`` they were decoded from.

    Returns ``pixels`` unchanged when ``data`` is neither JPEG nor PNG, or when decoding it
    could not give exactly these pixels' layout back (a PNG with alpha whose alpha was
    dropped), so the bytes stored are always the bytes of these pixels.
    """
    codec = sniff(data)
    if codec is None or pixels.dtype.kind != "u" or pixels.ndim not in (2, 3):
        return pixels
    if codec == "png":
        colour_type = data[25] if len(data) > 25 else -1
        bit_depth = data[24] if len(data) > 24 else -1
        if colour_type in (4, 6):  # grey + alpha, RGBA: alpha dropped on the way in
            return pixels
        if (bit_depth == 16) != (pixels.dtype == np.uint16):
            return pixels
    elif pixels.dtype != np.uint8:
        return pixels
    out = np.ascontiguousarray(pixels).view(Compressed)
    out.original = (codec, bytes(data))
    out.flags.writeable = False
    return out


def original_of(value: Any) -> tuple[str, bytes] | None:
    """``(codec, bytes)`` a :class:`Compressed` value was decoded from, else ``None``."""
    return value.original if isinstance(value, Compressed) else None


def sniff(data: bytes) -> str | None:
    """``"jpeg"`` or ``"png"`` by the data's magic bytes, else ``None``."""
    head = bytes(data[:8])
    if head.startswith(_JPEG_MAGIC):
        return "jpeg"
    if head == _PNG_MAGIC:
        return "png"
    return None


def supports(spec: FieldSpec, codec: str) -> bool:
    """Whether an image codec can store this field (WebP and JPEG take 8-bit images only;
    JPEG no alpha)."""
    if not spec.is_image:
        return False
    if codec == "png":
        return True
    if codec not in (*LOSSY_CODECS, "webp-lossless") or np.dtype(spec.dtype) != np.uint8:
        return False
    channels = 1 if len(spec.shape) == 2 else spec.shape[2]
    return not (codec == "jpeg" and channels == 4)


def encode(spec: FieldSpec, value: Any) -> tuple[str, Any]:
    """Encode ``value`` (valid for ``spec``) as ``(codec, sqlite value)``.

    Images become PNG, unless they carry the compressed bytes they arrived as
    (:func:`with_original`): those are stored as they are.
    """
    if spec.kind != "array":
        return spec.kind, int(value) if spec.kind == "bool" else value
    if spec.is_image:
        original = original_of(value)
        if original is not None and tuple(value.shape) == spec.shape:
            return original
        return "png", encode_image(spec, value, "png")
    arr = np.ascontiguousarray(value)
    raw = arr.tobytes()
    if len(raw) >= _ZLIB_MIN_BYTES:
        return "zlib", zlib.compress(raw, 1)
    return "raw", raw


def encode_image(spec: FieldSpec, value: np.ndarray, codec: str,
                 quality: int = DEFAULT_QUALITY) -> bytes:
    """An image field's pixels in one image codec (``quality`` only for lossy ones).

    Raises:
        StoreError: the codec cannot store this field (see :func:`supports`), or fails.
    """
    import cv2

    if not supports(spec, codec):
        raise StoreError(f"codec {codec!r} cannot store {spec.describe()}")
    img = np.ascontiguousarray(value)
    if img.dtype.byteorder == ">":
        img = img.astype(img.dtype.newbyteorder("="))
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    elif img.ndim == 3:
        # Stored in RGB order on disk, so the blob opens correctly elsewhere.
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR if img.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
    if codec == "png":
        if not _PNG_PARAMS:
            # zlib level 1 on the row-above differences, the default matching strategy
            # (not run-length: docs/decisions/001_png_online_webp_at_sleep.md).
            _PNG_PARAMS[:] = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER,
                              cv2.IMWRITE_PNG_FILTER_UP]
        ext, params = ".png", _PNG_PARAMS
    elif codec == "webp-lossless":
        ext, params = ".webp", [cv2.IMWRITE_WEBP_QUALITY, 101]
    elif codec == "webp":
        ext, params = ".webp", [cv2.IMWRITE_WEBP_QUALITY, _quality(quality)]
    else:
        ext, params = ".jpg", [cv2.IMWRITE_JPEG_QUALITY, _quality(quality)]
    ok, buf = cv2.imencode(ext, img, params)
    if not ok:  # pragma: no cover - OpenCV fails only on unsupported layouts
        raise StoreError(f"{codec} encoding failed for {spec.describe()}")
    return bytes(buf.tobytes())


def _quality(quality: int) -> int:
    if isinstance(quality, bool) or not isinstance(quality, int) or not 1 <= quality <= 100:
        raise StoreError(f"image quality must be an integer in 1..100, got {quality!r}")
    return quality


def decode(spec: FieldSpec, codec: str, data: Any) -> Any:
    """Inverse of :func:`encode` and :func:`encode_image`."""
    if codec == "bool":
        return bool(data)
    if codec == "float":
        # SQLite stores a NaN REAL as NULL; a float field is never NULL otherwise.
        return float("nan") if data is None else data
    if codec in ("int", "str"):
        return data
    if codec in CODEC_TIERS and codec not in ("zlib", "raw"):
        return _decode_image(spec, codec, data)
    if codec == "zlib":
        data = zlib.decompress(data)
    elif codec != "raw":
        raise StoreError(f"unknown codec {codec!r}")
    return np.frombuffer(data, dtype=np.dtype(spec.dtype)).reshape(spec.shape).copy()


def _decode_image(spec: FieldSpec, codec: str, data: Any) -> np.ndarray:
    import cv2

    grey = len(spec.shape) == 2 or spec.shape[2] == 1
    # WebP has no grey layout: a grey frame is stored as equal channels and read back grey.
    flag = cv2.IMREAD_GRAYSCALE if grey and codec.startswith("webp") else cv2.IMREAD_UNCHANGED
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag) if data else None
    if img is None:
        raise StoreError(f"stored {codec} image is damaged")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB if img.shape[2] == 3 else cv2.COLOR_BGRA2RGBA)
    if img.size != int(np.prod(spec.shape)):
        raise StoreError(f"stored {codec} image is {img.shape}, not {spec.describe()}")
    return img.reshape(spec.shape).astype(np.dtype(spec.dtype), copy=False)


def stored_size(value: Any) -> int:
    """Bytes a stored SQLite value takes (payload only)."""
    if isinstance(value, bytes):
        return len(value)
    if isinstance(value, str):
        return len(value.encode("utf-8"))
    return 8


#: How latent vectors may be stored: float32 (as encoded), float16, or int8 with a per-vector
#: scale (max |v| / 127).
LATENT_DTYPES = ("float32", "float16", "int8")


def pack_latents(vectors: np.ndarray, dtype: str = "float32") -> list[tuple[bytes, float | None]]:
    """``(N, d)`` float vectors as ``(bytes, scale)`` per vector in a compact ``dtype``.

    Raises:
        StoreError: unknown ``dtype``.
    """
    vecs = np.ascontiguousarray(vectors, dtype=np.float32)
    if dtype == "float32":
        return [(v.astype("<f4").tobytes(), None) for v in vecs]
    if dtype == "float16":
        return [(v.astype("<f2").tobytes(), None) for v in vecs]
    if dtype == "int8":
        out: list[tuple[bytes, float | None]] = []
        for v in vecs:
            peak = float(np.max(np.abs(v))) if v.size else 0.0
            scale = peak / 127.0 if peak > 0 and np.isfinite(peak) else 1.0
            q = np.clip(np.rint(v / scale), -127, 127).astype(np.int8)
            out.append((q.tobytes(), scale))
        return out
    raise StoreError(f"latent dtype must be one of {', '.join(LATENT_DTYPES)}, got {dtype!r}")


def unpack_latent(data: bytes, dtype: str = "float32", scale: float | None = None) -> np.ndarray:
    """One stored latent vector as float32 (inverse of :func:`pack_latents`)."""
    if dtype == "float32":
        return np.frombuffer(data, "<f4").astype(np.float32)
    if dtype == "float16":
        return np.frombuffer(data, "<f2").astype(np.float32)
    if dtype == "int8":
        return np.frombuffer(data, np.int8).astype(np.float32) * np.float32(scale or 1.0)
    raise StoreError(f"stored latent has unknown dtype {dtype!r}")
