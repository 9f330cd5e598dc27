"""Types of the C extension :mod:`robolethe.filters._kernels` (see its source, _kernels.c)."""

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Whether the vector kernels run on this CPU.
SIMD: bool
#: The most references and the longest vector small_mse and state_scan take.
MAX_REFS: int
MAX_SMALL: int

def sq_diffs_u8(x: NDArray[np.uint8], refs: Sequence[NDArray[np.uint8]],
                with_sq_norm: bool, /) -> tuple[int, ...]: ...
def abs_diffs_u8(x: NDArray[np.uint8], refs: Sequence[NDArray[np.uint8]], /) -> tuple[int, ...]: ...
def small_mse(x: Sequence[float], refs: Sequence[Sequence[float]], /) -> float: ...
def state_scan(times: list[int], values: list[Any] | None,
               refs: Sequence[list[float] | None] | None, last_ns: int, spec: tuple[Any, ...], /
               ) -> tuple[list[tuple[bool, list[Any]]], list[int]] | None: ...
def frame_scan(times: list[int], values: list[Any], refs: Sequence[NDArray[np.uint8]],
               ref_sq_norms: Sequence[float] | None, last_ns: int, spec: tuple[Any, ...], /
               ) -> tuple[list[tuple[bool, list[Any]]], list[int], list[float]] | None: ...
