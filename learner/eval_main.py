"""`tat eval`: evaluate each new weights version greedily (§8.3), or print the stored results."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..bus import name_type
from .config import EvalConfig


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat eval`."""
    from ..bus import add_session_args

    d = EvalConfig()
    p = subparsers.add_parser("eval", help="evaluate each weights version greedily; --report prints the results",
                              description="For each new weights version on tat/<run>/weights, play --episodes "
                                          "episodes with the network alone (argmax of P or Q over the valid "
                                          "actions, no search) on a private tat-server; publish the mean return "
                                          "on tat/<run>/eval/<version> and store it under --store.")
    p.add_argument("--report", action="store_true", help="print the stored results of --run as a table and exit")
    p.add_argument("--store", type=Path, default=d.store, metavar="DIR",
                   help=f"directory of the results database (default {d.store})")
    p.add_argument("--episodes", type=int, default=d.episodes, metavar="N",
                   help=f"episodes per version (default {d.episodes})")
    p.add_argument("--every", type=int, default=d.every, metavar="K",
                   help=f"evaluate versions that are multiples of K (default {d.every})")
    p.add_argument("--dt", type=float, default=None, help="tat-server --dt (match the actors'; default: the server's)")
    p.add_argument("--max-time", type=float, default=None, metavar="S",
                   help="tat-server --max-time episode cut (default: the server's)")
    p.add_argument("--seed", type=int, default=None, help="tat-server --seed")
    p.add_argument("--id", default=d.id, type=name_type("evaluator id"), help=f"evaluator id in the metrics key (default {d.id})")
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_session_args(p)
    p.set_defaults(func=run)



def report(store: Path, run: str) -> int:
    from .results import ResultStore, format_table

    try:
        results = ResultStore(store, readonly=True)
    except FileNotFoundError as exc:
        print(f"tat eval --report: {exc}", file=sys.stderr)
        return 1
    try:
        records = results.records(run)
    finally:
        results.close()
    if not records:
        print(f"no evaluations of run {run!r} in {results.path}", file=sys.stderr)
        return 1
    print(format_table(records))
    return 0


def run(args: argparse.Namespace) -> int:
    if args.report:
        return report(args.store, args.run)
    from ..bus import config_from_args
    from ..lifecycle import configure_logging, stop_on_signals

    configure_logging(args.verbose)
    try:
        config = EvalConfig(store=args.store, run=args.run, id=args.id, episodes=args.episodes, every=args.every,
                            dt=args.dt, max_time=args.max_time, seed=args.seed)
    except ValueError as exc:
        raise SystemExit(f"tat eval: {exc}") from None
    stop = stop_on_signals()
    import zenoh

    from .evaluation import EvalService
    from .results import ResultStore

    store = ResultStore(config.store)
    try:
        with zenoh.open(config_from_args(args)) as session:
            EvalService(config, session, store).run(stop)
    finally:
        store.close()
    return 0
