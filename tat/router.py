"""`tat router`: a zenoh router for the bus (the pip package ships no zenohd).

A Python session opened in router mode routes for every client connected to it; it runs
until SIGTERM or SIGINT. Actors, the replay and the learner connect to it in client mode.
"""
from __future__ import annotations

import argparse
import logging

from tat.bus.lifecycle import configure_logging, stop_on_signals
from tat.bus.session import endpoint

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
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:

    from tat.bus.session import make_config, open_session

    configure_logging(args.verbose)
    stop = stop_on_signals()
    listen = args.listen or [DEFAULT_LISTEN]
    with open_session(make_config(list(args.connect), listen, mode="router"), "router") as session:
        log.info("router %s listening on %s", session.zid(), ", ".join(listen))
        while not stop.wait(POLL_S):
            pass
    log.info("router stopped")
    return 0
