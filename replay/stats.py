"""The replay's counters and rates, turned into Metrics values every few seconds."""
from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Callable, Mapping

PREFIX = "replay/"


RATE_WINDOW_S = 60.0
"""Rates are over the last minute: actors deliver in bursts (K games end together), and a rate
over the few seconds between two snapshots reads 0 between bursts."""


class Stats:
    """Counts of what happened since start; rates over the last `window_s` seconds."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, window_s: float = RATE_WINDOW_S) -> None:
        self.clock = clock
        self.window_s = window_s
        self.counts: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self._history: deque[tuple[float, Counter[str]]] = deque([(clock(), Counter())])
        """(time, counts) of earlier snapshots, the oldest at most `window_s` before the newest."""

    def count(self, name: str, n: int = 1) -> int:
        """Add n to a counter (e.g. "stored", "duplicates", "queries/sample"); its new value."""
        self.counts[name] += n
        return self.counts[name]

    def reject(self, reason: str) -> int:
        """Count a rejected message by its SchemaError reason; the count for that reason."""
        self.rejected[reason] += 1
        self.counts["rejected"] += 1
        return self.rejected[reason]

    def snapshot(self, gauges: Mapping[str, float]) -> dict[str, float]:
        """Metrics values: the gauges, every counter, rejected/<reason>, and per-second rates
        of stored episodes and positions over the last `window_s` seconds (since the start,
        while it is younger)."""
        now = self.clock()
        while len(self._history) > 1 and now - self._history[1][0] >= self.window_s:
            self._history.popleft()  # keep the newest snapshot at least a window old
        since, then = self._history[0]
        dt = max(now - since, 1e-9)
        values = {PREFIX + k: float(v) for k, v in gauges.items()}
        values.update({PREFIX + k: float(v) for k, v in self.counts.items()})
        values.update({f"{PREFIX}rejected/{r}": float(v) for r, v in self.rejected.items()})
        for name in ("stored", "stored_positions"):
            values[f"{PREFIX}{name}_per_s"] = (self.counts[name] - then[name]) / dt
        self._history.append((now, Counter(self.counts)))
        return values
