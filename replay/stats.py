"""The replay's counters and rates, turned into Metrics values every few seconds."""
from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping

PREFIX = "replay/"


class Stats:
    """Counts of what happened since start; rates over the interval since the last snapshot."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.counts: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self._last_time = clock()
        self._last_counts: Counter[str] = Counter()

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
        of stored episodes and positions since the previous snapshot."""
        now = self.clock()
        dt = max(now - self._last_time, 1e-9)
        values = {PREFIX + k: float(v) for k, v in gauges.items()}
        values.update({PREFIX + k: float(v) for k, v in self.counts.items()})
        values.update({f"{PREFIX}rejected/{r}": float(v) for r, v in self.rejected.items()})
        for name in ("stored", "stored_positions"):
            values[f"{PREFIX}{name}_per_s"] = (self.counts[name] - self._last_counts[name]) / dt
        self._last_time, self._last_counts = now, Counter(self.counts)
        return values
