"""One leg of `tat compare` from start to drained (`LegRun`): its `tat run` system started, or
resumed for the rest of its budget, then its actors and learner stopped and its newest version
evaluated; the finished legs' evaluations written into its dashboard history first
(`seed_history`), and the status line of the legs running."""
from __future__ import annotations

import math
import signal
import sys
import time

from tat.bus.lifecycle import write_atomically
from tat.compare_config import CompareConfig
from tat.compare_results import Leg, eval_records, format_duration
from tat.dashboard.evals import HISTORY_FILE, EvalPoint, history_line
from tat.learner.checkpoint import published_version
from tat.run import start_services
from tat.run_settings import RUN_FILE, save_settings
from tat.supervise import Child, Keeper, Supervisor


def seed_history(leg: Leg, finished: list[Leg]) -> None:
    """Write the finished legs' evaluations into `leg`'s dashboard history (once)."""
    path = leg.directory / "learner" / HISTORY_FILE
    if path.exists():
        return
    lines = []
    for other in finished:  # one line per run (variants of one agent share its colour)
        for r in eval_records(other):
            lines.append(history_line(EvalPoint(r.run, r.version, r.mean_return, r.episodes, r.train_time,
                                                r.wall_time, r.std_return), other.agent))
    write_atomically(path, "".join(lines))


class LegRun:
    """One leg's processes, from start to drained."""

    def __init__(self, config: CompareConfig, leg: Leg, dashboard: str | None) -> None:
        self.leg, self.config = leg, config
        self.run = config.leg_config(leg, dashboard)
        self.spent = float(leg.progress().get("elapsed_s", 0.0))
        self.sup = Supervisor(self.run.root / "logs")
        self.keeper = Keeper(self.sup)
        self.started = 0.0
        self.drain_until: float | None = None
        self.target = -1
        self.stopping: list[Child] = []
        self.stop_deadline = 0.0
        self.finished = False

    def start(self) -> None:
        resumed = (self.run.root / RUN_FILE).is_file()
        save_settings(self.run)
        start_services(self.sup, self.run)
        self.started = time.monotonic()
        print(f"{stamp()}{self.leg.name}: {'resumed' if resumed else 'started'} ({self.run.actors} actors x "
              f"{self.run.games} games, {format_duration(self.spent)} of {format_duration(self.config.budget_s)} "
              f"spent before)", flush=True)

    @property
    def elapsed(self) -> float:
        return self.spent + (time.monotonic() - self.started if self.started and self.drain_until is None else 0.0)

    def poll(self) -> None:
        """Restart what died and save progress; at the budget, stop the actors and the
        learner; once they are gone and the newest version is evaluated, finish. Never waits:
        legs side by side are polled in turn."""
        if self.finished:
            return
        if self.drain_until is None:
            for event in self.keeper.check():
                print(f"{stamp()}{self.leg.name}: {event}", file=sys.stderr, flush=True)
            self.leg.record(self.elapsed, False)
            if self.elapsed >= self.config.budget_s:
                self._begin_drain()
            return
        stopping = [c for c in self.stopping if c.alive]
        if stopping:
            if time.monotonic() < self.stop_deadline:
                return
            for child in stopping:  # past its grace: killed (Supervisor.stop)
                self.sup.stop(child)
        if self.target < 0:
            version = published_version(self.run.root / "learner")
            self.target = version // self.run.eval_every * self.run.eval_every
            self.drain_until = time.monotonic() + self.config.drain_s
            print(f"{stamp()}{self.leg.name}: budget spent; actors and learner stopped at version {version}, "
                  "waiting for its evaluation", flush=True)
        newest = newest_evaluated(self.leg)
        if newest >= self.target or time.monotonic() >= self.drain_until:
            if newest < self.target:
                print(f"{stamp()}{self.leg.name}: version {self.target} not evaluated within --drain "
                      f"{self.config.drain_s:g} s; the newest evaluated is {newest}", file=sys.stderr, flush=True)
            self.stop()
            self.leg.record(self.spent, True)
            self.finished = True
            print(f"{stamp()}{self.leg.name}: done ({format_duration(self.spent)}; newest version evaluated "
                  f"{newest})", flush=True)

    def _begin_drain(self) -> None:
        """The budget is spent: keep the time, and ask the actors and the learner to stop."""
        self.spent = self.elapsed
        self.drain_until = math.inf  # until the learner is gone and its last version known
        self.leg.record(self.spent, False)
        self.stopping = [c for c in self.sup.children if c.name.startswith("actor-") or c.name == "learner"]
        for child in self.stopping:
            if child.alive:
                child.proc.send_signal(signal.SIGTERM)
        self.stop_deadline = time.monotonic() + self.sup.grace_s

    def stop(self) -> None:
        """Stop every process of the leg (the learner checkpoints) and keep the time spent."""
        if self.drain_until is None and self.started:
            self.spent = self.elapsed
            self.leg.record(self.spent, False)
        self.sup.stop_all()


def newest_evaluated(leg: Leg) -> int:
    records = eval_records(leg)
    return max((r.version for r in records), default=-1)


def stamp() -> str:
    return time.strftime("%H:%M:%S ")


def status(runs: list[LegRun], done: int, total: int) -> str:
    parts = []
    for r in runs:
        if r.finished:
            continue
        phase = "draining" if r.drain_until is not None else \
            f"{format_duration(r.elapsed)} of {format_duration(r.config.budget_s)}"
        evals = eval_records(r.leg)
        latest = f"latest eval v{evals[-1].version} {evals[-1].mean_return:.1f} s" if evals else "no eval yet"
        parts.append(f"{r.leg.name} {phase}, {latest}")
    return " | ".join([f"{stamp()}compare {done}/{total} legs done", *parts])
