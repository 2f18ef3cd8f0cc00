"""The command line of `tat compare`: its options in --help's sections (the comparison, after
the budget, and the `tat run` options every leg shares), the comparison they ask for, run to its
results and table; or, with --report, the results of a kept comparison as they stand."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from tat.bus.lifecycle import configure_logging, stop_on_signals, write_atomically
from tat.bus.options import HelpFormatter
from tat.bus.schemas import AGENTS
from tat.compare import run_comparison
from tat.compare_config import (
    SETTINGS_FILE,
    SHARED_FLAGS,
    CompareConfig,
    check_resume,
    parse_duration,
    parse_variant,
    saved_config,
)
from tat.compare_results import format_duration, report_text, write_results
from tat.run_cli import add_run_args, given, group_of, option_group
from tat.run_config import RunConfig, RunSettingsError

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
