"""What a run is set to: `RunConfig`, the settings of `tat run`, `tat smoke` and each leg of
`tat compare`, every one checked before anything starts. Most are the services' own, passed
on (`FORWARDED`): their defaults, help and checks are the services' configs', so that each
setting is defined once."""
from __future__ import annotations

import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from tat.actor.config import ActorConfig
from tat.bus.access import AccessFiles
from tat.bus.options import default_of, flag_of, option
from tat.bus.runfiles import RunFiles
from tat.bus.signing import KeyFiles
from tat.bus.wire import NAME
from tat.evaluator.config import EvalConfig
from tat.learner.config import LearnerConfig, check_address
from tat.replay.config import ReplayConfig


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


class RunSettingsError(ValueError):
    """A resume that contradicts the run's saved settings, or a setting that cannot work."""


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
