"""Which part of the loop bounds a run, from the learner's own reports.

The continuous schedule trains while the samples trained stay within replay_ratio x the
positions stored. Over the last few minutes, then, one of three things holds:

    learner   busy nearly all the time, yet fewer samples per new position than asked: the
              actors make positions faster than it can train on them (add an accelerator to
              the learner, or lower --replay-ratio);
    replay    neither busy nor at the ratio: the learner waits for the replay's answers
              (its queries, not new data, hold it up);
    actors    at the ratio, idle the rest: it waits for new positions (more actors help).

The learner reports its counters (`learner/samples`, `learner/positions`) and the share of
wall time it spent in gradient steps (`learner/busy_fraction`) every few seconds; rates over
a window of those reports, not the run's totals, make the verdict follow a change (actors
added, a replay restarted) within minutes.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

WINDOW_S = 180.0
"""The reports the verdict reads: the last three minutes."""
MIN_SPAN_S = 60.0
"""No verdict on less than a minute of reports (a start, a restart)."""
BUSY = 0.85
"""A learner in gradient steps at least this share of the time has no time to spare."""
AT_RATIO = 0.8
"""Training at least this share of the asked-for samples per new position keeps the ratio."""


@dataclass(frozen=True)
class Report:
    """One learner report: when, its counters, and its busy share since the one before."""

    when: float
    samples: float
    positions: float
    busy_fraction: float


class BottleneckWatch:
    """The learner's recent reports, and the verdict they give."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self.window_s = window_s
        self._reports: deque[Report] = deque()

    def add(self, metrics: dict[str, float], when: float) -> None:
        """Keep one learner report (its metrics as the bus carried them); a restart, whose
        counters may go back to a checkpoint's, starts the window anew."""
        try:
            report = Report(when, float(metrics["learner/samples"]), float(metrics["learner/positions"]),
                            float(metrics["learner/busy_fraction"]))
        except (KeyError, TypeError, ValueError):
            return
        if self._reports and (when <= self._reports[-1].when or report.samples < self._reports[-1].samples
                              or report.positions < self._reports[-1].positions):
            if when <= self._reports[-1].when:
                return  # the same report again
            self._reports.clear()
        self._reports.append(report)
        while self._reports and when - self._reports[0].when > self.window_s:
            self._reports.popleft()

    def verdict(self, target_ratio: float | None) -> dict[str, Any] | None:
        """{"part", "level", "text", figures} for the window, or None (no ratio to keep: the
        thesis schedule; too little data; no new positions, which other warnings name)."""
        if target_ratio is None or not target_ratio > 0 or len(self._reports) < 2:
            return None
        first, last = self._reports[0], self._reports[-1]
        span = last.when - first.when
        positions = last.positions - first.positions
        if span < MIN_SPAN_S or positions <= 0:
            return None
        samples = last.samples - first.samples
        busy = sum(r.busy_fraction for r in list(self._reports)[1:]) / (len(self._reports) - 1)
        ratio = samples / positions
        figures = {"busy_fraction": busy, "replay_ratio": ratio, "replay_ratio_target": target_ratio,
                   "samples_per_s": samples / span, "positions_per_s": positions / span,
                   "needed_samples_per_s": target_ratio * positions / span, "window_s": span}
        kept = ratio >= AT_RATIO * target_ratio
        if not kept and busy >= BUSY:
            text = (f"the learner is the bottleneck: in gradient steps {busy:.0%} of the time, it trains "
                    f"{ratio:.1f} samples per new position of the {target_ratio:g} asked "
                    f"({samples / span:.0f} samples/s of the {target_ratio * positions / span:.0f} the actors' "
                    f"{positions / span:.1f} positions/s need): add a learner accelerator or lower --replay-ratio")
            return {"part": "learner", "level": "warn", "text": text, **figures}
        if not kept:
            text = (f"the replay's answers hold the learner up: in gradient steps only {busy:.0%} of the time and "
                    f"{ratio:.1f} samples per new position of the {target_ratio:g} asked (is the replay's "
                    "machine saturated? see its CPU on the replay tab)")
            return {"part": "replay", "level": "warn", "text": text, **figures}
        text = (f"the actors bound the run: the learner keeps the ratio ({ratio:.1f} of {target_ratio:g}) and "
                f"waits for new positions {1 - busy:.0%} of the time ({positions / span:.1f} positions/s): more "
                "actors would train more")
        return {"part": "actors", "level": "ok", "text": text, **figures}
