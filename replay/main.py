"""`tat replay`: run the replay service until SIGTERM/SIGINT (see `tat.replay.service`)."""
from __future__ import annotations

import argparse

from tat.bus.lifecycle import AliveFile, configure_logging, stop_on_signals
from tat.bus.options import add_options, values
from tat.bus.session import add_session_args, config_from_args, open_session
from tat.bus.signing import SigningError
from tat.replay.config import ReplayConfig

OPTIONS = ("store", "window", "transitions", "id", "max_payload", "dt", "max_time", "weights_key",
           "metrics_interval", "seed")
"""The ReplayConfig fields that are `tat replay`'s options (`tat.bus.options`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat replay`."""

    p = subparsers.add_parser("replay", help="store episodes durably and serve them to the learner",
                              description="Receive episodes on tat/<run>/trajectory/*, store them in "
                                          "SQLite, acknowledge them, and serve samples to the learner.")
    add_options(p, ReplayConfig, OPTIONS)
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_session_args(p)
    p.set_defaults(func=run)



def run(args: argparse.Namespace) -> int:

    from tat.replay.service import ReplayService

    configure_logging(args.verbose)
    try:
        config = ReplayConfig(**values(args, ReplayConfig, OPTIONS), run=args.run)
    except ValueError as exc:
        raise SystemExit(f"tat replay: {exc}") from None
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
        try:
            service = ReplayService(config, session)
        except SigningError as exc:
            raise SystemExit(f"tat replay: {exc}") from None
        service.alive = AliveFile(args.alive_file)
        service.run(stop)
    return 0
