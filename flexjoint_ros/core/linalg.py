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
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray
from threadpoolctl import ThreadpoolController

__all__ = ["expm", "one_blas_thread", "rows_times"]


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


def rows_times(x: NDArray[Any], M: NDArray[Any]) -> NDArray[np.float64]:
    """``x @ M`` for a batch of rows ``x`` (``(..., n)``), each row's result independent of the batch.

    BLAS picks its kernel by the number of rows: a batch of one or two runs
    differed from the same runs in a batch of five in the last bit (measured:
    1.3e-15 rad of RMS). A study split into chunks must give a run the same
    result whatever its chunk, so a batch goes through einsum's own loop
    (checked for 1 to 20, 31, 64, 100 and 257 rows; ``test_montecarlo.py``
    checks it on the whole loop). ``M`` is ``(n, k)``, ``(n,)``, or one per row
    ``(..., n, k)``. One row (1-D ``x``, the nodes' case) is the plain product.
    """
    if x.ndim < 2 and M.ndim < 3:
        out: NDArray[np.float64] = x @ M
        return out
    spec = "...j,j->..." if M.ndim == 1 else "...j,...jk->...k"
    return np.asarray(np.einsum(spec, x, M), dtype=np.float64)
