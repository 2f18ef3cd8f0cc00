"""The learning curve of a run: the evaluator's results as figures, a summary and a PNG.

`summarise` condenses one run's evaluations into the numbers issue-sized questions ask
(best version, mean of the last three, first training time at or above a mark); `plot`
draws one line per run against training minutes, each with its 95% band over the episodes,
beside the thesis's final results and the baselines (Figure 8.3's axes). matplotlib is
imported only when a plot is asked for.
"""
from __future__ import annotations

import sqlite3
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tat.bus.stats import BASELINES, THESIS_RESULTS, AcrossRuns, across_runs, ci95, second_half
from tat.evaluator.results import EvalRecord
from tat.replay.returns import ReturnsByVersion
from tat.replay.store import FILENAME as REPLAY_FILE
from tat.replay.store import returns_by_version

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

MARKS = (30.0, 37.0)
"""Returns whose first crossing the summary reports: the thesis's EXPI and EXPIRE."""


def half_width(record: EvalRecord) -> float:
    """Half-width of the 95% confidence interval of the mean return (normal approximation)."""
    return ci95(record.std_return, record.episodes)


@dataclass(frozen=True)
class Summary:
    """One run's curve in a few numbers (returns in seconds, times in training minutes)."""

    versions: int
    minutes: float
    """Training minutes at the last evaluated version."""
    best_version: int
    best_return: float
    best_minutes: float
    last3_return: float
    """Mean of the last three evaluations (fewer if there are fewer)."""
    second_half_return: float
    """Mean of the evaluations of the versions from half the last one's training time on: a
    level that averages the swings from one version to the next (a single version's 50
    episodes measure it to ~1 s, but consecutive versions differ by far more)."""
    second_half_std: float
    """Their standard deviation (0 for a single one)."""
    second_half_versions: int
    first_at: dict[str, float | None]
    """Training minutes of the first evaluation at or above each mark; None if never."""
    held_from: dict[str, float | None]
    """Training minutes of the first evaluation from which every later one is at or above each
    mark (the mark held to the end of the run); None if the last is below it."""
    lowest_after_first_37: float | None
    """The lowest evaluation after the first one at or above 37 s (None if never reached)."""

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def summarise(records: Sequence[EvalRecord]) -> Summary:
    """The summary of one run's evaluations (in any order; at least one)."""
    if not records:
        raise ValueError("no evaluations to summarise")
    rs = sorted(records, key=lambda r: r.version)
    best = max(rs, key=lambda r: r.mean_return)
    first_at: dict[str, float | None] = {}
    held_from: dict[str, float | None] = {}
    for mark in MARKS:
        hit = next((r for r in rs if r.mean_return >= mark), None)
        first_at[f"{mark:g}"] = None if hit is None else hit.train_time / 60
        below = [i for i, r in enumerate(rs) if r.mean_return < mark]
        held = 0 if not below else below[-1] + 1
        held_from[f"{mark:g}"] = rs[held].train_time / 60 if held < len(rs) else None
    later = second_half([r.train_time for r in rs], [r.mean_return for r in rs])
    first37 = next((i for i, r in enumerate(rs) if r.mean_return >= 37.0), None)
    after = rs[first37 + 1:] if first37 is not None else []
    return Summary(versions=len(rs), minutes=rs[-1].train_time / 60, best_version=best.version,
                   best_return=best.mean_return, best_minutes=best.train_time / 60,
                   last3_return=sum(r.mean_return for r in rs[-3:]) / len(rs[-3:]),
                   second_half_return=statistics.fmean(later),
                   second_half_std=statistics.stdev(later) if len(later) > 1 else 0.0,
                   second_half_versions=len(later),
                   first_at=first_at, held_from=held_from,
                   lowest_after_first_37=min((r.mean_return for r in after), default=None))


