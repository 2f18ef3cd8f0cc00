"""The self-play returns per weights version: what the agent scores as it is played.

The evaluator measures the network alone; the episodes the actors store were played by the
network plus the search (and its rollouts). Their returns, grouped by the weights version
the actor played with, show what the search adds, version by version (the dashboard draws
them beside the evaluation). Kept as running sums, loaded once from the store at start and
updated with every stored episode, so a query costs nothing however large the store is.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from tat.replay.messages import MAX_RETURN_ROWS, Returns


class ReturnsByVersion:
    """(count, sum, sum of squares) of the returns per weights version."""

    def __init__(self, rows: Iterable[tuple[int, int, float, float]] = ()) -> None:
        self._sums: dict[int, list[float]] = {}
        for version, n, total, squares in rows:
            self._sums[int(version)] = [float(n), float(total), float(squares)]

    def add(self, version: int, total_return: float) -> None:
        sums = self._sums.setdefault(int(version), [0.0, 0.0, 0.0])
        sums[0] += 1
        sums[1] += total_return
        sums[2] += total_return * total_return

    def message(self, since: int = 0) -> Returns:
        """The versions >= `since` (the newest MAX_RETURN_ROWS of them) as a reply."""
        versions = sorted(v for v in self._sums if v >= since)[-MAX_RETURN_ROWS:]
        n = np.array([self._sums[v][0] for v in versions], dtype=np.float64)
        total = np.array([self._sums[v][1] for v in versions], dtype=np.float64)
        squares = np.array([self._sums[v][2] for v in versions], dtype=np.float64)
        mean = total / np.maximum(n, 1)
        std = np.sqrt(np.maximum(0.0, squares / np.maximum(n, 1) - mean * mean))
        return Returns(np.array(versions, dtype=np.int64), n.astype(np.int64), mean, std)

