"""Types of the C extension :mod:`robolethe.filters._kernels` (see its source, _kernels.c)."""

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

#: Whether the vector kernels run on this CPU.
SIMD: bool
#: The most references and the longest vector small_mse and mse_scan take.
MAX_REFS: int
MAX_SMALL: int

def sq_diffs_u8(x: NDArray[np.uint8], refs: Sequence[NDArray[np.uint8]],
                with_sq_norm: bool, /) -> tuple[int, ...]: ...
def abs_diffs_u8(x: NDArray[np.uint8], refs: Sequence[NDArray[np.uint8]], /) -> tuple[int, ...]: ...
def small_mse(x: Sequence[float], refs: Sequence[Sequence[float]], /) -> float: ...
def mse_scan(rows: NDArray[np.float64], refs: NDArray[np.float64], n: int, d_min: float, /
             ) -> tuple[list[float], list[int]]: ...
