"""The matrix exponential, on one BLAS thread.

The core's exponentials are of matrices of at most 7 x 7 (per loop of a batch).
scipy's ``expm`` wakes OpenBLAS's worker threads even at that size, and idle
workers spin for about 0.1 s before they sleep: on a 2-core machine a sampled
run started right after building its plant then ran at 60 % of its speed
(measured: 38 ms median against 22 ms for a 10 s run) while the spinning
thread burned the other core. One thread is also the faster way for these sizes.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from functools import lru_cache

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray
from threadpoolctl import ThreadpoolController

__all__ = ["expm", "one_blas_thread"]


@lru_cache(maxsize=1)
def _controller() -> ThreadpoolController:
    return ThreadpoolController()  # finds the loaded BLAS libraries once (about 5 ms)


def one_blas_thread() -> AbstractContextManager[object]:
    """A context in which BLAS runs on the calling thread only."""
    limit: AbstractContextManager[object] = _controller().limit(limits=1, user_api="blas")
    return limit


def expm(M: ArrayLike) -> NDArray[np.float64]:
    """``scipy.linalg.expm(M)`` (stacks of matrices too) with BLAS on one thread."""
    with one_blas_thread():
        return np.asarray(scipy.linalg.expm(np.asarray(M, dtype=np.float64)), dtype=np.float64)
