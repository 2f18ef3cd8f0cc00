"""`tat run` and `tat smoke`: the whole system on one machine, as separate processes.

A zenoh router, the replay service, the learner, the evaluator and N actors, each a
`tat <command>` child process talking over the bus on loopback (`tat.supervise`).
`tat run` trains until Ctrl-C, printing progress; stopping checkpoints the learner, draws
the learning curve and prints a summary (`tat.run_summary`), and the next `tat run` with the
same --dir resumes from its store and checkpoint. Its run.json holds the settings, the seed
(drawn at the first start if none was given) and the provenance of every start, so that the
run can be repeated (`tat run --from <dir>/run.json --seed <its seed>`).
`tat smoke` runs a tiny version for at most a few minutes and passes only if the loop
really closed: episodes stored, two weights versions published and used by every actor,
an evaluation published, and the learner's dashboard answered."""
from __future__ import annotations

import argparse
import json
import logging
import os
import re
import secrets
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from tat.actor.config import ActorConfig
from tat.bus.access import AccessFiles, write_access
from tat.bus.lifecycle import configure_logging, stop_on_signals, write_atomically
from tat.bus.monitor import RunMonitor
from tat.bus.options import HelpFormatter, add_options, argv, default_of, dest_of, flag_of, option
from tat.bus.runfiles import RunFiles
from tat.bus.session import Keys, authenticate, make_config
from tat.bus.signing import KeyFiles, Verifier, make_pair
from tat.bus.wire import NAME
from tat.evaluator.config import EvalConfig
from tat.learner.config import LearnerConfig, check_address
from tat.machine import provenance
from tat.replay.config import ReplayConfig
from tat.run_summary import finish, run_records
from tat.supervise import GiveUp, Keeper, Supervisor, free_port, port_open, wait_for

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)


KEEPER_POLL_S = 1.0
"""Seconds between looks for children that exited (restarted with back-off, tat.supervise)."""


def default_actors() -> int:
    """One actor per core. The learner, router, replay and evaluator take little (the
    learner waits for data within its replay ratio most of the time), so on 2 cores a second
    actor nearly doubles the games per hour: measured in docs/results.md (AMD machine)."""
    return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class RunConfig:
    """A whole run on one machine: the run's own settings, then the services' settings it
    passes on (`FORWARDED`: their defaults and help are the services' own)."""

    actors: int = field(default_factory=default_actors)
    """Actor processes (one per core)."""
    run: str = "default"
    """Run name."""
    directory: Path | None = option(None, flag="--dir", metavar="DIR")
    """Store, checkpoints, logs and run.json (default runs/<run>)."""
    port: int = 7447
    """The router listens on 127.0.0.1:<port>."""
    dashboard: str | None = "127.0.0.1:8080"
    """Where the learner's dashboard listens (host:port); None: no dashboard."""
    seed: int | None = None
    """The run's seed: each process gets its own seed drawn from it (`process_seeds`), so the
    run can be repeated (default: one drawn at the first start, kept in run.json)."""
    secure: bool = True
    """Passwords and access control on the bus, made at the first start: each process may
    only do its role's part, each actor only its own (passwords in <dir>/access,
    `tat.bus.access`); --no-secure lets anyone who reaches the router in."""
    agent: str = default_of(ActorConfig, "agent")
    games: int = default_of(ActorConfig, "games")
    nodes: int = default_of(ActorConfig, "nodes")
    rollout_weight: float = default_of(ActorConfig, "rollout_weight")
    rollout_policy: int = default_of(ActorConfig, "rollout_policy")
    root_selection: str = default_of(ActorConfig, "root_selection")
    fast_fraction: float = default_of(ActorConfig, "fast_fraction")
    fast_nodes: int = default_of(ActorConfig, "fast_nodes")
    forced_playouts: float = default_of(ActorConfig, "forced_playouts")
    gumbel_q_floor: float = default_of(ActorConfig, "gumbel_q_floor")
    graph_search: bool = default_of(ActorConfig, "graph_search")
    reanalyse: float = default_of(ActorConfig, "reanalyse")
    max_time: float = default_of(ActorConfig, "max_time")
    resend_after: float = default_of(ActorConfig, "retry_after_s")
    network: str = default_of(LearnerConfig, "network")
    learning_rate: float = default_of(LearnerConfig, "learning_rate")
    schedule: str = default_of(LearnerConfig, "schedule")
    replay_ratio: float = default_of(LearnerConfig, "replay_ratio")
    publish_every: int = default_of(LearnerConfig, "publish_every")
    weights_average: float = default_of(LearnerConfig, "weights_average")
    value_mix: float = default_of(LearnerConfig, "value_mix")
    value_bootstrap: int = default_of(LearnerConfig, "value_bootstrap")
    episodes_per_update: int = default_of(LearnerConfig, "episodes_per_update")
    window: int = default_of(ReplayConfig, "window")
    eval_episodes: int = default_of(EvalConfig, "episodes")
    eval_every: int = default_of(EvalConfig, "every")

    def __post_init__(self) -> None:
        """Every setting checked before anything starts: one line naming the options. The
        services' settings are checked by the services' own configs (`service_problems`);
        here only what is the run's own."""
        problems = service_problems(self)
        if self.actors < 1:
            problems.append(f"--actors must be at least 1, not {self.actors}")
        if not NAME.fullmatch(self.run):
            problems.append(f"--run {self.run!r} must match {NAME.pattern}")
        if self.seed is not None and self.seed < 0:
            problems.append(f"--seed must be at least 0, not {self.seed}")
        if not 0 < self.port < 65536:
            problems.append(f"--port must be in 1-65535, not {self.port}")
        if self.reanalyse and self.schedule == "thesis":
            problems.append("--reanalyse needs --schedule continuous: the thesis schedule trains on whole stored "
                            "episodes, not on the replay's window where the new targets are put")
        if self.dashboard is not None:
            try:
                check_address(self.dashboard)
            except ValueError:
                problems.append(f"--dashboard {self.dashboard!r} is not HOST:PORT (or off)")
        if problems:
            raise RunSettingsError("; ".join(problems))

    @property
    def root(self) -> Path:
        return RunFiles(self.run, self.directory).root  # the layout every command that reads a run uses

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    @property
    def access(self) -> AccessFiles:
        return AccessFiles(self.root / "access")

    @property
    def signing(self) -> KeyFiles:
        """The key pair that signs the learner's weights: made in <dir>/keys at the first start
        (with or without --secure), kept by a resume."""
        return KeyFiles(self.root / "keys")

    def credentials(self, user: str) -> list[str]:
        """The --credentials arguments of a service of role (or actor id) `user` (none without --secure)."""
        return ["--credentials", str(self.access.secret(user))] if self.secure else []

    @property
    def actor_ids(self) -> list[str]:
        """The actors' ids, each also its user name on a secure bus (`tat.bus.access.actor_grant`)."""
        return [f"actor-{i}" for i in range(self.actors)]