def format_summary(label: str, s: Summary) -> str:
    """Two lines a reader takes in at a glance."""
    def when(mark: str) -> str:
        first, held = s.first_at[mark], s.held_from[mark]
        if first is None:
            return "not reached"
        return f"first at {first:.0f} min" + ("" if held is None else f", held from {held:.0f} min")
    marks = ", ".join(f">= {k} s: {when(k)}" for k in s.first_at)
    low = "" if s.lowest_after_first_37 is None else (
        f"; lowest after the first >= 37 s: {s.lowest_after_first_37:.1f} s")
    return (f"{label}: {s.versions} versions over {s.minutes:.0f} training minutes; best {s.best_return:.1f} s "
            f"(v{s.best_version} at {s.best_minutes:.0f} min); mean of the last three {s.last3_return:.1f} s, "
            f"of the second half's {s.second_half_versions} {s.second_half_return:.1f} s\n"
            f"{' ' * len(label)}  {marks}{low}")


@dataclass(frozen=True)
class RunsSummary:
    """Several runs of one setting in a few figures, each across the runs (`tat.bus.stats`):
    the runs are the independent samples, not their versions or episodes."""

    runs: int
    second_half: AcrossRuns
    best: AcrossRuns
    """The highest evaluation of each run: biased upward by the choice among many."""
    last3: AcrossRuns
    first_at_37: list[float | None]
    held_from_37: list[float | None]

    def to_dict(self) -> dict[str, object]:
        return {"runs": self.runs, "second_half": self.second_half.to_dict(), "best": self.best.to_dict(),
                "last3": self.last3.to_dict(), "first_at_37": self.first_at_37, "held_from_37": self.held_from_37}


def summarise_runs(summaries: Sequence[Summary]) -> RunsSummary:
    """The across-run figures of runs of one setting (at least one)."""
    if not summaries:
        raise ValueError("no runs to summarise")
    return RunsSummary(runs=len(summaries), second_half=across_runs([s.second_half_return for s in summaries]),
                       best=across_runs([s.best_return for s in summaries]),
                       last3=across_runs([s.last3_return for s in summaries]),
                       first_at_37=[s.first_at["37"] for s in summaries],
                       held_from_37=[s.held_from["37"] for s in summaries])


def format_runs(label: str, r: RunsSummary) -> str:
    """The lines `tat eval --report` prints under several stores: the figures across runs,
    labelled as such (each run's own lines above it carry the bands over episodes)."""
    def minutes(values: list[float | None]) -> str:
        return " / ".join("never" if v is None else f"{v:.1f}" for v in values)

    iqm = "" if r.second_half.iqm_low is None else (
        f"; IQM {r.second_half.iqm:.1f} s [{r.second_half.iqm_low:.1f}, {r.second_half.iqm_high:.1f}] "
        "(bootstrap over runs)")
    return (f"{label}, across {r.runs} runs: second half's mean {r.second_half.text()}{iqm}\n"
            f"{' ' * len(label)}  mean of the last three {r.last3.text()}; best {r.best.text()} (each run's "
            f"highest evaluation: biased up)\n"
            f"{' ' * len(label)}  37 s first at {minutes(r.first_at_37)} min, held from {minutes(r.held_from_37)} min")


@dataclass(frozen=True)
class SelfPlay:
    """The self-play games (network plus search) an actor played with one weights version."""

    version: int
    episodes: int
    mean_return: float
    std_return: float


def selfplay_returns(replay_dir: Path) -> dict[int, SelfPlay]:
    """Per weights version, the returns of the episodes stored in a replay's store (read-only)."""
    path = Path(replay_dir) / REPLAY_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no replay store at {path}")
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        rows = ReturnsByVersion(returns_by_version(db)).message()
    finally:
        db.close()
    return {int(v): SelfPlay(int(v), int(n), float(m), float(sd))
            for v, n, m, sd in zip(rows.versions, rows.episodes, rows.mean, rows.std)}


def draw_references(ax: Axes) -> None:
    """The thesis's final results and the baselines as horizontal lines on `ax`."""
    for agent, value in THESIS_RESULTS:
        ax.axhline(value, color="0.35", linestyle="--", linewidth=0.9)
        ax.annotate(f"thesis {agent.upper()} {value:g} s (~96 h)", (0, value), xytext=(2, 2),
                    textcoords="offset points", fontsize=7, color="0.3", xycoords=("axes fraction", "data"))
    for name, value in BASELINES:
        ax.axhline(value, color="0.65", linestyle=":", linewidth=0.9)
        ax.annotate(f"{name} {value:g} s", (1, value), xytext=(-2, -9), textcoords="offset points",
                    fontsize=7, color="0.45", ha="right", xycoords=("axes fraction", "data"))


