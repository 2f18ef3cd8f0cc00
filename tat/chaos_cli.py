"""`tat chaos`: the whole system on loopback under a seeded schedule of faults, then its books.

Its command line (the paragraph above is its --help description): the options, and the run
they ask for, `CHAOS_RUN` in --dir or a new temporary folder (`tat.chaos.run_chaos`)."""
from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from tat.chaos import run_chaos
from tat.chaos_schedule import ChaosConfig
from tat.smoke import SMOKE
from tat.supervise import free_port

CHAOS_RUN = replace(SMOKE, run="chaos", eval_episodes=2, secure=True, resend_after=3.0)
"""The smoke run, with access control, and actors that resend after 3 s instead of 10 (see
`ChaosConfig.replay_stall_s`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    d = ChaosConfig()
    p = subparsers.add_parser("chaos", help="the whole system under a seeded schedule of faults, then its books",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=d.seed, help="seeds the schedule and the system (default %(default)s)")
    p.add_argument("--faults", type=int, default=d.faults, help="faults to inject (default %(default)s)")
    p.add_argument("--duration", type=float, default=d.duration_s, metavar="S",
                   help="seconds to spread them over, after the warm-up (default %(default)s)")
    p.add_argument("--min-gap", type=float, default=d.min_gap_s, metavar="S",
                   help="at least this long between two faults (default %(default)s)")
    p.add_argument("--stall", type=float, default=d.stall_s, metavar="S",
                   help="how long the learner stays frozen (default %(default)s)")
    p.add_argument("--cut", type=float, default=d.cut_s, metavar="S",
                   help="how long the router stays frozen (default %(default)s)")
    p.add_argument("--replay-stall", type=float, default=d.replay_stall_s, metavar="S",
                   help="how long the replay stays frozen (default %(default)s; keep it between the actors' "
                        f"resend time, {CHAOS_RUN.resend_after:g} s, and the sessions' 10 s lease)")
    p.add_argument("--settle", type=float, default=d.settle_s, metavar="S",
                   help="quiet seconds after the last fault before the books (default %(default)s)")
    p.add_argument("--rogue", type=int, default=d.rogue_bursts, metavar="N",
                   help="bursts of hostile messages a rogue peer with an actor's password sends meanwhile "
                        "(default %(default)s; 0: none)")
    p.add_argument("--dir", type=Path, default=None, help="where the run lives (default: a new temporary folder)")
    p.set_defaults(func=_chaos)


def _chaos(args: argparse.Namespace) -> int:
    try:
        config = ChaosConfig(seed=args.seed, faults=args.faults, duration_s=args.duration, min_gap_s=args.min_gap,
                             stall_s=args.stall, cut_s=args.cut,
                             replay_stall_s=args.replay_stall, settle_s=args.settle, rogue_bursts=args.rogue)
    except ValueError as exc:
        print(f"tat chaos: {exc}", file=sys.stderr)
        return 2
    directory = args.dir or Path(tempfile.mkdtemp(prefix="tat-chaos-"))
    run = replace(CHAOS_RUN, directory=directory, port=free_port(), dashboard=f"127.0.0.1:{free_port()}",
                  seed=args.seed)
    return run_chaos(config, run)
