"""The project's intervals: over the episodes of one evaluation, and across whole runs.

Two kinds of spread, never to be mixed up in a table (issue 31):

* **over episodes** (`ci95`): the 95% half-width of one evaluation's mean return, from its
  episodes' standard deviation. It says how well 50 episodes measure *that* version, nothing
  about the next run of the same settings.
* **across runs** (`across_runs`, `welch`): runs of one setting are the independent samples
  (versions of one run are not: consecutive ones are too alike), so a setting's figure is
  the mean of its runs' figures with Student's t interval over them, and its interquartile
  mean with a percentile bootstrap over the runs, as Agarwal et al. recommend for few runs
  ("Deep RL at the edge of the statistical precipice", NeurIPS 2021, the rliable library);
  two settings differ by Welch's interval. With 3-5 runs t is wide, as it should be: whole
  runs of one setting here differ by 3-5 s.

Beside them, the figures every result is read against (`THESIS_RESULTS`, `BASELINES`), one
copy for the evaluator's report and the dashboard.

The t quantiles are a table (exact to 3 decimals; between its rows linear in 1/df), so the
project needs no scipy for them; tests/test_stats.py checks it against the t density.
"""
from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

THESIS_RESULTS = (("dqn", 27.0), ("expi", 30.0), ("expire", 37.0))
"""Mean survival (s) of each agent at the end of the thesis's training, Table 8.1 / §8.3."""
THESIS_HOURS = 96.0
"""The thesis's training wall-clock time behind those results, about four days."""
BASELINES = (("idle", 25.72), ("uniformly random", 26.27))
"""Mean survival (s) without learning, 1000 episodes each, measured on this simulator:
docs/benchmarks.md, section Simulator, "Survival baselines"."""

T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228,
        11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 16: 2.120, 17: 2.110, 18: 2.101, 19: 2.093,
        20: 2.086, 21: 2.080, 22: 2.074, 23: 2.069, 24: 2.064, 25: 2.060, 26: 2.056, 27: 2.052, 28: 2.048,
        29: 2.045, 30: 2.042, 40: 2.021, 60: 2.000, 120: 1.980}
"""The 97.5% quantile of Student's t with df degrees of freedom (a two-sided 95% interval)."""
Z975 = 1.959964
"""Its limit, the normal's."""
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 20211206
"""The bootstrap is seeded: a report printed twice prints the same interval."""


def second_half(times: Sequence[float], values: Sequence[float]) -> list[float]:
    """The values from half the newest time on: a run's "second half" of its evaluations
    against training time (docs/results.md), which the report and the dashboard compare."""
    newest = max(times)
    return [v for t, v in zip(times, values) if t >= newest / 2]


def ci95(std: float, n: int) -> float:
    """Half-width of the 95% interval of a mean of n samples with this standard deviation
    (normal approximation, for the tens of episodes of one evaluation): the interval over
    episodes."""
    return 1.96 * std / math.sqrt(max(n, 1))


def t975(df: float) -> float:
    """The 97.5% quantile of Student's t at `df` (>= 1, not necessarily whole: Welch's df
    lies between the smaller sample's n - 1 and the sum of both)."""
    if not df >= 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {df}")
    if math.isinf(df):
        return Z975
    rows = sorted(T975)
    for lo, hi in zip(rows, rows[1:]):
        if df <= hi:
            return T975[lo] if df == lo else _between(df, lo, T975[lo], hi, T975[hi])
    return _between(df, rows[-1], T975[rows[-1]], math.inf, Z975)


def _between(df: float, lo: float, t_lo: float, hi: float, t_hi: float) -> float:
    """Linear in 1/df between two rows of the table (the usual harmonic interpolation)."""
    x, x_lo, x_hi = 1 / df, 1 / lo, (0.0 if math.isinf(hi) else 1 / hi)
    return t_hi + (t_lo - t_hi) * (x - x_hi) / (x_lo - x_hi)


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle half, each end trimmed by a quarter of the
    values (fractionally, as rliable's scipy.stats.trim_mean(0.25) does by whole values when
    n is a multiple of 4). Robust to one outlying run, less noisy than the median."""
    x = np.sort(np.asarray(values, dtype=np.float64))
    n = len(x)
    if n == 0:
        raise ValueError("no values")
    cut = n / 4
    weights = np.clip(np.minimum(np.arange(1, n + 1), n - np.arange(n)) - cut, 0.0, 1.0)
    return float((weights * x).sum() / weights.sum())


@dataclass(frozen=True)
class AcrossRuns:
    """One figure (a run's second-half mean, its best, ...) of several runs of one setting."""

    runs: int
    mean: float
    half_width: float | None
    """Student's t 95% half-width over the runs (None for a single run: no spread known)."""
    std: float | None
    lowest: float
    highest: float
    iqm: float
    iqm_low: float | None
    iqm_high: float | None
    """Percentile bootstrap 95% interval of the IQM over the runs (None below 3 runs)."""

    def to_dict(self) -> dict[str, float | int | None]:
        return asdict(self)

    def text(self, unit: str = " s") -> str:
        """'54.3 ± 1.9 s (t over 4 runs; 53.2-55.7)' or '54.7 s (one run)'."""
        if self.half_width is None:
            return f"{self.mean:.1f}{unit} (one run)"
        return (f"{self.mean:.1f} ± {self.half_width:.1f}{unit} (95%, t over {self.runs} runs; "
                f"{self.lowest:.1f}-{self.highest:.1f})")


def across_runs(values: Sequence[float]) -> AcrossRuns:
    """The runs' mean with its t interval, their range, and their IQM with a bootstrap interval."""
    x = [float(v) for v in values]
    if not x:
        raise ValueError("no runs")
    n = len(x)
    mean = statistics.fmean(x)
    std = statistics.stdev(x) if n > 1 else None
    half = t975(n - 1) * std / math.sqrt(n) if std is not None else None
    low = high = None
    if n >= 3:
        rng = np.random.default_rng(BOOTSTRAP_SEED)
        samples = rng.choice(np.asarray(x), size=(BOOTSTRAP_RESAMPLES, n), replace=True)
        boot = np.array([iqm(row) for row in samples])
        low, high = (float(q) for q in np.percentile(boot, [2.5, 97.5]))
    return AcrossRuns(runs=n, mean=mean, half_width=half, std=std, lowest=min(x), highest=max(x), iqm=iqm(x),
                      iqm_low=low, iqm_high=high)


@dataclass(frozen=True)
class Difference:
    """Setting B's runs against setting A's: B's mean less A's, with Welch's 95% interval."""

    difference: float
    half_width: float
    df: float

    @property
    def low(self) -> float:
        return self.difference - self.half_width

    @property
    def high(self) -> float:
        return self.difference + self.half_width


def welch(a: Sequence[float], b: Sequence[float]) -> Difference:
    """mean(b) - mean(a) with Welch's t interval (unequal variances; at least 2 runs each)."""
    if len(a) < 2 or len(b) < 2:
        raise ValueError(f"Welch's interval needs at least 2 runs a side, got {len(a)} and {len(b)}")
    va, vb = statistics.variance(a) / len(a), statistics.variance(b) / len(b)
    diff = statistics.fmean(b) - statistics.fmean(a)
    if va + vb == 0:
        return Difference(diff, 0.0, math.inf)
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    return Difference(diff, t975(df) * math.sqrt(va + vb), df)