def _figure() -> tuple[Any, Figure, Axes]:
    """matplotlib (imported only when a plot is asked for), a figure and its axes."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5), dpi=110)
    return plt, fig, ax


def _draw_run(ax: Axes, records: Sequence[EvalRecord], label: str, games: dict[int, SelfPlay] | None,
              games_label: str) -> Line2D:
    """One run's evaluations with their 95% band over the episodes, and where `games` has
    them its versions' self-play returns dashed in the same colour; the line."""
    rs = sorted(records, key=lambda r: r.version)
    x = np.array([r.train_time / 60 for r in rs])
    y = np.array([r.mean_return for r in rs])
    h = np.array([half_width(r) for r in rs])
    (line,) = ax.plot(x, y, marker="o", markersize=3, linewidth=1.4, label=label)
    ax.fill_between(x, y - h, y + h, color=line.get_color(), alpha=0.18, linewidth=0)
    at = [(r.train_time / 60, games[r.version].mean_return) for r in rs if games and r.version in games]
    if at:
        ax.plot([t for t, _ in at], [m for _, m in at], linestyle="--", linewidth=1.0, color=line.get_color(),
                alpha=0.8, label=games_label)
    return line


def _save(plt: Any, fig: Figure, ax: Axes, path: Path, ylabel: str, title: str) -> Path:
    """The references, axes and legend, then the PNG at `path`."""
    draw_references(ax)
    ax.set_xlabel("training time (minutes)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, bbox_to_anchor=(0.0, 0.93))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_seeds(agents: dict[str, Sequence[Sequence[EvalRecord]]], path: Path, title: str = "",
               selfplay: dict[str, Sequence[dict[int, SelfPlay]]] | None = None) -> Path:
    """A PNG like the thesis's Figure 8.3: one line per agent against training minutes. One
    seed: its evaluations with the 95% band over the episodes; several: their mean on a common
    time grid (up to the shortest seed's last evaluation) with the band from the lowest to the
    highest seed, each seed drawn thin. With `selfplay` (per agent, per seed: version ->
    SelfPlay), the self-play return (search included) of the evaluated versions, dashed."""
    plt, fig, ax = _figure()
    for agent, seeds in agents.items():
        curves = [sorted(rs, key=lambda r: r.version) for rs in seeds if rs]
        if not curves:
            continue
        if len(curves) == 1:
            _draw_run(ax, curves[0], f"{agent} (95% band, episodes)", next(iter((selfplay or {}).get(agent, ())), None),
                      f"{agent}: self-play, as played (search or ε-greedy)")
            continue
        end = min(rs[-1].train_time for rs in curves) / 60
        grid = np.linspace(0.0, end, 60) if end > 0 else np.zeros(1)
        ys = np.array([np.interp(grid, [r.train_time / 60 for r in rs], [r.mean_return for r in rs])
                       for rs in curves])
        (line,) = ax.plot(grid, ys.mean(axis=0), linewidth=1.6, label=f"{agent} (mean of {len(curves)} seeds, range)")
        ax.fill_between(grid, ys.min(axis=0), ys.max(axis=0), color=line.get_color(), alpha=0.18, linewidth=0)
        for rs in curves:
            ax.plot([r.train_time / 60 for r in rs], [r.mean_return for r in rs], color=line.get_color(),
                    linewidth=0.7, alpha=0.4)
    return _save(plt, fig, ax, path, "mean survival, network-only episodes (s)",
                 title or "Evaluation return per weights version")


def plot(runs: Mapping[str, Sequence[EvalRecord]], path: Path, title: str = "",
         selfplay: dict[str, dict[int, SelfPlay]] | None = None) -> Path:
    """A PNG of evaluation return against training minutes, one line (and 95% band) per run;
    with `selfplay`, each run's self-play return per version (search included) dashed beside it."""
    plt, fig, ax = _figure()
    for label, records in runs.items():
        _draw_run(ax, records, f"{label}: network alone", (selfplay or {}).get(label),
                  f"{label}: self-play with search")
    return _save(plt, fig, ax, path, "mean survival, 50 network-only episodes (s)",
                 title or "Evaluation return per weights version (95% band over the episodes)")
