"""The thesis metric for the dashboard: evaluation results of every run on the router.

The evaluator of each run publishes an `EvalResult` per weights version on
tat/<run>/eval/<version> (mean return of 50 network-only episodes, and the learner's training
time at that version). `EvalBoard` listens to tat/*/eval/*, so runs of different agents
sharing a router draw one line each on one chart; a run's agent kind is this learner's own
or, for other runs, what their actors' heartbeats say (actor/agent/<kind> = 1).

Results only travel once, so the board appends each one it sees to a JSON-lines file (in
the learner's checkpoint directory) and reads it back at start: a restarted learner still
draws the whole curve. `tat eval --report` stays the complete record.
"""
from __future__ import annotations

import json
import logging
import os
import statistics
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tat.bus.runfiles import leg_setting
from tat.bus.schemas import AGENTS, EvalResult, Metrics, SchemaError, decode
from tat.bus.session import payload_of
from tat.bus.stats import BASELINES, THESIS_HOURS, THESIS_RESULTS, across_runs, ci95
from tat.bus.stats import second_half as second_half_of
from tat.dashboard.series import finite

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)

UNKNOWN = "unknown"
HISTORY_FILE = "dashboard-evals.jsonl"
"""The board's history in the learner's checkpoint directory: one `history_line` per result."""
MAX_RUNS = 16
MAX_PER_RUN = 20_000


@dataclass(frozen=True)
class EvalPoint:
    run: str
    version: int
    mean_return: float
    episodes: int
    train_time: float
    """The learner's training wall time at this version, seconds."""
    wall_time: float
    """Seconds the evaluation took."""
    std_return: float | None = None
    """Standard deviation over the episodes (None in history written before it was sent)."""


@dataclass(frozen=True)
class SelfPlayPoint:
    """The stored self-play episodes of one weights version (network plus search)."""

    version: int
    train_time: float
    """The learner's training wall time at this version, seconds."""
    episodes: int
    mean_return: float
    std_return: float


