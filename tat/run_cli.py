"""The command lines of `tat run` and `tat smoke`: the run's options, in --help's sections
(`tat compare` takes them too), and a run's settings from what a command line asks for and
the run's run.json (a resume keeps the run's own)."""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from tat.bus.lifecycle import configure_logging
from tat.bus.options import HelpFormatter, add_options, dest_of, flag_of
from tat.run import run_system
from tat.run_config import FORWARDED, RunConfig, RunSettingsError
from tat.run_settings import RUN_FILE, SAFE_ON_RESUME, copy_of, drawn_seed, load_saved, save_settings
from tat.smoke import SMOKE, smoke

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
