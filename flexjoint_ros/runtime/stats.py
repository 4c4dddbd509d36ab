"""Running statistics for the loop runtimes: percentiles of a whole run in constant time and memory."""

from __future__ import annotations

import math
from bisect import bisect_left
from itertools import accumulate

__all__ = ["Percentiles"]


class Percentiles:
    """Percentiles of every value added, to within ``resolution`` (relative), and the exact extremes.

    A log-spaced histogram (as HdrHistogram does): ``add`` is O(1) and
    ``percentiles`` O(bins), about 30 us. The plant reports its latency and
    lateness on ``/diagnostics`` once a second from the loop's own thread; the
    ring buffer of raw values this replaces took 0.6-1.8 ms there (numpy's
    partition of 131 072 values), enough to make the next samples late.

    Values at or below ``floor`` (seconds: 0.1 us) share the first bin; a
    percentile is the nearest-rank value's bin, reported at the bin's
    geometric middle, clipped to the smallest and largest value seen.
    """

    __slots__ = ("_counts", "_floor", "_inv_log", "_log", "_max", "_min", "_n")

    def __init__(self, *, floor: float = 1e-7, ceiling: float = 1e4, resolution: float = 0.005) -> None:
        self._floor = floor
        self._log = math.log1p(2 * resolution)  # bin width in log space: the middle is within `resolution`
        self._inv_log = 1.0 / self._log
        self._counts = [0] * (int(math.log(ceiling / floor) * self._inv_log) + 2)
        self._n, self._min, self._max = 0, math.inf, -math.inf

    def add(self, value: float) -> None:
        self._n += 1
        if value > self._max:
            self._max = value
        if value < self._min:
            self._min = value
        if value <= self._floor:
            self._counts[0] += 1
        else:
            i = int(math.log(value / self._floor) * self._inv_log) + 1
            self._counts[min(i, len(self._counts) - 1)] += 1

    def __len__(self) -> int:
        return self._n

    def percentiles(self, *q: float) -> list[float | None]:
        """The ``q``-th percentiles (0-100): nearest rank, within the resolution; 0 and 100 exact."""
        if self._n == 0:
            return [None for _ in q]
        cumulative = list(accumulate(self._counts))
        out: list[float | None] = []
        for p in q:
            if not 0.0 <= p <= 100.0:
                raise ValueError(f"percentile {p} is outside 0-100")
            if p == 0.0:
                out.append(self._min)
                continue
            if p == 100.0:
                out.append(self._max)
                continue
            rank = max(math.ceil(p / 100.0 * self._n), 1)
            i = bisect_left(cumulative, rank)
            middle = self._floor if i == 0 else self._floor * math.exp((i - 0.5) * self._log)
            out.append(min(max(middle, self._min), self._max))
        return out
