"""`tat replay`: run the replay service until SIGTERM/SIGINT (see `tat.replay.service`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from tat.bus.session import name_type
from tat.replay.config import ReplayConfig


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat replay`."""
    from tat.bus.session import add_session_args

    d = ReplayConfig(store=Path("."))
    p = subparsers.add_parser("replay", help="store episodes durably and serve them to the learner",
                              description="Receive episodes on tat/<run>/trajectory/*, store them in "
                                          "SQLite, acknowledge them, and serve samples to the learner.")
    p.add_argument("--store", type=Path, required=True, metavar="DIR", help="directory of the SQLite store")
    p.add_argument("--window", type=int, default=d.window, metavar="N",
                   help=f"sample positions from the most recent N (default {d.window})")
    p.add_argument("--transitions", type=int, default=d.transitions, metavar="N",
                   help=f"DQN transition buffer size (default {d.transitions})")
    p.add_argument("--id", default=d.id, type=name_type("replay id"), help=f"replay id in acks and the metrics key (default {d.id})")
    p.add_argument("--max-payload", type=int, default=d.max_payload, metavar="BYTES",
                   help=f"reject bigger episode messages (default {d.max_payload})")
    p.add_argument("--metrics-interval", type=float, default=d.metrics_interval, metavar="S",
                   help=f"seconds between metrics (default {d.metrics_interval})")
    p.add_argument("--seed", type=int, default=None, help="seed of the sampling RNG")
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_session_args(p)
    p.set_defaults(func=run)



def run(args: argparse.Namespace) -> int:

    from tat.bus.session import config_from_args, open_session
    from tat.bus.lifecycle import AliveFile, configure_logging, stop_on_signals
    from tat.replay.service import ReplayService

    configure_logging(args.verbose)
    config = ReplayConfig(store=args.store, run=args.run, id=args.id,
                          window=args.window, transitions=args.transitions, max_payload=args.max_payload,
                          metrics_interval=args.metrics_interval, seed=args.seed)
    try:
        config.store.mkdir(parents=True, exist_ok=True)
        probe = config.store / ".writable"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise SystemExit(f"tat replay: cannot write the store {config.store}: {exc.strerror or exc} "
                         "(choose another --store)") from None
    stop = stop_on_signals()
    with open_session(config_from_args(args), "replay") as session:
        service = ReplayService(config, session)
        service.alive = AliveFile(args.alive_file)
        service.run(stop)
    return 0