def service_problems(c: RunConfig) -> list[str]:
    """What each service's config says about the settings the run passes it, in the run's
    flags (EvalConfig's "episodes" is `tat run --eval-episodes`); one problem per option."""
    problems: list[str] = []
    named: set[str] = set()
    for cls in (ActorConfig, LearnerConfig, EvalConfig, ReplayConfig):
        try:
            service_config(c, cls, **({"store": c.root / "replay"} if cls is ReplayConfig else {}))
        except ValueError as exc:
            text = in_run_flags(str(exc), cls)
            flag = re.search(r"--[a-z][a-z-]*", text)
            if flag is None or flag.group() not in named:
                problems.append(text)
            if flag is not None:
                named.add(flag.group())
    return problems


def in_run_flags(text: str, cls: type) -> str:
    """`text` (a service config's error) with its field names or flags spelt as `tat run`'s."""
    for ours, owner, theirs in FORWARDED:
        if owner is cls:
            spelt = "|".join(re.escape(n) for n in (flag_of(cls, theirs), theirs))
            text = re.sub(rf"(?<![\w-])(?:{spelt})(?![\w-])", flag_of(RunConfig, ours), text)
    return text


def start_system(sup: Supervisor, c: RunConfig) -> None:
    """Router first (everyone connects to it), then the services, then the actors."""
    start_router(sup, c)
    start_services(sup, c)


def start_router(sup: Supervisor, c: RunConfig, shared: AccessFiles | None = None) -> None:
    """The run's router on 127.0.0.1:<port>, listening when this returns; with `shared`, the
    access files of several runs on this router (`tat compare`), already written."""
    if port_open(c.port):
        raise RuntimeError(f"127.0.0.1:{c.port} is taken: is another run going? (choose --port)")
    protect = []
    if shared is not None:
        protect = ["--access", str(shared.directory)]
    elif c.secure:  # a password per actor; a resumed run keeps the passwords it has
        write_access(c.access.directory, c.run, actors=c.actor_ids, keep_passwords=True)
        protect = ["--access", str(c.access.directory)]
    sup.start("router", "router", "--listen", c.endpoint, *protect)
    wait_for(lambda: port_open(c.port), 30, "the router to listen", poll_s=0.2)


