"""Bounded time series for the dashboard, and JSON-safe numbers.

A run lasts days and reports every few seconds; a chart needs a few hundred points. A
`Series` keeps at most `capacity` points however long it runs: when it fills, neighbouring
points merge pairwise (their means), so the whole span stays, at a coarser resolution for the
past. `points(n)` then averages it down to what a client asked for.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

CAPACITY = 2048
"""Points a series keeps (the most a client can ask for)."""


def finite(value: float | None, digits: int = 6) -> float | None:
    """`value` rounded to `digits` significant digits, None if it is missing, NaN or infinite
    (JSON has no NaN; browsers' JSON.parse refuses it)."""
    if value is None:
        return None
    value = float(value)
    if not math.isfinite(value):
        return None
    return float(f"{value:.{digits}g}")


def _mean(values: Sequence[float]) -> float:
    """Mean of the finite values; NaN if there is none (a gap in the chart)."""
    good = [v for v in values if math.isfinite(v)]
    return sum(good) / len(good) if good else math.nan


def downsample(xs: Sequence[float], ys: Sequence[float], n: int) -> list[list[float | None]]:
    """At most `n` [x, y] points: equal-count buckets in order, each its mean x and mean y."""
    size = len(xs)
    if size <= n:
        return [[finite(x, 12), finite(y)] for x, y in zip(xs, ys)]
    out = []
    for b in range(n):
        lo, hi = b * size // n, (b + 1) * size // n
        out.append([finite(_mean(xs[lo:hi]), 12), finite(_mean(ys[lo:hi]))])
    return out


class Series:
    """(x, y) points in the order added, at most `capacity` stored (see the module doc).

    Every stored point is the mean of `stride` added ones; when the store fills, pairs merge
    and the stride doubles, so all stored points weigh the same. The newest, still partial
    bucket is shown too, so a new value appears at once.
    """

    def __init__(self, capacity: int = CAPACITY) -> None:
        if capacity < 2 or capacity % 2:
            raise ValueError(f"capacity must be even and >= 2, got {capacity}")
        self.capacity = capacity
        self.stride = 1
        self._xs: list[float] = []
        self._ys: list[float] = []
        self._pending: list[tuple[float, float]] = []

    def __len__(self) -> int:
        return len(self._xs) + bool(self._pending)

    def add(self, x: float, y: float) -> None:
        self._pending.append((float(x), float(y)))
        if len(self._pending) < self.stride:
            return
        self._xs.append(_mean([p[0] for p in self._pending]))
        self._ys.append(_mean([p[1] for p in self._pending]))
        self._pending = []
        if len(self._xs) >= self.capacity:
            self._xs = [(a + b) / 2 for a, b in zip(self._xs[::2], self._xs[1::2])]
            self._ys = [_mean((a, b)) for a, b in zip(self._ys[::2], self._ys[1::2])]
            self.stride *= 2

    @property
    def xs(self) -> list[float]:
        return self._xs + ([_mean([p[0] for p in self._pending])] if self._pending else [])

    @property
    def ys(self) -> list[float]:
        return self._ys + ([_mean([p[1] for p in self._pending])] if self._pending else [])

    def points(self, n: int) -> list[list[float | None]]:
        """At most n [x, y] pairs, None for missing values."""
        return downsample(self.xs, self.ys, n)
