"""`tat actor`: self-play that feeds the replay (see tat.actor.service)."""
from __future__ import annotations

import argparse
from pathlib import Path
from tat.actor.config import ROLLOUT_POLICIES


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from tat.bus.session import add_session_args, name_type

    from tat.actor.service import AGENTS, ActorConfig

    d = ActorConfig(actor_id="-")
    p = subparsers.add_parser(
        "actor", help="play self-play games and publish them to the replay",
        description="Self-play with the newest weights: K games at once, one batched network call per "
                    "round, episodes spooled on disk until the replay acknowledges them.")
    p.add_argument("--agent", choices=AGENTS, default=d.agent, help="default %(default)s")
    p.add_argument("--games", type=int, default=d.games, help="K, games played at once (default %(default)s)")
    p.add_argument("--nodes", type=int, default=d.nodes, help="M, decision nodes per move (default %(default)s)")
    p.add_argument("--rollout-weight", type=float, default=d.rollout_weight, metavar="LAMBDA",
                   help="leaf value = (1 - LAMBDA) x network + LAMBDA x the return of a rollout tat-server plays "
                        "from the leaf (default %(default)s: the network alone, as the thesis)")
    p.add_argument("--rollout-policy", type=int, choices=sorted(ROLLOUT_POLICIES), default=d.rollout_policy,
                   help="the rollouts' default policy: 0 idle, 1 uniformly random (default %(default)s)")
    p.add_argument("--id", dest="actor_id", default=None, type=name_type("actor id"),
                   help="actor id (default: the id of a free spool under --spool, left by an actor that "
                        "stopped, so its id and unacknowledged episodes live on; else hostname-pid)")
    p.add_argument("--sim", metavar="HOST:PORT", help="a running tat-server (default: start a private one)")
    p.add_argument("--spool", type=Path, default=d.spool_dir, help="spool directory (default %(default)s)")
    p.add_argument("--dt", type=float, default=d.dt, help="seconds per step (default %(default)s)")
    p.add_argument("--max-time", type=float, default=d.max_time, help="episode cut in seconds (default %(default)s)")
    p.add_argument("--seed", type=int, default=None, help="seed of server and search (default: entropy)")
    p.add_argument("--heartbeat", type=float, default=d.heartbeat_s, help="seconds between heartbeats")
    p.add_argument("--tf-threads", type=int, default=d.tf_threads, metavar="N",
                   help="TensorFlow threads, 0 = one per core (default %(default)s: fastest for the batched search)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_session_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys


    from tat.bus.session import config_from_args, open_session
    from tat.bus.lifecycle import configure_logging, import_tensorflow, stop_on_signals

    from tat.actor.service import ActorConfig, default_actor_id, run_actor
    from tat.actor.spool import SpoolBusy, claim_spool

    configure_logging(args.verbose)
    import_tensorflow(args.verbose)
    try:
        claim = claim_spool(args.spool, args.actor_id, default_actor_id)  # held until the process ends
    except SpoolBusy as exc:
        print(f"tat actor: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"tat actor: cannot use the spool {args.spool}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    try:
        config = ActorConfig(agent=args.agent, games=args.games, nodes=args.nodes,
                             rollout_weight=args.rollout_weight, rollout_policy=args.rollout_policy,
                             actor_id=claim.actor_id, run=args.run, sim=args.sim,
                             spool_dir=args.spool, dt=args.dt, max_time=args.max_time, seed=args.seed,
                             heartbeat_s=args.heartbeat, tf_threads=args.tf_threads)
    except ValueError as exc:
        print(f"tat actor: {exc}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    with open_session(config_from_args(args), "actor") as session:
        return run_actor(config, session, stop, args.alive_file)
