"""`tat router`: a zenoh router for the bus (the pip package ships no zenohd).

A Python session opened in router mode routes for every client connected to it; it runs
until SIGTERM or SIGINT. Actors, the replay and the learner connect to it in client mode.
With --access DIR (written by `tat access init`) it lets in only clients with a password of
DIR/users and allows each only its role's messages (`tat.bus.access`).
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from tat.bus.access import AccessFiles, protect
from tat.bus.lifecycle import configure_logging, stop_on_signals
from tat.bus.session import endpoint, make_config, open_session

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
POLL_S = 0.5


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat router`."""
    p = subparsers.add_parser("router", help="run a zenoh router for the bus",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", "-l", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                   help=f"endpoint to listen on, repeatable (default {DEFAULT_LISTEN})")
    p.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                   help="another router to connect to, repeatable")
    p.add_argument("--access", type=Path, default=None, metavar="DIR",
                   help="authenticate clients and apply the access control of DIR (`tat access init DIR`)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    configure_logging(args.verbose)
    listen = args.listen or [DEFAULT_LISTEN]
    config = make_config(list(args.connect), listen, mode="router")
    if args.access is not None:
        try:
            protect(config, AccessFiles(args.access))
        except ValueError as exc:
            raise SystemExit(f"tat router: {exc}") from None
    stop = stop_on_signals()
    with open_session(config, "router") as session:
        log.info("router %s listening on %s%s", session.zid(), ", ".join(listen),
                 f" with the access control of {args.access}" if args.access else " (no access control)")
        while not stop.wait(POLL_S):
            pass
    log.info("router stopped")
    return 0
