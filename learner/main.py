"""`tat learner`: train on the replay and publish weights until SIGTERM/SIGINT (see `tat.learner.service`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from tat.bus.session import name_type
from tat.learner.config import AGENTS, NETWORKS, SCHEDULES, LearnerConfig

DEFAULT_DASHBOARD = "127.0.0.1:8080"
"""Loopback only: serving other machines takes an explicit --dashboard."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat learner`."""
    from tat.bus.session import add_session_args

    d = LearnerConfig()
    p = subparsers.add_parser("learner", help="train the network on the replay and publish weights",
                              description="Train the network of thesis §8.1 on the replay's data (EXPI/EXPIRE: "
                                          "AlphaZero losses; DQN: Q-learning), publish versioned weights on "
                                          "tat/<run>/weights, checkpoint and resume.")
    p.add_argument("--agent", choices=AGENTS, default=d.agent, help=f"default {d.agent}")
    p.add_argument("--schedule", choices=SCHEDULES, default=d.schedule,
                   help="thesis: update after every N episodes (DQN: a step per episode); continuous: train "
                        f"on replay samples within --replay-ratio (default {d.schedule})")
    p.add_argument("--episodes-per-update", type=int, default=d.episodes_per_update, metavar="N",
                   help=f"thesis schedule, EXPI/EXPIRE: new episodes per update (default {d.episodes_per_update})")
    p.add_argument("--replay-ratio", type=float, default=d.replay_ratio, metavar="R",
                   help=f"continuous schedule: most samples trained per position stored (default {d.replay_ratio})")
    p.add_argument("--publish-every", type=int, default=d.publish_every, metavar="STEPS",
                   help=f"continuous schedule: training steps between publications (default {d.publish_every})")
    p.add_argument("--weights-average", type=float, default=d.weights_average, metavar="DECAY",
                   help="publish an exponential moving average of the weights with this decay per step "
                        f"(e.g. 0.99; default {d.weights_average:g}: the raw weights)")
    p.add_argument("--network", choices=sorted(NETWORKS), default=d.network,
                   help=f"architecture: default = ResNet-20 of §8.1, tiny = for tests (default {d.network})")
    p.add_argument("--batch-size", type=int, default=d.batch_size, metavar="B", help=f"default {d.batch_size}")
    p.add_argument("--checkpoint-dir", type=Path, default=None, metavar="DIR",
                   help="write checkpoints here and resume from the newest (default: none)")
    p.add_argument("--checkpoint-every", type=float, default=d.checkpoint_every, metavar="SECONDS",
                   help=f"seconds between checkpoints, 0 = after every update (default {d.checkpoint_every:g})")
    p.add_argument("--log-dir", type=Path, default=None, metavar="DIR", help="TensorBoard event files (default: none)")
    p.add_argument("--dqn-epochs", type=int, default=d.dqn_epochs, metavar="E",
                   help=f"DQN: epochs per training step (default {d.dqn_epochs})")
    p.add_argument("--target-sync", type=int, default=d.target_sync, metavar="EPISODES",
                   help=f"DQN: episodes between target network syncs (default {d.target_sync})")
    p.add_argument("--dashboard", default=DEFAULT_DASHBOARD, metavar="HOST:PORT",
                   help="where the dashboard's web page and JSON API listen, or 'off' (default "
                        f"{DEFAULT_DASHBOARD}: this machine only; e.g. 0.0.0.0:8080 serves every interface)")
    p.add_argument("--id", default=d.id, type=name_type("learner id"), help=f"learner id in the metrics key (default {d.id})")
    p.add_argument("--seed", type=int, default=None, help="seed of the initial weights and the shuffles")
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_session_args(p)
    p.set_defaults(func=run)



def config_from_args(args: argparse.Namespace) -> LearnerConfig:
    """The LearnerConfig of parsed `tat learner` arguments (ValueError on bad values)."""
    return LearnerConfig(
        agent=args.agent, schedule=args.schedule, network=args.network, checkpoint_dir=args.checkpoint_dir,
        log_dir=args.log_dir, checkpoint_every=args.checkpoint_every, episodes_per_update=args.episodes_per_update,
        replay_ratio=args.replay_ratio, batch_size=args.batch_size, dqn_epochs=args.dqn_epochs,
        target_sync=args.target_sync, publish_every=args.publish_every,
        weights_average=args.weights_average, run=args.run, id=args.id, seed=args.seed,
        dashboard=None if args.dashboard == "off" else args.dashboard)


def run(args: argparse.Namespace) -> int:
    from tat.bus.session import config_from_args as session_config, open_session
    from tat.bus.lifecycle import AliveFile, configure_logging, import_tensorflow, stop_on_signals

    configure_logging(args.verbose)
    import_tensorflow(args.verbose)
    try:
        config = config_from_args(args)
    except ValueError as exc:
        raise SystemExit(f"tat learner: {exc}") from None
    stop = stop_on_signals()

    from tat.learner.checkpoint import CheckpointError
    from tat.learner.service import LearnerService

    with open_session(session_config(args), "learner") as session:
        try:
            service = LearnerService(config, session)
        except CheckpointError as exc:  # a checkpoint of another learner, an unreadable identity
            raise SystemExit(f"tat learner: {exc}") from None
        service.alive = AliveFile(args.alive_file)
        service.run(stop)
    return 0