class EvalBoard:
    """Evaluation results by run, with each run's agent kind (thread-safe)."""

    def __init__(self, own_run: str, own_agent: str, history: Path | None = None) -> None:
        self.own_run = own_run
        self._lock = threading.Lock()
        self._points: dict[str, dict[int, EvalPoint]] = {}
        self._agents: dict[str, str] = {own_run: own_agent}
        self._unsaved: list[EvalPoint] = []
        self._selfplay: list[SelfPlayPoint] = []
        """The own run's self-play returns per version (`set_selfplay`; not kept in the history)."""
        self._subscribers: list = []
        self.history = history
        if history is not None:
            self._load(history)

    def listen(self, session: zenoh.Session) -> EvalBoard:
        """Subscribe to every run's eval results and actor heartbeats."""
        self._subscribers = [session.declare_subscriber("tat/*/eval/*", self._on_eval),
                             session.declare_subscriber("tat/*/metrics/actor/*", self._on_actor)]
        return self

    def close(self) -> None:
        for s in self._subscribers:
            s.undeclare()
        self._subscribers = []
        self.save()

    # --- input --------------------------------------------------------------------------

    def _on_eval(self, sample: zenoh.Sample) -> None:
        try:
            result = decode(payload_of(sample), EvalResult)
        except SchemaError:
            return
        key = str(sample.key_expr).split("/")
        if key[-1] == str(result.version):  # filed under its key's version or not at all
            self.add(key[1], result)

    def _on_actor(self, sample: zenoh.Sample) -> None:
        run = str(sample.key_expr).split("/")[1]
        if run in self._agents:
            return
        try:
            values = decode(payload_of(sample), Metrics).values
        except SchemaError:
            return
        kinds = [a for a in AGENTS if values.get(f"actor/agent/{a}") == 1.0]
        if kinds:
            with self._lock:
                if len(self._agents) < MAX_RUNS * 4:
                    self._agents.setdefault(run, kinds[0])

    def add(self, run: str, result: EvalResult) -> None:
        point = EvalPoint(run, result.version, result.mean_return, result.episodes, result.train_time,
                          result.wall_time, result.std_return)
        with self._lock:
            if self._store(point):
                self._unsaved.append(point)

    def _store(self, point: EvalPoint) -> bool:
        """Keep `point` (caller holds the lock); False when the run or per-run caps are hit."""
        runs = self._points
        if point.run not in runs and len(runs) >= MAX_RUNS:
            return False
        versions = runs.setdefault(point.run, {})
        if point.version not in versions and len(versions) >= MAX_PER_RUN:
            versions.pop(min(versions))
        versions[point.version] = point
        return True

    def set_selfplay(self, points: list[SelfPlayPoint]) -> None:
        """The own run's self-play returns, every version at once (the replay's newest answer)."""
        with self._lock:
            self._selfplay = sorted(points, key=lambda p: p.version)[-MAX_PER_RUN:]

    def train_times(self, run: str) -> dict[int, float]:
        """Version -> training seconds of the run's evaluated versions."""
        with self._lock:
            return {v: p.train_time for v, p in self._points.get(run, {}).items()}

    def points(self, run: str) -> list[EvalPoint]:
        """The run's evaluations, oldest version first (the learner's TensorBoard curves)."""
        with self._lock:
            return sorted(self._points.get(run, {}).values(), key=lambda p: p.version)

    def selfplay(self) -> list[SelfPlayPoint]:
        """The own run's self-play returns per version, oldest first (the newest `set_selfplay`)."""
        with self._lock:
            return list(self._selfplay)

    # --- persistence --------------------------------------------------------------------

    def _load(self, path: Path) -> None:
        try:
            lines = path.read_text(errors="replace").splitlines()[-MAX_RUNS * MAX_PER_RUN:]
        except FileNotFoundError:
            return
        except OSError as exc:
            log.warning("dashboard: cannot read %s: %s", path, exc)
            return
        bad = 0
        for line in lines:
            try:
                item = json.loads(line)
                agent = item.pop("agent", UNKNOWN)
                point = EvalPoint(**item)
            except (ValueError, TypeError):
                bad += 1
                continue
            self._store(point)
            if agent != UNKNOWN:
                self._agents.setdefault(point.run, agent)
        if bad:
            log.warning("dashboard: skipped %d unreadable lines of %s", bad, path)

    def save(self) -> None:
        """Append the results not written yet (called from the collector's thread), synced
        before it returns, since a restart reloads the history. An append, not a replace
        (`write_atomically`): a line a crash tore is one `_load` skips."""
        with self._lock:
            pending, self._unsaved = self._unsaved, []
            agents = dict(self._agents)
        if self.history is None or not pending:
            return
        try:
            self.history.parent.mkdir(parents=True, exist_ok=True)
            with open(self.history, "a") as out:
                for p in pending:
                    out.write(history_line(p, agents.get(p.run, UNKNOWN)))
                out.flush()
                os.fsync(out.fileno())
        except OSError as exc:
            log.warning("dashboard: cannot append to %s: %s", self.history, exc)

    # --- output -------------------------------------------------------------------------

    def count(self, run: str) -> int:
        with self._lock:
            return len(self._points.get(run, {}))

    def latest(self, run: str) -> EvalPoint | None:
        with self._lock:
            versions = self._points.get(run)
            return versions[max(versions)] if versions else None

    def best(self, run: str) -> EvalPoint | None:
        """The run's best evaluated version (the first of equals)."""
        with self._lock:
            versions = self._points.get(run)
            return max(sorted(versions.values(), key=lambda p: p.version), key=lambda p: p.mean_return) \
                if versions else None

    def snapshot(self, points: int) -> dict:
        """The /api/eval document: one line per run (own run first), references, baselines."""
        with self._lock:
            runs = {run: sorted(v.values(), key=lambda p: p.version) for run, v in self._points.items()}
            agents = dict(self._agents)
            selfplay = list(self._selfplay)
        order = sorted(runs, key=lambda r: (r != self.own_run, r))
        lines = [{"run": run, "agent": agents.get(run, UNKNOWN), "own": run == self.own_run,
                  "points": _thin(runs[run], points)} for run in order]
        if self.own_run not in runs:
            lines.insert(0, {"run": self.own_run, "agent": agents[self.own_run], "own": True, "points": []})
        lines[0]["selfplay"] = [_selfplay_json(p) for p in _every_kth(selfplay, points)]
        return {
            "x": "train_hours", "y": "mean_return_s", "updated": time.time(), "lines": lines,
            "across_runs": settings_across_runs(runs),
            "references": [{"agent": a, "mean_return": r, "train_hours": THESIS_HOURS,
                            "source": "thesis Table 8.1"} for a, r in THESIS_RESULTS],
            "baselines": [{"policy": p, "mean_return": r, "source": "docs/benchmarks.md (Simulator)"}
                          for p, r in BASELINES],
        }