def start_services(sup: Supervisor, c: RunConfig) -> None:
    """Replay, learner and evaluator, then the actors, on the router at `c.endpoint` (several
    runs with different names may share one router: their keys are tat/<run>/…). The learner
    signs its weights with the run's private key, every other service checks them with the
    public one (`tat.bus.signing`), the pair made here at the first start. Each process gets
    its own seed for this start of the run (`process_seeds`, `start_index`)."""
    bus = ["--connect", c.endpoint, "--run", c.run]
    keys = make_pair(c.signing.directory)  # a resumed run keeps its pair
    seeds = process_seeds(c, start_index(c.root))
    replay = service_config(c, ReplayConfig, store=c.root / "replay", weights_key=keys.public, seed=seeds["replay"])
    sup.start("replay", "replay", *argv(replay, (*forwarded(ReplayConfig), "store", "weights_key", "seed")), *bus,
              *c.credentials("replay"))
    learner = service_config(c, LearnerConfig, checkpoint_dir=c.root / "learner", log_dir=c.root / "tensorboard",
                             dashboard=c.dashboard, seed=seeds["learner"], signing_key=keys.private)
    sup.start("learner", "learner", *argv(learner, (*forwarded(LearnerConfig), "checkpoint_dir", "log_dir",
                                                    "dashboard", "seed", "signing_key")),
              *bus, *c.credentials("learner"))
    evaluator = service_config(c, EvalConfig, store=c.root / "eval", weights_key=keys.public, seed=seeds["eval"])
    sup.start("eval", "eval", *argv(evaluator, (*forwarded(EvalConfig), "store", "weights_key", "seed")), *bus,
              *c.credentials("evaluator"))
    for actor_id in c.actor_ids:
        actor = service_config(c, ActorConfig, actor_id=actor_id, spool_dir=c.root / "spool",
                               seed=seeds[actor_id], weights_key=keys.public)
        sup.start(actor_id, "actor", *argv(actor, (*forwarded(ActorConfig), "spool_dir", "seed", "weights_key")),
                  "--id", actor.actor_id, *bus, *c.credentials(actor.actor_id))


SEED_STREAMS = ("learner", "replay", "eval")
"""The services' streams of a run's seed, in order; actor i's is stream len(SEED_STREAMS) + i,
the same whatever --actors a resume chooses."""


def process_seeds(c: RunConfig, start: int = 0) -> dict[str, int | None]:
    """Each process's seed at the run's `start`-th start (0: the first): its own stream of the
    run's seed (numpy's SeedSequence with spawn key (start, stream)), so that no two processes
    share one (`seed + 1 + i` gave two runs whose seeds differ by one the same actor seeds,
    and `tat compare` numbers its seeds 1, 2, …) and a resume does not replay the first
    start's games. 32 bits, as keras's set_random_seed takes; all None without a seed."""
    names = (*SEED_STREAMS, *c.actor_ids)
    if c.seed is None:
        return dict.fromkeys(names)
    return {name: int(np.random.SeedSequence(c.seed, spawn_key=(start, stream)).generate_state(1)[0])
            for stream, name in enumerate(names)}


def start_index(root: Path) -> int:
    """Which start of the run in `root` this is: 0 the first, n the n-th resume, as its run.json
    counts them (`save_settings` records each start before the processes start); 0 without one."""
    try:
        record = json.loads((root / RUN_FILE).read_text()).get(PROVENANCE, {})
        return len(record.get("resumes", []))
    except (OSError, ValueError, AttributeError):
        return 0


FORWARDED: tuple[tuple[str, type, str], ...] = (
    # (RunConfig field, the service config that owns it, its field there)
    ("agent", ActorConfig, "agent"), ("agent", LearnerConfig, "agent"),
    ("games", ActorConfig, "games"), ("nodes", ActorConfig, "nodes"),
    ("rollout_weight", ActorConfig, "rollout_weight"), ("rollout_policy", ActorConfig, "rollout_policy"),
    ("root_selection", ActorConfig, "root_selection"), ("fast_fraction", ActorConfig, "fast_fraction"),
    ("fast_nodes", ActorConfig, "fast_nodes"), ("forced_playouts", ActorConfig, "forced_playouts"),
    ("gumbel_q_floor", ActorConfig, "gumbel_q_floor"),
    ("graph_search", ActorConfig, "graph_search"), ("reanalyse", ActorConfig, "reanalyse"),
    ("max_time", ActorConfig, "max_time"), ("max_time", EvalConfig, "max_time"),
    ("max_time", ReplayConfig, "max_time"),
    ("resend_after", ActorConfig, "retry_after_s"),
    ("network", LearnerConfig, "network"), ("learning_rate", LearnerConfig, "learning_rate"),
    ("schedule", LearnerConfig, "schedule"),
    ("replay_ratio", LearnerConfig, "replay_ratio"), ("publish_every", LearnerConfig, "publish_every"),
    ("weights_average", LearnerConfig, "weights_average"), ("value_mix", LearnerConfig, "value_mix"),
    ("value_bootstrap", LearnerConfig, "value_bootstrap"),
    ("episodes_per_update", LearnerConfig, "episodes_per_update"),
    ("window", ReplayConfig, "window"),
    ("eval_episodes", EvalConfig, "episodes"), ("eval_every", EvalConfig, "every"),
)
"""The services' settings a run passes on, each defined once on its service's config."""


