"""`tat baseline`: the survival time of the idle and the uniformly random policy.

These are the numbers every agent is compared with (thesis Table 8.1: DQN 27 s, EXPI 30 s,
EXPIRE 37 s). Episodes are played against a real tat-server over TCP, one at a time, with
a progress line on stderr."""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from tat.sim.address import parse_address
from tat.sim.arguments import positive_float, positive_int
from tat.sim.client import TatClient

POLICIES = ("idle", "random")


@dataclass(frozen=True)
class BaselineConfig:
    episodes: int = 100
    """Episodes per policy."""
    seed: int = 1
    """Seeds the server (when this command starts one) and the random policy."""
    dt: float = 1.0
    """Seconds per step."""
    sim: str | None = None
    """host:port of a running tat-server; default: start a private one."""


@dataclass(frozen=True)
class Survival:
    policy: str
    returns: np.ndarray

    def row(self) -> str:
        r = self.returns
        return (f"{self.policy:>7} {len(r):>8} {r.mean():>8.2f} {np.percentile(r, 10):>8.2f} "
                f"{np.percentile(r, 90):>8.2f}")


def play_episode(client: TatClient, policy: str, rng: np.random.Generator) -> float:
    """One episode from reset to the end; returns the seconds the main building stood."""
    obs = client.reset()
    total = 0.0
    while not (obs.terminal or obs.truncated):
        action = 0 if policy == "idle" else int(rng.choice(np.flatnonzero(obs.valid)))
        obs = client.step(action)
        total += obs.reward
    return total


def show_progress(policy: str, done: int, total: int, mean: float) -> None:
    """One self-overwriting line on a terminal; a line per tenth of the work in a log."""
    line = f"{policy}: episode {done}/{total}, mean so far {mean:.2f} s"
    if sys.stderr.isatty():
        print(f"\r{line}", end="\n" if done == total else "", file=sys.stderr, flush=True)
    elif done == total or done % max(1, total // 10) == 0:
        print(line, file=sys.stderr, flush=True)


def run_baseline(config: BaselineConfig, policies: tuple[str, ...] = POLICIES) -> list[Survival]:
    rng = np.random.default_rng(config.seed)
    if config.sim:
        host, port = parse_address(config.sim)
        client = TatClient(host, port, dt=config.dt)
    else:
        client = TatClient(dt=config.dt, seed=config.seed)
    results = []
    with client:
        for policy in policies:
            returns = np.empty(config.episodes)
            for i in range(config.episodes):
                returns[i] = play_episode(client, policy, rng)
                show_progress(policy, i + 1, config.episodes, float(returns[: i + 1].mean()))
            results.append(Survival(policy, returns))
    return results


def run(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        print("tat baseline: --episodes must be at least 1", file=sys.stderr)
        return 2
    config = BaselineConfig(episodes=args.episodes, seed=args.seed, dt=args.dt, sim=args.sim)
    policies = POLICIES if args.policy == "both" else (args.policy,)
    try:
        results = run_baseline(config, policies)
    except (ConnectionError, OSError, ValueError) as exc:
        print(f"tat baseline: {exc}", file=sys.stderr)
        return 1
    print(f"{'policy':>7} {'episodes':>8} {'mean s':>8} {'p10 s':>8} {'p90 s':>8}")
    for result in results:
        print(result.row())
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "baseline", help="survival time of the idle and random policies",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=positive_int, default=BaselineConfig.episodes,
                        help="episodes per policy (default %(default)s)")
    parser.add_argument("--policy", choices=(*POLICIES, "both"), default="both",
                        help="which policy (default %(default)s)")
    parser.add_argument("--seed", type=int, default=BaselineConfig.seed,
                        help="seed of server and policy (default %(default)s)")
    parser.add_argument("--dt", type=positive_float, default=BaselineConfig.dt,
                        help="seconds per step (default %(default)s)")
    parser.add_argument("--sim", metavar="HOST:PORT", help="use a running tat-server instead of starting one")
    parser.set_defaults(func=run)