def second_half(points: list[EvalPoint]) -> float | None:
    """A run's figure for comparing runs: the mean of its evaluations from half its newest
    training time on (at the end of a 30-minute run, docs/results.md's "second half")."""
    if not points:
        return None
    return statistics.fmean(second_half_of([p.train_time for p in points], [p.mean_return for p in points]))


def settings_across_runs(runs: dict[str, list[EvalPoint]]) -> list[dict]:
    """For each setting with two or more runs on the router (the seeds of a `tat compare`
    leg: <agent>[-<variant>]-s<seed>), the mean of the runs' second halves with Student's t
    95% interval across the runs: what another run of the setting may give, unlike the band
    of one evaluation's episodes."""
    by_setting: dict[str, list[tuple[str, float]]] = {}
    for run, points in sorted(runs.items()):
        setting, figure = leg_setting(run), second_half(points)
        if setting is not None and figure is not None:
            by_setting.setdefault(setting, []).append((run, figure))
    rows = []
    for setting, figures in sorted(by_setting.items()):
        if len(figures) < 2:
            continue
        spread = across_runs([f for _, f in figures])
        rows.append({"setting": setting, "runs": [r for r, _ in figures],
                     "second_half": [finite(f) for _, f in figures], "mean": finite(spread.mean),
                     "half_width": finite(spread.half_width),
                     "lowest": finite(spread.lowest), "highest": finite(spread.highest)})
    return rows


def history_line(point: EvalPoint, agent: str) -> str:
    """One line of a board's history file, as `EvalBoard` reads it back at start (`tat
    compare` writes the finished runs of a comparison into the next run's, so that its
    dashboard draws them beside the run in progress)."""
    return json.dumps({**asdict(point), "agent": agent}) + "\n"


def half_width(std: float | None, n: int) -> float | None:
    """ci95, or None where the spread is not known."""
    return None if std is None else finite(ci95(std, n))


def _point_json(p: EvalPoint) -> dict:
    return {"version": p.version, "train_hours": finite(p.train_time / 3600.0), "mean_return": finite(p.mean_return),
            "episodes": p.episodes, "wall_time_s": finite(p.wall_time),
            "half_width": half_width(p.std_return, p.episodes)}


def _selfplay_json(p: SelfPlayPoint) -> dict:
    return {"version": p.version, "train_hours": finite(p.train_time / 3600.0), "mean_return": finite(p.mean_return),
            "episodes": p.episodes, "half_width": half_width(p.std_return, p.episodes)}


def _every_kth(points: list, n: int) -> list:
    """At most n points: every k-th version, always the newest (the points are already means)."""
    if len(points) > n:
        step = -(-len(points) // n)
        points = points[-1::-step][::-1]
    return points


def _thin(points: list[EvalPoint], n: int) -> list[dict]:
    return [_point_json(p) for p in _every_kth(points, n)]
