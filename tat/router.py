"""`tat router`: a zenoh router for the bus (the pip package ships no zenohd).

A Python session opened in router mode routes for every client connected to it; it runs
until SIGTERM or SIGINT. Actors, the replay and the learner connect to it in client mode.
With --access DIR (written by `tat access init`) it lets in only clients with a password of
DIR/users and allows each only its role's messages (`tat.bus.access`).

Every client is a session of its own (an actor, the replay, the learner, a dashboard):
--max-sessions raises zenoh's default of 1,000, which is below what a few hundred actors and
their tools reach (the capacity bench, `tat bench --only capacity`, stopped there at 1,024
actors), and the open-file limit is raised to hold them.
"""
from __future__ import annotations

import argparse
import json
import logging
import resource
from pathlib import Path

from tat.bus.access import AccessFiles, protect
from tat.bus.lifecycle import configure_logging, stop_on_signals
from tat.bus.session import endpoint, make_config, open_session

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
POLL_S = 0.5
MAX_SESSIONS = 10_000
"""Sessions the router holds at once (zenoh's transport/unicast/max_sessions, default 1,000)."""
SPARE_FILES = 64
"""Open files a router needs besides one socket per session (listeners, logs, the runtime)."""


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
    p.add_argument("--max-sessions", type=int, default=MAX_SESSIONS, metavar="N",
                   help=f"clients connected at once, each a session (default {MAX_SESSIONS:,}; zenoh's own is 1,000)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.set_defaults(func=run)


def raise_open_file_limit(wanted: int) -> int:
    """The soft open-file limit raised towards `wanted` (as far as the hard limit allows); the
    limit now in force."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    target = wanted if hard == resource.RLIM_INFINITY else min(wanted, hard)
    if soft != resource.RLIM_INFINITY and soft < target:
        resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
        return target
    return soft


def run(args: argparse.Namespace) -> int:
    configure_logging(args.verbose)
    listen = args.listen or [DEFAULT_LISTEN]
    if args.max_sessions < 1:
        raise SystemExit(f"tat router: --max-sessions must be at least 1, not {args.max_sessions}")
    config = make_config(list(args.connect), listen, mode="router")
    config.insert_json5("transport/unicast/max_sessions", json.dumps(args.max_sessions))
    files = raise_open_file_limit(args.max_sessions + SPARE_FILES)
    if files < args.max_sessions + SPARE_FILES:
        log.warning("the open-file limit (%d) holds fewer than --max-sessions %d clients: raise it (ulimit -Hn)",
                    files, args.max_sessions)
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