def forwarded(cls: type) -> tuple[str, ...]:
    """The fields of service config `cls` that a run sets."""
    return tuple(theirs for _, owner, theirs in FORWARDED if owner is cls)


ServiceConfig = TypeVar("ServiceConfig")


def service_config(c: RunConfig, cls: Callable[..., ServiceConfig], **extra: object) -> ServiceConfig:
    """The config of a service of run `c`: the forwarded settings, `extra` and the run name."""
    return cls(**{theirs: getattr(c, ours) for ours, owner, theirs in FORWARDED if owner is cls},
               run=c.run, **extra)


def open_monitor(c: RunConfig) -> tuple[zenoh.Session, RunMonitor]:
    import zenoh

    config = make_config([c.endpoint], [], mode="client")
    if c.secure:
        authenticate(config, c.access.secret("observer"))
    session = zenoh.open(config)
    return session, RunMonitor(session, Keys(c.run), verifier=run_verifier(c))


def run_verifier(c: RunConfig) -> Verifier | None:
    """The run's public key, to count only the weights its learner signed (None before the
    first start has made it)."""
    return Verifier.load(c.signing.public) if c.signing.public.is_file() else None


def report_dead(sup: Supervisor) -> str | None:
    dead = sup.dead()
    if not dead:
        return None
    child = dead[0]
    return f"{child.name} exited with {child.proc.returncode}; last lines of {child.log_path}:\n{child.tail()}"


# === tat run ==========================================================================

def run_system(c: RunConfig, status_every_s: float = 10.0) -> int:
    """The whole system until Ctrl-C (0) or a process that keeps failing (1); then, every
    process stopped, the learning curve and the summary (`tat.run_summary.finish`)."""
    stop = stop_on_signals()
    c.root.mkdir(parents=True, exist_ok=True)
    began = time.monotonic()
    # read while no evaluator writes: the bus will not say them again, and the best is the run's
    earlier = {r.version: r.mean_return for r in run_records(c.root, c.run)}
    with Supervisor(c.root / "logs") as sup:
        start_system(sup, c)
        session, monitor = open_monitor(c)
        print(f"run {c.run!r}: {c.actors} actors x {c.games} games, {c.agent}, M = {c.nodes}"
              + (f" ({c.root_selection} root)" if c.agent != "dqn" else "") + f", {c.schedule} schedule"
              + (f" (replay ratio {c.replay_ratio:g})" if c.schedule == "continuous" else "") + ", "
              f"{c.network} network, " + ("unseeded" if c.seed is None else f"seed {c.seed}")  # a run.json of before
              + f"; logs in {c.root / 'logs'}; Ctrl-C stops and checkpoints",
              flush=True)
        if c.dashboard:
            print(f"dashboard: {dashboard_url(c.dashboard)} (once the learner is up)", flush=True)
        try:
            code = watch(Keeper(sup), monitor, stop, began, status_every_s, earlier)
        finally:
            monitor.close()
            session.close()
            print("stopping every process (the learner checkpoints) …", flush=True)
    print(finish(c.run, c.root, time.monotonic() - began), flush=True)
    return code


def watch(keeper: Keeper, monitor: RunMonitor, stop: threading.Event, began: float, status_every_s: float,
          earlier: dict[int, float]) -> int:
    """Restart what exits and print the status line every `status_every_s` until `stop` (0) or
    the keeper gives up (1); `earlier`: the evaluations stored before this start (a resume's)."""
    next_status = time.monotonic() + status_every_s
    while not stop.wait(KEEPER_POLL_S):
        try:
            for event in keeper.check():
                print(time.strftime("%H:%M:%S ") + event, file=sys.stderr, flush=True)
        except GiveUp as exc:
            print(f"stopping: {exc}", file=sys.stderr)
            return 1
        if time.monotonic() >= next_status:
            next_status += status_every_s
            restarts = keeper.restarts
            extra = (" | restarts " + ", ".join(f"{k} x{v}" for k, v in restarts.items())) if restarts else ""
            print(time.strftime("%H:%M:%S ") + monitor.status_line(time.monotonic() - began, earlier) + extra,
                  flush=True)
    return 0


