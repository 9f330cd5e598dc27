"""Dissimilarity measures D for the similarity filters: MSE, MAE and cosine distance.

All three read each array once with OpenCV's SIMD ``cv2.norm`` on flat views, so a 320×240
RGB frame against two references costs about one copy of them (docs/internals.md,
"Yardsticks"), not a float conversion of each. An 8-bit frame (a camera's) goes through
:mod:`robolethe.filters._kernels` where it is built (a C extension; AVX2): the frame is read
once for two references at a time, exact integer sums come back, and the GIL stays held
(``cv2.norm`` gives the GIL away to the busy writer on every call and waits to win it back;
docs/decisions/003_online_filters_in_c.md). Without it (no C compiler at install, or no
AVX2), OpenCV does the same work. Small float vectors (a pose, a joint vector: at most
:data:`SMALL` values in all) are compared as plain doubles instead (MSE in the same extension
where it is built, :data:`STATE_KERNELS`; else Python floats): ``cv2.norm`` releases the GIL
on every call, and winning it back from a busy consolidation thread costs up to the
interpreter's switch interval (5 ms), far more than the arithmetic on 3–20 numbers. Cosine
distance reuses squared norms: ``x·y = (‖x‖² + ‖y‖² − ‖x − y‖²) / 2``, and a reference's ‖y‖²
is computed once, when it is kept. Fields are compared as one flattened vector in their own
scale (images 0–255).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import repeat
from operator import attrgetter
from typing import Any

import cv2
import numpy as np

DISTANCES = ("mse", "mae", "cosine")

#: Float vectors of at most this many values in all are compared in Python, holding the GIL.
SMALL = 64
_SMALL_DTYPES = frozenset((np.dtype(np.float64), np.dtype(np.float32)))

# dtypes cv2.norm handles natively; anything else is converted to float64 once.
_CV_DTYPES = frozenset(np.dtype(t) for t in
                       (np.uint8, np.int8, np.uint16, np.int16, np.int32, np.float32, np.float64))


def _flat(value: Any) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype in _CV_DTYPES and value.flags.c_contiguous:
        return value.reshape(1, -1)  # the common case: a view, no copy
    if isinstance(value, np.ndarray):
        arr = value
        if arr.dtype not in _CV_DTYPES or not arr.dtype.isnative:
            arr = arr.astype(np.float64)
    else:
        arr = np.array([float(value)], dtype=np.float64)
    return np.ascontiguousarray(arr).reshape(1, -1)


_F64 = np.dtype(np.float64)
_F32 = np.dtype(np.float32)
_U8 = np.dtype(np.uint8)

try:
    from robolethe.filters import _kernels as _built
except ImportError:  # not built: OpenCV does the work
    _built = None  # type: ignore[assignment]
#: The one-pass 8-bit kernels, where they are built and the CPU runs their vector code.
KERNELS = _built if _built is not None and _built.SIMD else None
#: The extension wherever it is built: Eq. 1's MSE for small float vectors (``small_mse``,
#: ``state_scan``: one definition for deciding one by one and by blocks; without it both use
#: :func:`math.dist`; vectors of up to ``MAX_SMALL`` ≥ :data:`SMALL` values,
#: tests/test_kernels.py), and the block decider's ``frame_scan`` (used where :data:`KERNELS`
#: is, with the same exact sums).
STATE_KERNELS = _built
#: At most this many references go through STATE_KERNELS (its fixed-size buffers).
STATE_MAX_REFS = _built.MAX_REFS if _built is not None else 0


def is_small_dtype(dt: np.dtype) -> bool:
    """Whether a vector of this dtype may be compared in Python floats (float64 or float32).
    The identity tests are the fast path; an equal dtype that is another object (an unpickled
    array's) is caught by the set."""
    return dt is _F64 or dt is _F32 or dt in _SMALL_DTYPES


class Prepared:
    """A snapshot's compared fields as flat views, with its squared norm once needed.

    A plain slotted class: it is built once per frame on the hot path. A single small float
    vector (a pose, a joint vector) keeps only its values as Python floats; its flat view
    (:attr:`parts`) is made if something asks for it.
    """

    __slots__ = ("_parts", "_value", "size", "small", "_sq_norm")

    def __init__(self, parts: tuple[np.ndarray, ...]) -> None:
        self._parts: tuple[np.ndarray, ...] | None = parts
        self._value: np.ndarray | None = None
        #: The values as Python floats, flattened, for a small float vector; else ``None``.
        self.small: list[float] | None = None
        if len(parts) == 1:  # the common case, written out: this runs once per snapshot
            part = parts[0]
            self.size: int = part.shape[1]
            if self.size <= SMALL and part.dtype in _SMALL_DTYPES:
                self.small = part[0].tolist()
        else:
            self.size = sum(p.shape[1] for p in parts)
            if self.size <= SMALL and all(p.dtype in _SMALL_DTYPES for p in parts):
                self.small = [v for p in parts for v in p[0].tolist()]
        self._sq_norm: float | None = None

    @property
    def parts(self) -> tuple[np.ndarray, ...]:
        """The compared fields, each as a flat ``(1, size)`` array."""
        if self._parts is None:
            assert self._value is not None
            self._parts = (_flat(self._value),)
        return self._parts

    @classmethod
    def small_vector(cls, value: np.ndarray, small: list[float]) -> Prepared:
        """A single small float vector whose values (``value.tolist()``) are already read:
        what :meth:`of` builds for it."""
        x = cls.__new__(cls)
        x._parts = None
        x._value = value
        x.size = len(small)
        x.small = small
        x._sq_norm = None
        return x

    @classmethod
    def of(cls, fields: dict[str, Any], names: Sequence[str]) -> Prepared:
        if len(names) == 1:
            value = fields[names[0]]
            if (type(value) is np.ndarray and value.ndim == 1
                    and is_small_dtype(value.dtype)
                    and len(value) <= SMALL):
                # A pose or a joint vector: its floats are all the comparison needs.
                return cls.small_vector(value, value.tolist())
            return cls((_flat(value),))
        return cls(tuple(_flat(fields[name]) for name in names))

    @property
    def sq_norm(self) -> float:
        if self._sq_norm is None:
            if self.small is not None:
                self._sq_norm = small_sq_norm(self.small)
            else:
                parts = self.parts
                if KERNELS is not None and len(parts) == 1 and parts[0].dtype == _U8:
                    self._sq_norm = float(KERNELS.sq_diffs_u8(parts[0], (), True)[0])
                    return self._sq_norm
                total = 0.0
                for p in parts:
                    total += cv2.norm(p, cv2.NORM_L2SQR)
                self._sq_norm = total
        return self._sq_norm


def small_sq_norm(xs: list[float]) -> float:
    """‖x‖² of a small vector in plain double arithmetic, left to right."""
    total = 0.0
    for v in xs:
        total += v * v
    return total


def _small_l1(xs: list[float], ys: list[float]) -> float:
    """‖x − y‖₁ in plain double arithmetic, left to right."""
    total = 0.0
    for a, b in zip(xs, ys, strict=True):
        total += abs(a - b)
    return total


def small_distances(kind: str, xs: list[float], refs: Sequence[list[float]]) -> list[float]:
    """One distance per reference, in Python floats: ‖x − ref‖₁ for MAE, else ‖x − ref‖² as
    the square of :func:`math.dist` (one C call; within an ulp or two of the plain sum of
    squares, and the same on every platform: IEEE doubles, no SIMD order). The one-by-one
    and the block decisions both go through here, so they get the same floats."""
    if kind == "mae":
        return [_small_l1(xs, r) for r in refs]
    return [d * d for d in map(math.dist, repeat(xs), refs)]


_NORM = {"mse": cv2.NORM_L2SQR, "mae": cv2.NORM_L1, "cosine": cv2.NORM_L2SQR}
_SQ_NORM = attrgetter("sq_norm")


def _norm_sum(norm_type: int, x: Prepared, ref: Prepared) -> float:
    if len(x.parts) == 1:
        return cv2.norm(x.parts[0], ref.parts[0], norm_type)
    # Pairs up to the shorter of the two, as zip would; summed left to right from 0.0.
    return sum(map(cv2.norm, x.parts, ref.parts, repeat(norm_type)), 0.0)


def cosine_distance(dot: float, xx: float, yy: float) -> float:
    """Cosine distance ``1 − x·y / (‖x‖·‖y‖)`` from ``x·y``, ``‖x‖²`` and ``‖y‖²`` (unclipped).

    This is the one definition of the zero-vector rule, used by every cosine distance in
    :mod:`robolethe.filters`: the angle to a zero vector is undefined, so a zero vector is at
    distance 0 from another zero vector and at distance 1 from anything else.
    """
    if xx == 0.0 or yy == 0.0:
        return 0.0 if xx == yy else 1.0
    return 1.0 - dot / math.sqrt(xx * yy)


def cosine_distances(dots: np.ndarray, xx: np.ndarray, yy: np.ndarray) -> np.ndarray:
    """:func:`cosine_distance` on arrays (broadcast): the same rule and, element by element,
    the same float operations, for the offline pass's many latents at once."""
    dots, xx, yy = np.broadcast_arrays(np.asarray(dots, np.float64),
                                       np.asarray(xx, np.float64), np.asarray(yy, np.float64))
    zero = (xx == 0.0) | (yy == 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out: np.ndarray = 1.0 - dots / np.sqrt(xx * yy)
    if zero.any():
        out[zero] = np.where(xx[zero] == yy[zero], 0.0, 1.0)
    return out


def _cosine(d2: float, xx: float, yy: float) -> float:
    """Cosine distance from ‖x − y‖², ‖x‖² and ‖y‖², clipped to [0, 2] against rounding."""
    return min(2.0, max(0.0, cosine_distance((xx + yy - d2) / 2.0, xx, yy)))


def distance(kind: str, x: Prepared, ref: Prepared) -> float:
    """D(x, ref) for ``kind`` in :data:`DISTANCES`."""
    return mean_distance(kind, x, (ref,))


def mean_distance(kind: str, x: Prepared, refs: Sequence[Prepared]) -> float:
    """(1/m)·Σ D(x, ref) over ``refs`` (m ≥ 1): the right side of Eq. 1.

    Written out flat because it runs once per frame: Python overhead, not memory bandwidth,
    is what limits small frames.
    """
    norm_type = _NORM.get(kind)
    if norm_type is None:
        raise ValueError(f"unknown distance {kind!r}; choose one of {', '.join(DISTANCES)}")
    if x.small is not None:
        smalls = [r.small for r in refs]
        if None not in smalls:
            yys = list(map(_SQ_NORM, refs)) if kind == "cosine" else []
            return small_mean_distance(kind, x.small, smalls, yys)  # type: ignore[arg-type]
    if len(x.parts) == 1:
        xa = x.parts[0]
        ds = _u8_distances(kind, x, xa, refs) if KERNELS is not None else None
        if ds is None:
            ds = [cv2.norm(xa, r.parts[0], norm_type) for r in refs]
    else:
        ds = [_norm_sum(norm_type, x, r) for r in refs]
    if kind != "cosine":
        return sum(ds) / (len(ds) * x.size)
    return cosine_mean(ds, x.sq_norm, list(map(_SQ_NORM, refs)))


def _u8_distances(kind: str, x: Prepared, xa: np.ndarray, refs: Sequence[Prepared]
                  ) -> list[float] | None:
    """One distance per reference from the one-pass kernels (``None``: not an 8-bit frame
    against 8-bit references of its size, for OpenCV to compare or to refuse). For cosine,
    x's ‖x‖² comes from the same pass."""
    if xa.dtype != _U8:
        return None
    arrays = []
    for r in refs:
        parts = r.parts
        if len(parts) != 1 or parts[0].dtype != _U8 or parts[0].shape != xa.shape:
            return None
        arrays.append(parts[0])
    assert KERNELS is not None
    if kind == "mae":
        return [float(d) for d in KERNELS.abs_diffs_u8(xa, arrays)]
    want = kind == "cosine" and x._sq_norm is None
    out = KERNELS.sq_diffs_u8(xa, arrays, want)
    if want:
        x._sq_norm = float(out[-1])
        return [float(d) for d in out[:-1]]
    return [float(d) for d in out]


def small_mean_distance(kind: str, xs: list[float], refs: Sequence[list[float]],
                        ref_sq_norms: Sequence[float]) -> float:
    """:func:`mean_distance` of a small vector given as Python floats against references
    given the same way (with their ‖y‖², read for cosine only): the same operations in the
    same order, so the same float, for the block decider (:mod:`robolethe.filters.batch`).
    MSE goes through :data:`STATE_KERNELS` where it is built (plain sums in C, the block
    decider's ``state_scan`` runs the same code)."""
    if kind == "mse" and STATE_KERNELS is not None and len(refs) <= STATE_MAX_REFS:
        return STATE_KERNELS.small_mse(xs, refs)
    ds = small_distances(kind, xs, refs)
    if kind != "cosine":
        return sum(ds) / (len(ds) * len(xs))
    return cosine_mean(ds, small_sq_norm(xs), ref_sq_norms)


def cosine_mean(ds: list[float], xx: float, yys: Sequence[float]) -> float:
    """Mean cosine distance from ‖x − yᵢ‖² (``ds``, one per reference, in order), ‖x‖² and
    the references' ‖yᵢ‖²."""
    return sum(map(_cosine, ds, repeat(xx), yys)) / len(ds)


def reference_distance(kind: str, a: np.ndarray, b: np.ndarray) -> float:
    """Plain float64 NumPy D(a, b): the slow, obvious definition, for tests and checks."""
    x = np.asarray(a, dtype=np.float64).ravel()
    y = np.asarray(b, dtype=np.float64).ravel()
    if kind == "mse":
        return float(np.mean((x - y) ** 2))
    if kind == "mae":
        return float(np.mean(np.abs(x - y)))
    if kind == "cosine":
        return cosine_distance(float(np.dot(x, y)), float(np.dot(x, x)), float(np.dot(y, y)))
    raise ValueError(f"unknown distance {kind!r}")
