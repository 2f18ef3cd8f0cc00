"""`tat compare`: the thesis's comparison (Table 8.1, Figure 8.3) on one budget, repeatable.

Each agent (and seed) is one *leg*: a whole `tat run` system (`tat.run.start_services`)
trained for the same wall-clock budget, one leg after the other or, with --side-by-side,
all at once with the actors split between them. An ablation compares *variants* instead: the
same agent with other `tat run` settings (`--variant m16="--nodes 16"`), each variant of each
agent its own legs. Every leg shares one router (the legs' keys are
tat/<agent>[-<variant>]-s<seed>/…), with one ACL for all their runs and a password per role
and actor (`CompareConfig.write_access`), so the dashboard of the running leg's learner draws
every leg's evaluations on one chart; the finished legs' results are written into the next leg's
dashboard history (`tat.dashboard.evals.history_line`) for the same reason.

When a leg's budget is spent its actors and learner stop (the learner checkpoints), the
evaluator is given --drain seconds to evaluate the newest version, and the rest stops. The
comparison's directory holds compare.json (its settings), one run directory per leg (with
leg.json: the wall-clock seconds spent and whether it is done), and at the end results.json
(every number), results.md (the table) and compare.png (the plot). An interrupted
comparison continues where it stopped: done legs are kept, a leg cut short resumes from its
checkpoint and store for the rest of its budget.

After the legs, each search agent's best version (the one its evaluator kept) is also played
as the agent plays it, network plus search at the leg's settings, on the same episodes' seeds
as the network alone (`tat eval --with-search`, `tat.evaluator.searched`): the table shows
what the search adds. Each leg's answer is kept in its searched.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tat.actor.config import ActorConfig
from tat.bus.access import AccessFiles, write_access
from tat.bus.lifecycle import configure_logging, stop_on_signals, write_atomically
from tat.bus.options import HelpFormatter, argv
from tat.bus.schemas import AGENTS
from tat.compare_results import (
    REBEST_FILE,
    SEARCHED_FILE,
    Leg,
    entry_label,
    eval_records,
    format_duration,
    leg_name,
    report_text,
    write_results,
)
from tat.dashboard.evals import HISTORY_FILE, EvalPoint, history_line
from tat.evaluator.main import SEARCH_OPTIONS
from tat.learner.checkpoint import published_version
from tat.run import dashboard_url, start_router, start_services
from tat.run_cli import add_run_args, given, group_of, option_group
from tat.run_config import RunConfig, RunSettingsError, service_config
from tat.run_settings import RUN_FILE, as_made, save_settings
from tat.supervise import Child, GiveUp, Keeper, Supervisor

SETTINGS_FILE = "compare.json"
SHARED_FLAGS = ("actors", "games", "nodes", "network", "learning_rate", "schedule", "replay_ratio", "publish_every",
                "weights_average", "value_mix", "value_bootstrap", "episodes_per_update", "rollout_weight",
                "rollout_policy", "root_selection", "fast_fraction", "fast_nodes", "forced_playouts", "gumbel_q_floor",
                "graph_search", "reanalyse", "window",
                "eval_episodes", "max_time")
"""The `tat run` settings every leg shares (each leg's agent, run name, directory and seed are its own)."""
VARIANT_FLAGS = tuple(name for name in SHARED_FLAGS if name != "actors")
"""What a variant may change: the actors are the machine's, the same for every leg."""
STATUS_EVERY_S = 10.0
POLL_S = 1.0


# === Settings ===========================================================================

VARIANT_NAME = re.compile(r"[a-z0-9][a-z0-9.]{0,23}")
"""A variant's name: part of its legs' run names (tat/<agent>-<variant>-s<seed>/…)."""
DURATION = re.compile(r"(?:(?P<h>\d+(?:\.\d+)?)h)?(?:(?P<m>\d+(?:\.\d+)?)m)?(?:(?P<s>\d+(?:\.\d+)?)s)?")


def parse_duration(text: str) -> float:
    """Seconds in '90s', '30m', '2h' or '1h30m' (ValueError for anything else)."""
    match = DURATION.fullmatch(text.strip().lower())
    if not text.strip() or match is None or not any(match.groups()):
        raise ValueError(f"{text!r} is not a duration such as 90s, 30m, 2h or 1h30m")
    parts = match.groupdict()
    return sum(float(parts[u] or 0) * k for u, k in (("h", 3600), ("m", 60), ("s", 1)))


@dataclass(frozen=True)
class CompareConfig:
    """A comparison: which agents and seeds, the budget of each, and the settings they share."""

    budget_s: float
    """Wall-clock seconds each leg runs (processes up; the drain comes on top)."""
    agents: tuple[str, ...] = ("dqn", "expi", "expire")
    seeds: int = 1
    side_by_side: bool = False
    """All legs at once, the actors split between them, instead of one after the other."""
    shared: RunConfig = field(default_factory=RunConfig)
    """What every leg runs with (its agent, run name, directory and seed replaced per leg)."""
    directory: Path = Path("runs/compare")
    drain_s: float = 300.0
    """Seconds the evaluator may take, after a leg's budget, to evaluate its newest version."""
    variants: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = ()
    """(name, the RunConfig settings it changes) of each variant; none: every agent as `shared`."""
    search_episodes: int | None = None
    """Episodes of each search leg's best version played with and without its search on the
    same seeds (None: as many as --eval-episodes; 0: none)."""
    rebest_episodes: int = 200
    """Episodes of each leg's best version played again by the network alone on fresh seeds
    (0: none): the best of many noisy evaluations is biased upward, this figure is not."""

    def __post_init__(self) -> None:
        problems = []
        names = [name for name, _ in self.variants]
        for name in names:
            if not VARIANT_NAME.fullmatch(name):
                problems.append(f"--variant name {name!r} must match {VARIANT_NAME.pattern}")
        if len(set(names)) != len(names):
            problems.append(f"--variant names one variant twice: {', '.join(names)}")
        for name, settings in self.variants:
            for agent in self.agents:  # each leg's settings are the variant's with its agent
                try:
                    replace(self.shared, **dict(settings), agent=agent)
                except RunSettingsError as exc:
                    problems.append(f"--variant {name} ({agent}): {exc}")
        if not self.budget_s > 0:
            problems.append(f"--budget must be positive, not {self.budget_s:g} s")
        unknown = [a for a in self.agents if a not in AGENTS]
        if unknown or not self.agents:
            problems.append(f"--agents takes a comma-separated list of {', '.join(AGENTS)}, not "
                            f"{','.join(self.agents)!r}")
        if len(set(self.agents)) != len(self.agents):
            problems.append(f"--agents names an agent twice: {','.join(self.agents)}")
        if self.seeds < 1:
            problems.append(f"--seeds must be at least 1, not {self.seeds}")
        if self.drain_s < 0:
            problems.append(f"--drain must be at least 0, not {self.drain_s:g}")
        if self.search_episodes is not None and self.search_episodes < 0:
            problems.append(f"--search-episodes must be at least 0, not {self.search_episodes}")
        if self.rebest_episodes < 0:
            problems.append(f"--rebest-episodes must be at least 0, not {self.rebest_episodes}")
        if problems:
            raise RunSettingsError("; ".join(problems))

    @property
    def entries(self) -> list[tuple[str, str]]:
        """(agent, variant) of every line of the table, in order ("" without variants)."""
        return [(agent, name) for agent in self.agents for name in ([n for n, _ in self.variants] or [""])]

    @property
    def legs(self) -> list[Leg]:
        """Seed by seed, entry by entry: an interrupted comparison has every entry's first seed first."""
        return [Leg(agent, seed, self.directory / leg_name(agent, variant, seed), variant)
                for seed in range(1, self.seeds + 1) for agent, variant in self.entries]

    def leg_config(self, leg: Leg, dashboard: str | None) -> RunConfig:
        """The run of `leg`: the shared settings and its variant's, with its agent, name,
        directory, seed and actors."""
        actors = max(1, self.shared.actors // len(self.legs)) if self.side_by_side else self.shared.actors
        settings = dict(dict(self.variants).get(leg.variant, ()))
        return replace(self.shared, **settings, agent=leg.agent, run=leg.name, directory=leg.directory,
                       seed=leg.seed, actors=actors, dashboard=dashboard)

    @property
    def access(self) -> AccessFiles:
        """The passwords and the ACL of every leg, for the one router they share."""
        return AccessFiles(self.directory / "access")

    def write_access(self) -> AccessFiles | None:
        """With --secure (the default): one ACL for every leg's run on the shared router, one
        password per role and per actor id (a leg's actor-0 logs in as actor-0 in its own run
        only), kept by a resume; each leg's <leg>/access names these files (`tat.run_config.RunConfig.access`).
        None with --no-secure."""
        if not self.shared.secure:
            return None
        legs = self.legs
        ids = sorted({i for leg in legs for i in self.leg_config(leg, None).actor_ids}, key=lambda i: int(i[6:]))
        files = write_access(self.access.directory, [leg.name for leg in legs], actors=ids, keep_passwords=True)
        for leg in legs:
            link = self.leg_config(leg, None).access.directory
            link.parent.mkdir(parents=True, exist_ok=True)
            if not link.is_symlink():
                if link.exists():
                    shutil.rmtree(link)  # a leg of a comparison from before it had one ACL for all
                link.symlink_to(os.path.relpath(files.directory, link.parent), target_is_directory=True)
        return files

    @property
    def labels(self) -> list[str]:
        """How the table and the plot name each entry, in order."""
        return [entry_label(agent, variant) for agent, variant in self.entries]

    @property
    def searched_episodes(self) -> int:
        return self.shared.eval_episodes if self.search_episodes is None else self.search_episodes

    def to_dict(self) -> dict[str, Any]:
        shared = {name: getattr(self.shared, name) for name in SHARED_FLAGS}
        doc: dict[str, Any] = {"budget_s": self.budget_s, "agents": list(self.agents), "seeds": self.seeds,
                               "side_by_side": self.side_by_side, "shared": shared}
        if self.variants:
            doc["variants"] = {name: dict(settings) for name, settings in self.variants}
        if self.search_episodes is not None:  # absent: the default (and comparisons from before it existed)
            doc["search_episodes"] = self.search_episodes
        if self.rebest_episodes != CompareConfig.rebest_episodes:  # the same
            doc["rebest_episodes"] = self.rebest_episodes
        return doc


def parse_variant(text: str) -> tuple[str, tuple[tuple[str, Any], ...]]:
    """NAME=FLAGS (FLAGS: `tat run` flags among SHARED_FLAGS, possibly none) -> (name, settings)."""
    name, sep, flags = text.partition("=")
    if not sep:
        raise ValueError(f"--variant {text!r} is not NAME=FLAGS (e.g. m16=\"--nodes 16\", or base= for the shared "
                         "settings)")
    parser = argparse.ArgumentParser(prog=f"--variant {name}", add_help=False, exit_on_error=False)
    add_run_args(parser, RunConfig(), VARIANT_FLAGS)
    try:
        args, extra = parser.parse_known_args(shlex.split(flags))
    except (argparse.ArgumentError, ValueError, SystemExit) as exc:  # SystemExit: argparse's usage errors
        raise ValueError(f"--variant {name}: {exc}") from None
    if extra:
        raise ValueError(f"--variant {name}: {' '.join(extra)} is not a setting a variant may change "
                         f"({', '.join('--' + f.replace('_', '-') for f in VARIANT_FLAGS)})")
    settings = {k: v for k, v in given(args, VARIANT_FLAGS).items() if k not in ("port", "dashboard")}
    return name.strip(), tuple(sorted(settings.items()))


def load_settings(directory: Path) -> dict[str, Any] | None:
    path = directory / SETTINGS_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise RunSettingsError(f"{path} cannot be read ({exc}); fix or delete it") from None


def check_resume(config: CompareConfig) -> bool:
    """True if `config.directory` holds this comparison already (resume), False if it is new;
    RunSettingsError if it holds another one."""
    saved = load_settings(config.directory)
    if saved is None:
        return False
    mine = json.loads(json.dumps(config.to_dict()))  # the types JSON gives back
    # A setting added since the comparison was started had its default then (or what the run did without it).
    defaults = json.loads(json.dumps({name: getattr(RunConfig(), name) for name in SHARED_FLAGS if name != "actors"}))
    theirs_shared = {**defaults, **as_made(saved.get("shared") or {})}
    ours_shared = mine.pop("shared")
    saved = {k: v for k, v in saved.items() if k != "shared"}
    clash = {k: (saved.get(k), mine.get(k)) for k in sorted(set(saved) | set(mine)) if saved.get(k) != mine.get(k)}
    clash.update({k: (theirs_shared.get(k), ours_shared.get(k)) for k in sorted(set(theirs_shared) | set(ours_shared))
                  if theirs_shared.get(k) != ours_shared.get(k)})
    if clash:
        said = "; ".join(f"{k}: it has {a!r}, this command asks for {b!r}" for k, (a, b) in clash.items())
        raise RunSettingsError(f"{config.directory} holds another comparison ({said}). Resume it with the same "
                               f"options (its {SETTINGS_FILE} holds them), or choose another --dir")
    return True


# === Legs ===============================================================================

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


# === Running ============================================================================

def run_comparison(config: CompareConfig, stop: threading.Event) -> int:
    """Run every leg not done yet; 0 when all are, 1 if stopped or a leg gave up."""
    legs = config.legs
    todo = [leg for leg in legs if not leg.progress().get("done")]
    with Supervisor(config.directory / "logs") as routers:
        if todo:
            # One router for every leg, with one ACL for all their runs (`CompareConfig.write_access`);
            # each leg's weights are signed by its own learner.
            start_router(routers, config.shared, shared=config.write_access())
        router_keeper = Keeper(routers)
        waves = [todo] if config.side_by_side else [[leg] for leg in todo]
        for wave in waves:
            for leg in wave:
                seed_history(leg, [other for other in legs if other.progress().get("done")])
            runs = [LegRun(config, leg, config.shared.dashboard if i == 0 else None) for i, leg in enumerate(wave)]
            if config.shared.dashboard and runs:
                print(f"dashboard: {dashboard_url(config.shared.dashboard)} (once {runs[0].leg.name}'s learner "
                      "is up)", flush=True)
            try:
                for r in runs:
                    r.start()
                next_status = time.monotonic() + STATUS_EVERY_S
                while not all(r.finished for r in runs):
                    if stop.wait(POLL_S):
                        print(f"{stamp()}stopping every process (the learners checkpoint) …", flush=True)
                        return 1
                    for event in router_keeper.check():
                        print(f"{stamp()}{event}", file=sys.stderr, flush=True)
                    for r in runs:
                        r.poll()
                    if time.monotonic() >= next_status:
                        next_status += STATUS_EVERY_S
                        done = sum(1 for leg in legs if leg.progress().get("done"))
                        print(status(runs, done, len(legs)), flush=True)
            except GiveUp as exc:
                print(f"{stamp()}stopping: {exc}", file=sys.stderr, flush=True)
                return 1
            finally:
                for r in runs:
                    if not r.finished:
                        r.stop()
    for leg in legs:
        if not (rebest(config, leg, stop) and search_best(config, leg, stop)):
            print(f"{stamp()}stopped while {leg.name}'s best version was played again", flush=True)
            return 1
    return 0


REBEST_SEED = 1_000_000
"""The fresh seeds of a leg's best version are REBEST_SEED + its seed: neither the evaluator's
(which chose it) nor those of the same-seeds play (the leg's seed)."""


def rebest(config: CompareConfig, leg: Leg, stop: threading.Event) -> bool:
    """Play `leg`'s best version alone on fresh seeds, once (its rebest.json); False if `stop` came first."""
    path = leg.directory / REBEST_FILE
    episodes = config.rebest_episodes
    if episodes == 0 or path.exists():
        return True
    run = config.leg_config(leg, None)
    command = [sys.executable, "-m", "tat.cli", "eval", "--store", str(leg.directory / "eval"), "--weights", "best",
               "--episodes", str(episodes), "--max-time", str(run.max_time), "--seed", str(REBEST_SEED + leg.seed),
               "--json"]
    return play_best(leg, stop, command, path, f"its best version alone, {episodes} episodes on fresh seeds",
                     lambda r: f"version {r['version']} alone on fresh seeds: {r['network']['mean']:.1f} s",
                     {"seed": REBEST_SEED + leg.seed})


def search_best(config: CompareConfig, leg: Leg, stop: threading.Event) -> bool:
    """Play `leg`'s best version with and without its search on the same seeds, once (its
    searched.json); False if `stop` came first."""
    path = leg.directory / SEARCHED_FILE
    episodes = config.searched_episodes
    if leg.agent == "dqn" or episodes == 0 or path.exists():
        return True
    run = config.leg_config(leg, None)
    command = [sys.executable, "-m", "tat.cli", "eval", "--store", str(leg.directory / "eval"), "--weights", "best",
               "--episodes", str(episodes), "--max-time", str(run.max_time), "--seed", str(leg.seed), "--json",
               "--with-search", *argv(service_config(run, ActorConfig), SEARCH_OPTIONS)]
    return play_best(leg, stop, command, path,
                     f"its best version, {episodes} episodes with its search (M = {run.nodes}) and without, on "
                     "the same seeds",
                     lambda r: f"version {r['version']}: {r['network']['mean']:.1f} s alone, "
                               f"{r['searched']['mean']:.1f} s with its search")


def play_best(leg: Leg, stop: threading.Event, command: list[str], path: Path, doing: str,
              done: Callable[[dict[str, Any]], str], noted: dict[str, Any] | None = None) -> bool:
    """Run `tat eval --weights best ... --json` for `leg`, its answer kept in `path`; False if
    `stop` came first. A leg without a kept version, or whose play fails, is said and left out
    of that column (the failure is recorded too, so that a resume does not retry it for ever)."""
    print(f"{stamp()}{leg.name}: {doing} …", flush=True)
    began = time.monotonic()
    log = leg.directory / "logs" / f"{path.stem}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as err:
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=err, text=True)
        said = began
        while proc.poll() is None:
            if stop.wait(POLL_S):
                proc.send_signal(signal.SIGINT)  # its servers are stopped on the way out
                try:
                    proc.wait(30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(10)
                return False
            if time.monotonic() - said >= STATUS_EVERY_S * 6:
                said = time.monotonic()
                print(f"{stamp()}{leg.name}: still playing its best version ({said - began:.0f} s)", flush=True)
        out = proc.stdout.read() if proc.stdout else ""
    try:
        result = json.loads(out.strip().splitlines()[-1])
    except (IndexError, ValueError):
        result = None
    if proc.returncode != 0 or not isinstance(result, dict):
        tail = log.read_text().strip().splitlines()[-1:] or ["(no output)"]
        print(f"{stamp()}{leg.name}: its best version not played (exit {proc.returncode}): {tail[0]}",
              file=sys.stderr, flush=True)
        write_atomically(path, json.dumps({"failed": f"exit {proc.returncode}: {tail[0]}"}) + "\n")
        return True
    write_atomically(path, json.dumps({**result, **(noted or {})}, indent=1) + "\n")
    print(f"{stamp()}{leg.name}: {done(result)} ({time.monotonic() - began:.0f} s)", flush=True)
    return True


# === CLI ================================================================================

COMPARE_EXAMPLES = """\
Examples:
  tat compare --budget 30m                     # DQN, EXPI, EXPIRE: 30 min each
  tat compare --budget 30m --agents expire --variant m16="--nodes 16" --variant base=
  tat compare --budget 1h --seeds 2 --side-by-side --dir runs/compare-1h
  tat compare --report --dir runs/compare      # the results so far
"""
"""The commands `tat compare --help` ends with (the second: an ablation of M on EXPIRE)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("compare", help="DQN, EXPI and EXPIRE on one budget: the thesis's table and figure",
                              formatter_class=HelpFormatter, epilog=COMPARE_EXAMPLES,
                              description="The thesis's comparison (Table 8.1, Figure 8.3) on one budget. Runs each "
                                          "agent (and seed) as a whole system for --budget, then writes "
                                          "results.json, results.md and compare.png into --dir and prints the "
                                          "table; run it again to resume. The `tat run` options, from self-play on, "
                                          "are every leg's; a --variant changes them for its own legs.")
    comparison = option_group(p, "the comparison")
    comparison.add_argument("--budget", type=str, metavar="DURATION",
                            help="wall-clock time of each leg: 90s, 30m, 2h or 1h30m (required unless --report)")
    comparison.add_argument("--agents", default=",".join(CompareConfig.agents), metavar="A,B",
                            help=f"comma-separated agents among {', '.join(AGENTS)} (default %(default)s)")
    comparison.add_argument("--seeds", type=int, default=CompareConfig.seeds,
                            help="runs per agent, seeded 1..N (default %(default)s)")
    comparison.add_argument("--variant", action="append", default=[], metavar="NAME=FLAGS",
                            help="an ablation: each agent run with these `tat run` settings on top of the shared "
                                 "ones, one leg per variant (repeatable; base= is the shared settings alone), e.g. "
                                 "--variant m16=\"--nodes 16\" --variant base=")
    comparison.add_argument("--side-by-side", action="store_true",
                            help="run all legs at once, the actors split between them (default: one after the "
                                 "other)")
    comparison.add_argument("--dir", type=Path, default=CompareConfig.directory, dest="compare_dir", metavar="DIR",
                            help="where the comparison lives (default %(default)s)")
    comparison.add_argument("--report", action="store_true",
                            help="print the results of the comparison in --dir as they stand (legs still running "
                                 "or cut short included) and exit; nothing is started and nothing in --dir is "
                                 "written")
    after = option_group(p, "after the budget")
    after.add_argument("--drain", type=float, default=CompareConfig.drain_s, metavar="SECONDS",
                       help="after a leg's budget, how long its evaluator may take for the newest version "
                            "(default %(default)s)")
    after.add_argument("--search-episodes", type=int, default=None, metavar="N",
                       help="after the legs, each search leg's best version plays N episodes with its search and "
                            "N without, on the same seeds (default: --eval-episodes; 0: not)")
    after.add_argument("--rebest-episodes", type=int, default=CompareConfig.rebest_episodes, metavar="N",
                       help="after the legs, each leg's best version plays N episodes alone on fresh seeds: the "
                            "best of many noisy evaluations is biased upward, this is the figure to quote (default "
                            "%(default)s; 0: not)")
    add_run_args(p, RunConfig(), SHARED_FLAGS)
    group_of(p, "port").add_argument("--port", type=int, default=RunConfig.port,
                                     help="the shared router's port on 127.0.0.1 (default %(default)s)")
    group_of(p, "dashboard").add_argument("--dashboard", default=RunConfig.dashboard, metavar="HOST:PORT",
                                          help="the running leg's learner dashboard, or 'off' (default "
                                               "%(default)s)")
    p.set_defaults(func=_compare)


def config_from_args(args: argparse.Namespace) -> CompareConfig:
    shared = replace(RunConfig(), **given(args, SHARED_FLAGS))  # with --port and --dashboard ('off': None)
    return CompareConfig(budget_s=parse_duration(args.budget),
                         agents=tuple(a.strip() for a in args.agents.split(",") if a.strip()),
                         seeds=args.seeds, side_by_side=args.side_by_side, shared=shared,
                         directory=args.compare_dir, drain_s=args.drain,
                         variants=tuple(parse_variant(v) for v in args.variant), search_episodes=args.search_episodes,
                         rebest_episodes=args.rebest_episodes)


def saved_config(directory: Path) -> CompareConfig:
    """The comparison in `directory`, from its compare.json (RunSettingsError if none)."""
    doc = load_settings(directory)
    if doc is None:
        raise RunSettingsError(f"no comparison in {directory} (no {SETTINGS_FILE})")
    try:
        shared = replace(RunConfig(dashboard=None), **as_made(doc["shared"]))
        variants = tuple((name, tuple(sorted(settings.items()))) for name, settings in doc.get("variants", {}).items())
        return CompareConfig(budget_s=float(doc["budget_s"]), agents=tuple(doc["agents"]), seeds=int(doc["seeds"]),
                             side_by_side=bool(doc["side_by_side"]), shared=shared, directory=directory,
                             variants=variants, search_episodes=doc.get("search_episodes"),
                             rebest_episodes=int(doc.get("rebest_episodes", CompareConfig.rebest_episodes)))
    except (KeyError, TypeError, ValueError) as exc:
        raise RunSettingsError(f"{directory / SETTINGS_FILE} cannot be used ({exc})") from None


def report(directory: Path) -> int:
    """`tat compare --report`: the results as they stand, printed; nothing in `directory` is
    written (a kept comparison stays the record its own run wrote)."""
    try:
        config = saved_config(directory)
    except RunSettingsError as exc:
        print(f"tat compare --report: {exc}", file=sys.stderr)
        return 2
    done = [leg.name for leg in config.legs if leg.progress().get("done")]
    print(f"{len(done)} of {len(config.legs)} legs done" + (f" ({', '.join(done)})" if done else ""))
    print(report_text(config))
    return 0


def _compare(args: argparse.Namespace) -> int:
    configure_logging()
    if args.report:
        return report(args.compare_dir)
    if args.budget is None:
        print("tat compare: --budget is required (e.g. --budget 30m), unless --report", file=sys.stderr)
        return 2
    try:
        config = config_from_args(args)
        resumed = check_resume(config)
    except (ValueError, RunSettingsError) as exc:
        print(f"tat compare: {exc}", file=sys.stderr)
        return 2
    config.directory.mkdir(parents=True, exist_ok=True)
    if not resumed:
        write_atomically(config.directory / SETTINGS_FILE, json.dumps(config.to_dict(), indent=1) + "\n")
    legs = config.legs
    done = [leg.name for leg in legs if leg.progress().get("done")]
    variants = f" (variants {', '.join(n for n, _ in config.variants)})" if config.variants else ""
    print(f"compare {', '.join(config.agents)}{variants} x {config.seeds} seed(s), {format_duration(config.budget_s)} "
          f"each, {'side by side' if config.side_by_side else 'one after the other'}, in {config.directory}"
          + (f"; resuming, done: {', '.join(done) or 'none'}" if resumed else ""), flush=True)
    stop = stop_on_signals()
    try:
        code = run_comparison(config, stop)
    except RuntimeError as exc:
        print(f"tat compare: {exc}", file=sys.stderr)
        return 1
    if code != 0:
        print(f"stopped; `tat compare` with the same options and --dir {config.directory} resumes", flush=True)
        return code
    paths = write_results(config)
    print(paths["table"].read_text())
    for kind, path in paths.items():
        print(f"{kind}: {path}")
    return 0