# === tat smoke ========================================================================

SMOKE = RunConfig(agent="expire", actors=2, games=2, nodes=8, network="tiny", run="smoke",
                  publish_every=5, episodes_per_update=2, eval_episodes=4, eval_every=1, max_time=60.0, seed=1,
                  secure=True)


@dataclass
class SmokeVerdict:
    checks: dict[str, bool]
    details: list[str]

    @property
    def passed(self) -> bool:
        return all(self.checks.values())


def dashboard_url(address: str, path: str = "") -> str:
    """The URL of the learner's dashboard at host:port (a wildcard host is asked on loopback)."""
    host, _, port = address.rpartition(":")
    host = host.strip("[]")
    host = {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)
    return f"http://{f'[{host}]' if ':' in host else host}:{port}/{path}"


def dashboard_answers(address: str, run: str) -> bool:
    """True if the dashboard's /api/summary answers for `run`."""
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    try:
        with opener.open(dashboard_url(address, "api/summary"), timeout=2) as resp:
            return resp.status == 200 and json.loads(resp.read()).get("run") == run
    except (OSError, ValueError):
        return False


def judge(monitor: RunMonitor, actors: int, dashboard: str | None = None, run: str = "",
          reanalyse: bool = False) -> SmokeVerdict:
    stored = monitor.value("replay", "replay/episodes")
    versions = monitor.versions()
    playing = {i: s.metrics.values.get("actor/weights_version", -1) for i, s in monitor.components("actor").items()}
    evals = monitor.evals()
    checks = {
        "episodes were stored": stored >= 1,
        "two or more weights versions were published": len(versions) >= 2,
        "every actor played with a new version": len(playing) >= actors and all(v >= 1 for v in playing.values()),
        "an evaluation was published": bool(evals),
    }
    if dashboard:
        checks["the dashboard answered"] = dashboard_answers(dashboard, run)
    reanalysed = monitor.value("replay", "replay/reanalysed")
    if reanalyse:
        checks["the replay took reanalysed targets"] = reanalysed >= 1
    details = [f"episodes stored: {stored:.0f}", f"reanalysed positions taken: {reanalysed:.0f}",
               f"weights versions seen: {versions}",
               f"actors' weights versions: {playing}",
               f"evaluations: {[(e.version, round(e.mean_return, 2)) for e in evals]}"]
    return SmokeVerdict(checks, details)


def smoke(c: RunConfig, timeout_s: float) -> int:
    directory = Path(tempfile.mkdtemp(prefix="tat-smoke-")) if c.directory is None else c.directory
    c = replace(c, directory=directory, port=free_port(), dashboard=f"127.0.0.1:{free_port()}")
    began = time.monotonic()
    verdict: SmokeVerdict | None = None
    problem = None
    with Supervisor(c.root / "logs", grace_s=20) as sup:
        try:
            start_system(sup, c)
            session, monitor = open_monitor(c)
            try:
                while time.monotonic() - began < timeout_s:
                    problem = report_dead(sup)
                    verdict = judge(monitor, c.actors, c.dashboard, c.run, reanalyse=c.reanalyse > 0)
                    if problem or verdict.passed:
                        break
                    time.sleep(1.0)
            finally:
                monitor.close()
                session.close()
        except RuntimeError as exc:
            problem = str(exc)
    print(f"tat smoke: {time.monotonic() - began:.0f} s, logs in {c.root / 'logs'}")
    for line in verdict.details if verdict else []:
        print(f"  {line}")
    for name, ok in (verdict.checks.items() if verdict else []):
        print(f"  [{'ok' if ok else 'FAILED'}] {name}")
    if problem:
        print(f"  [FAILED] {problem}")
    if verdict is None or not verdict.passed or problem:
        print("tat smoke: FAILED" + ("" if problem or verdict is None else f" within {timeout_s:.0f} s"))
        return 1
    print("tat smoke: passed")
    return 0


# === CLI ==============================================================================

RUN_OPTIONS = ("actors", "run", "directory", "seed", "secure")
"""RunConfig's own fields that are options of `tat run` and `tat smoke` (--port and
--dashboard, which a resume may change, are `tat run`'s alone)."""
RUN_FLAGS = ("agent", "actors", "games", "nodes", "network", "learning_rate", "run", "directory", "schedule",
             "replay_ratio", "publish_every", "weights_average", "value_mix", "value_bootstrap", "episodes_per_update",
             "rollout_weight", "rollout_policy", "root_selection", "fast_fraction", "fast_nodes", "forced_playouts",
             "gumbel_q_floor", "graph_search", "reanalyse",
             "window", "eval_episodes", "max_time", "resend_after", "seed",
             "secure")
