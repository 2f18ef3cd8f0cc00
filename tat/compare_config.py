"""What a `tat compare` is set to: `CompareConfig` (its agents, seeds, variants and budget, and
the `tat run` settings every leg shares), checked before anything starts, and its compare.json,
which a resume must match (`check_resume`) and `tat compare --report` reads (`saved_config`)."""
from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tat.bus.access import AccessFiles, actor_slots, write_access
from tat.bus.schemas import AGENTS
from tat.compare_results import Leg, entry_label, leg_name
from tat.run_cli import add_run_args, given
from tat.run_config import RunConfig, RunSettingsError
from tat.run_settings import as_made

SETTINGS_FILE = "compare.json"
SHARED_FLAGS = ("actors", "games", "nodes", "network", "learning_rate", "schedule", "replay_ratio", "publish_every",
                "weights_average", "value_mix", "value_bootstrap", "episodes_per_update", "rollout_weight",
                "rollout_policy", "root_selection", "fast_fraction", "fast_nodes", "forced_playouts", "gumbel_q_floor",
                "graph_search", "reanalyse", "window",
                "eval_episodes", "max_time")
"""The `tat run` settings every leg shares (each leg's agent, run name, directory and seed are its own)."""
VARIANT_FLAGS = tuple(name for name in SHARED_FLAGS if name != "actors")
"""What a variant may change: the actors are the machine's, the same for every leg."""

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
        ids = actor_slots(max(self.leg_config(leg, None).actors for leg in legs))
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
