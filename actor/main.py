"""`tat actor`: self-play that feeds the replay (see tat.actor.service).

Restarted by `tat run`'s supervisor, the process learns how many times it has been from
TAT_RESTART (`tat.supervise`) and mixes that into its --seed (`restarted_seed`): the seed
becomes its tat-server's, its search's and its episodes' seeds, so a restart with the same
command line would otherwise play again the very games it played before."""
from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from tat.actor.config import ActorConfig, default_actor_id
from tat.actor.service import run_actor
from tat.actor.spool import SpoolBusy, claim_pooled_spool, claim_spool
from tat.bus.access import pool_ids
from tat.bus.lifecycle import configure_logging, import_tensorflow, stop_on_signals
from tat.bus.options import add_options, values
from tat.bus.session import add_session_args, config_from_args, name_type, open_session
from tat.bus.signing import SigningError

OPTIONS = ("agent", "games", "nodes", "rollout_weight", "rollout_policy", "root_selection", "fast_fraction",
           "fast_nodes", "forced_playouts", "gumbel_q_floor", "graph_search", "reanalyse", "sim", "spool_dir",
           "weights_key", "dt", "max_time", "seed", "heartbeat_s", "retry_after_s", "tf_threads", "inference")
"""The ActorConfig fields that are `tat actor`'s options (`tat.bus.options`); --id is its own."""
RESTART_ENV = "TAT_RESTART"
"""How many times the supervisor has restarted this process: tat.supervise.RESTART_ENV, which
this layer may not import (tests/test_supervise.py checks that the two agree)."""

log = logging.getLogger(__name__)


def restart_count(environ: Mapping[str, str]) -> int:
    """The restarts `environ` says this process has had: 0 without RESTART_ENV."""
    text = environ.get(RESTART_ENV, "").strip()
    if not text:
        return 0
    if not text.isdigit():
        raise ValueError(f"{RESTART_ENV} must be a count of restarts (0, 1, ...), not {text!r}")
    return int(text)


def restarted_seed(seed: int | None, restarts: int) -> int | None:
    """The actor's seed at its `restarts`-th restart: `seed` itself at its first start (0), so
    that a run stays reproducible; after a restart the restart's own stream of `seed`, as
    tat.run.process_seeds derives each process's seed from the run's (numpy's SeedSequence,
    here with spawn key (restarts,)), 32 bits as those are. No seed (fresh entropy) stays none."""
    if seed is None or restarts == 0:
        return seed
    return int(np.random.SeedSequence(seed, spawn_key=(restarts,)).generate_state(1)[0])


def add_parser(subparsers: argparse._SubParsersAction) -> None:


    p = subparsers.add_parser(
        "actor", help="play self-play games and publish them to the replay",
        description="Self-play with the newest weights: K games at once, one batched network call per "
                    "round, episodes spooled on disk until the replay acknowledges them.")
    add_options(p, ActorConfig, OPTIONS)
    p.add_argument("--id", dest="actor_id", default=None, type=name_type("actor id"),
                   help="actor id (default: the id of a free spool under --spool, left by an actor that "
                        "stopped, so its id and unacknowledged episodes live on; else hostname-pid)")
    p.add_argument("--credentials-pool", type=Path, default=None, metavar="DIR",
                   help="log in with one of the per-actor passwords in DIR (<id>.secret files: `tat access init "
                        "--actors N --role-dirs`), the first no live actor sharing --spool holds, and take its id; "
                        "in place of --credentials (docker-compose.yml's replicas)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_session_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    configure_logging(args.verbose)
    stop = stop_on_signals()  # first: a stop while TensorFlow loads (seconds) still ends in order, exit 0
    try:
        if args.credentials_pool is not None:
            if args.credentials is not None:
                raise ValueError("give --credentials or --credentials-pool, not both")
            claim = claim_pooled_spool(args.spool, pool_ids(args.credentials_pool), args.actor_id)
            args.credentials = args.credentials_pool / f"{claim.actor_id}.secret"
        else:
            claim = claim_spool(args.spool, args.actor_id, default_actor_id)  # held until the process ends
    except (SpoolBusy, ValueError) as exc:
        print(f"tat actor: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"tat actor: cannot use the spool {args.spool}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    import_tensorflow(args.verbose)  # after the claim: a refused id or password says so at once
    try:
        options = values(args, ActorConfig, OPTIONS)
        restarts = restart_count(os.environ)
        given, options["seed"] = options["seed"], restarted_seed(options["seed"], restarts)
        config = ActorConfig(**options, actor_id=claim.actor_id, run=args.run)
    except ValueError as exc:
        print(f"tat actor: {exc}", file=sys.stderr)
        return 2
    if config.seed != given:
        log.info("restart %d of this actor: seed %d, derived from --seed %d, so as not to replay its games",
                 restarts, config.seed, given)
    if stop.is_set():
        return 0
    with open_session(config_from_args(args), "actor") as session:
        try:
            return run_actor(config, session, stop, args.alive_file)
        except SigningError as exc:  # --weights-key unreadable or no public key
            print(f"tat actor: {exc}", file=sys.stderr)
            return 2