"""Every RunConfig field a command line may set (--help lists them by OPTION_GROUPS)."""
SAFE_ON_RESUME = frozenset({"actors", "port", "dashboard", "secure"})
"""Settings a resumed run may change; every other one is the run's, kept in run.json."""
NOT_COPIED = frozenset({"run", "directory", "seed"}) | SAFE_ON_RESUME
"""What `tat run --from` does not take from the other run: where it is (name, directory), its
seed (the new run draws its own unless --seed is given) and what a resume may change (the
machine's share: actors, port, dashboard, the bus's security)."""
RUN_FILE = "run.json"
PROVENANCE = "provenance"
"""run.json's record of where and with what code the run ran: its first start's, and one per
resume under "resumes" (`save_settings`)."""


OPTION_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("the run", ("run", "directory", "from_run", "seed")),
    ("self-play", ("actors", "games", "max_time")),
    ("the agent and its search", ("agent", "nodes", "root_selection", "gumbel_q_floor", "forced_playouts",
                                  "rollout_weight", "rollout_policy", "fast_fraction", "fast_nodes", "graph_search")),
    ("training", ("network", "learning_rate", "schedule", "episodes_per_update", "replay_ratio", "publish_every",
                  "weights_average", "value_mix", "value_bootstrap", "reanalyse", "window")),
    ("evaluation", ("eval_episodes",)),
    ("the bus and the dashboard", ("secure", "port", "dashboard", "resend_after")),
)
"""The sections of `tat run --help` (and of `tat smoke` and `tat compare`, for the run options
they take), in order, each with its options in order: RunConfig's fields, and `from_run` for
--from. The one place an option's section is said: the options themselves are defined by
their configs (FORWARDED), and a command takes the sections of the options it offers."""
GROUP_OF = {name: title for title, names in OPTION_GROUPS for name in names}


def option_group(p: argparse.ArgumentParser, title: str) -> argparse._ArgumentGroup:
    """`p`'s section `title`, made the first time it is asked for, so that a command's own
    options and the run's can share one section (`tat compare`'s --port and the bus's)."""
    for group in p._action_groups:
        if group.title == title:
            return group
    return p.add_argument_group(title)


