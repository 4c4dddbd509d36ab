"""Running statistics for the loop runtimes: percentiles over a bounded window."""

from __future__ import annotations

import numpy as np

__all__ = ["Percentiles"]


class Percentiles:
    """The last ``size`` values (a ring buffer, bounded memory) and their percentiles."""

    __slots__ = ("_buf", "_n")

    def __init__(self, size: int = 1 << 17) -> None:
        self._buf = np.zeros(size)
        self._n = 0

    def add(self, value: float) -> None:
        self._buf[self._n % self._buf.size] = value
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, self._buf.size)

    def percentiles(self, *q: float) -> list[float | None]:
        n = len(self)
        if n == 0:
            return [None for _ in q]
        return [float(v) for v in np.percentile(self._buf[:n], q)]