def group_of(p: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser | argparse._ArgumentGroup:
    """Where option `name` (an OPTION_GROUPS name) goes in `p`: its section, or `p`'s plain
    options for one no section names (tests/test_cli_help.py finds none)."""
    return option_group(p, GROUP_OF[name]) if name in GROUP_OF else p


def add_run_args(p: argparse.ArgumentParser, d: RunConfig, names: tuple[str, ...] = RUN_FLAGS) -> None:
    """The run's options `names`, all defaulting to None ("not given"), so that a resume can
    tell a setting asked for from a default (`resolve`); --help shows `d`'s values as the
    defaults, in OPTION_GROUPS' sections and order."""
    owners = {ours: (owner, theirs) for ours, owner, theirs in reversed(FORWARDED)}  # the first owner's help
    order = {name: i for i, name in enumerate(GROUP_OF)}
    for name in sorted(names, key=lambda n: order.get(n, len(order))):
        owner, theirs = owners.get(name, (RunConfig, name))
        rename = {theirs: flag_of(RunConfig, name)} if owner is not RunConfig else {}
        add_options(group_of(p, name), owner, (theirs,), flags=rename, defaults={theirs: None},
                    shown_defaults={theirs: getattr(d, name)})


def given(args: argparse.Namespace, names: tuple[str, ...] = RUN_FLAGS) -> dict[str, Any]:
    """The run settings `names` that the command line (or a TAT_* variable) asked for."""
    asked = {name: getattr(args, dest_of(RunConfig, name), None) for name in names}
    out = {name: value for name, value in asked.items() if value is not None}
    if getattr(args, "port", None) is not None:
        out["port"] = args.port
    if getattr(args, "dashboard", None) is not None:
        out["dashboard"] = _dashboard(args.dashboard)
    return out


def config_from(args: argparse.Namespace, base: RunConfig) -> RunConfig:
    return replace(base, **given(args))


class RunSettingsError(ValueError):
    """A resume that contradicts the run's saved settings, or a setting that cannot work."""


BEFORE_THE_SETTING = {"root_selection": "uct"}
"""What a run made before a setting existed used instead, where that is not the setting's
default now (run.json and compare.json of older runs lack the key): the Gumbel root became the
default after its option was added."""


def as_made(saved: dict[str, Any]) -> dict[str, Any]:
    """Saved settings (a run.json, a compare.json's shared ones) completed with what the run did
    for the settings that did not exist when it was saved and whose default has changed since."""
    return {**BEFORE_THE_SETTING, **saved}


def load_saved(root: Path) -> RunConfig | None:
    """The settings a run was started with (its run.json), or None for a new run."""
    path = root / RUN_FILE
    if not path.is_file():
        return None
    return read_settings(path, "; fix or delete it to start the run afresh")


def read_settings(path: Path, advice: str = "") -> RunConfig:
    """The settings in run.json file `path` (its provenance aside), as the run made them
    (`as_made`); RunSettingsError, followed by `advice`, if they cannot be used."""
    try:
        doc = json.loads(path.read_text())
        known = {f.name for f in fields(RunConfig)}
        doc = {k: v for k, v in as_made(doc).items() if k in known}
        if doc.get("directory") is not None:
            doc["directory"] = Path(doc["directory"])
        return RunConfig(**doc)
    except (OSError, ValueError, TypeError, AttributeError) as exc:
        raise RunSettingsError(f"{path} cannot be used ({exc}){advice}") from None


def save_settings(c: RunConfig, copied_from: Path | None = None) -> Path:
    """Record a start of run `c` in <dir>/run.json. The first start writes the run's settings
    (what every resume starts with) and its provenance: `tat.machine.provenance`, the start
    time (UTC, ISO 8601) and, for `--from`, the run.json copied. A later start (a resume) leaves
    the settings and that record as they are and appends its own to the provenance's
    "resumes": when, with what code, on which host, and the SAFE_ON_RESUME settings it changed."""
    path = c.root / RUN_FILE
    settings: dict[str, Any] = {f.name: getattr(c, f.name) for f in fields(RunConfig)}
    settings["directory"] = str(c.root)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        doc = None  # a first start (tat run refuses an unreadable run.json before this)
    here = provenance()
    if not isinstance(doc, dict):
        source = None if copied_from is None else copied_from / RUN_FILE if copied_from.is_dir() else copied_from
        first = {**here, "started": utc_now(), **({"from": str(source.absolute())} if source else {}), "resumes": []}
        doc = {**settings, PROVENANCE: first}
    else:
        record = dict(doc.get(PROVENANCE) or {})  # a run.json from before provenance has none
        changed = {k: settings[k] for k in sorted(SAFE_ON_RESUME) if k in doc and doc[k] != settings[k]}
        resume = {"started": utc_now(), **{k: here[k] for k in ("commit", "dirty", "host")},
                  **({"changed": changed} if changed else {})}
        doc = {**doc, PROVENANCE: {**record, "resumes": [*record.get("resumes", []), resume]}}
    write_atomically(path, json.dumps(doc, indent=1) + "\n")
    return path


def utc_now() -> str:
    """The time now in UTC, ISO 8601 to the second (as tat compare's results say it)."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def drawn_seed(c: RunConfig) -> RunConfig:
    """`c`, with a seed drawn if it has none: a new run always has one, kept in its run.json,
    so that it can be repeated. 32 bits: short enough to type after --seed."""
    return c if c.seed is not None else replace(c, seed=secrets.randbits(32))


def copy_of(source: Path, base: RunConfig, asked: dict[str, Any]) -> RunConfig:
    """A new run with the settings of the run whose run.json (or directory) is `source`, but
    for NOT_COPIED (from `base`), and what was `asked`; refused where a run is already."""
    path = source / RUN_FILE if source.is_dir() else source
    if not path.is_file():
        raise RunSettingsError(f"--from {source}: there is no {RUN_FILE} there")
    other = read_settings(path)
    copied = {f.name: getattr(other, f.name) for f in fields(RunConfig) if f.name not in NOT_COPIED}
    fresh = replace(base, **{**copied, **asked})
    if (fresh.root / RUN_FILE).is_file():
        raise RunSettingsError(f"--from starts a new run, but {fresh.root} holds one already: name another "
                               f"with --run or --dir (or resume that one with `tat run --dir {fresh.root}`)")
    return drawn_seed(fresh)


def resolve(args: argparse.Namespace, base: RunConfig) -> tuple[RunConfig, bool]:
    """(the run's settings, resumed?): a new run takes `base` and what was asked (with --from,
    another run's settings in between: `copy_of`), and a seed drawn if none was asked; a run
    whose directory has run.json resumes with its saved settings, its seed included, refusing
    any other change than SAFE_ON_RESUME (RunSettingsError, naming what to do)."""
    asked = given(args)
    source = getattr(args, "from_run", None)
    if source is not None:
        return copy_of(source, base, asked), False
    fresh = replace(base, **asked)
    saved = load_saved(fresh.root)
    if saved is None:
        return drawn_seed(fresh), False
    flags = {name: flag_of(RunConfig, name) for name in RUN_FLAGS}
    clash = {k: v for k, v in asked.items()
             if k not in SAFE_ON_RESUME and k != "directory" and getattr(saved, k) != v}
    if clash:
        said = ", ".join(f"{flags.get(k, k)} {v}" for k, v in clash.items())
        had = ", ".join(f"{flags.get(k, k)} {getattr(saved, k)}" for k in clash)
        raise RunSettingsError(f"{fresh.root} is a run started with {had}; this command asks for {said}. "
                               f"Resume it with `tat run --dir {fresh.root}` (its {RUN_FILE} holds its settings; "
                               f"only {', '.join('--' + s for s in sorted(SAFE_ON_RESUME))} may change), "
                               "or start another run with another --dir or --run")
    return replace(saved, directory=fresh.root, **{k: v for k, v in asked.items() if k in SAFE_ON_RESUME}), True


def _dashboard(text: str | None) -> str | None:
    return None if text in (None, "off") else text


RUN_EXAMPLES = """\
Examples:
  tat run                                       # EXPIRE, an actor per core
  tat run --agent expi --graph-search --run g1  # EXPI with graph search
  tat run --run g1                              # resume g1, with its settings
  tat run --from runs/g1/run.json --run g2 --nodes 16
  tat run --root-selection uct --nodes 500 --rollout-weight 0 --run thesis
"""
"""The commands `tat run --help` ends with (each line one to paste; the last is the thesis's search)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("run", help="train: the whole system on this machine", formatter_class=HelpFormatter,
                              description="The whole system on this machine, as separate processes, until Ctrl-C "
                                          "(which checkpoints); the same --run or --dir again resumes it.",
                              epilog=RUN_EXAMPLES)
    add_run_args(p, RunConfig())
    # None = not given, so that a resume keeps the run's own (run.json)
    group_of(p, "port").add_argument("--port", type=int, default=None,
                                     help=f"router port on 127.0.0.1 (default {RunConfig.port})")
    group_of(p, "dashboard").add_argument("--dashboard", default=None, metavar="HOST:PORT",
                                          help=f"the learner's dashboard, or 'off' (default {RunConfig.dashboard})")
    group_of(p, "from_run").add_argument(
        "--from", dest="from_run", type=Path, default=None, metavar="RUN.JSON",
        help="start a new run with the settings of another (its run.json or directory): all but its name, "
             "directory and seed and what a resume may change; the flags given win over them")
    p.set_defaults(func=lambda a: _run(a))
    s = subparsers.add_parser("smoke", help="a tiny whole-system run that must close the loop",
                              formatter_class=HelpFormatter,
                              description="Starts router, replay, learner (tiny network), evaluator and two "
                                          "actors as processes on loopback and checks the loop closes.",
                              epilog="Examples:\n  tat smoke                 # what `make test` runs\n"
                                     "  tat smoke --agent dqn     # the loop with the DQN agent\n")
    add_run_args(s, SMOKE)
    s.add_argument("--timeout", type=float, default=180.0, help="seconds before failing (default %(default)s)")
    s.set_defaults(func=lambda a: _smoke(a))


def _run(args: argparse.Namespace) -> int:
    configure_logging()
    try:
        config, resumed = resolve(args, RunConfig())
    except RunSettingsError as exc:
        print(f"tat run: {exc}", file=sys.stderr)
        return 2
    if resumed:
        print(f"resuming the run in {config.root} with its settings ({config.root / RUN_FILE})", flush=True)
    elif "seed" not in given(args):
        print(f"seed {config.seed}, drawn (kept in {config.root / RUN_FILE}; `--seed {config.seed}` repeats it)",
              flush=True)
    save_settings(config, copied_from=args.from_run)  # a resume is appended to the first start's record
    if not config.secure:
        print(f"tat run: warning: --no-secure: anyone who reaches 127.0.0.1:{config.port} may publish episodes, "
              "acks and metrics into this run (the weights stay signed)", file=sys.stderr, flush=True)
    try:
        return run_system(config)
    except RuntimeError as exc:
        print(f"tat run: {exc}", file=sys.stderr)
        return 1


def _smoke(args: argparse.Namespace) -> int:
    try:
        config = config_from(args, SMOKE)
    except RunSettingsError as exc:
        print(f"tat smoke: {exc}", file=sys.stderr)
        return 2
    return smoke(config, args.timeout)
