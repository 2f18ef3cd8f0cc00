"""Self-play throughput of one actor process on one core: `python -m tat.actor.bench`.

Pins itself (and so the tat-server it starts, which inherits the mask) to one core, gives
TensorFlow one thread, and measures the batched, pipelined EXPI search from the start of
real episodes (the early, idle-like game) with an untrained network:

* sweep     - simulations/s for K = 1, 4, 16, 64 games, ResNet-20 and a tiny network, over
              the first moves of every game, with the share of time in the network, the
              server calls and the search's Python;
* ablation  - K = 64 with the tiny network (so the rest shows): TatClient vs TatLink,
              sequential vs pipelined calls, the server normal vs SCHED_BATCH;
* episodes  - K = 64 games with ResNet-20 playing whole episodes cut at 40 s (40 moves):
              time of the first move (M = 500 fresh), per move, per game's episode;
* network   - the bare compiled network per batch, the floor of the network share.

Prints one JSON document (bench/main.py turns it into docs/benchmarks.md). The actor at its
own defaults (EXPIRE, M = 64, the Gumbel root, rollouts) is profiled by `tat.actor.profile`.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from tat.actor.config import SearchConfig, expi
from tat.actor.leaf import NetworkEvaluator
from tat.actor.link import TatLink, open_links, serve_in_batches
from tat.actor.selfplay import BatchedSearch
from tat.actor.simulator import TatEnvironment
from tat.sim.client import TatClient
from tat.sim.launcher import ServerConfig, TatServer

THESIS_EPISODE_S = 8 * 60 + 53  # §8.2.2: one EXPI episode took 8 min 53 s


@dataclass(frozen=True)
class SearchBenchConfig:
    core: int = 0
    """The one CPU the actor and its server run on."""
    games: tuple[int, ...] = (1, 4, 16, 64)
    """K values of the sweep."""
    moves: int = 2
    """Moves per game measured in the sweep and ablation: the first (a fresh tree, M
    simulations) and one with tree reuse, both in the deterministic opening."""
    seconds: float = 8.0
    """Repetitions of a sweep/ablation measurement stop at 3 or after this many seconds."""
    nodes_per_move: int = SearchConfig.nodes_per_move
    """M (§8.2.2)."""
    episode_games: int = 64
    """K of the whole-episode measurement."""
    episode_cut_s: float = 40.0
    """--max-time of the episode measurement: at dt = 1 s, at most this many moves."""
    seed: int = 1


@dataclass(frozen=True)
class Net:
    name: str
    filters: tuple[int, ...]
    blocks_per_stage: int


RESNET20 = Net("ResNet-20", (16, 32, 64), 3)
TINY = Net("tiny (8 filters, 1 block)", (8,), 1)


def pin_one_core(core: int) -> None:
    """This process (and children started later) on `core`; TF on one thread."""
    os.sched_setaffinity(0, {core})
    import tensorflow as tf

    tf.config.threading.set_intra_op_parallelism_threads(1)
    tf.config.threading.set_inter_op_parallelism_threads(1)


def make_inference(net: Net, seed: int):
    import keras

    from tat.net.network import Inference, NetworkConfig, build_model

    keras.utils.set_random_seed(seed)
    config = NetworkConfig(filters=net.filters, blocks_per_stage=net.blocks_per_stage)
    inference = Inference(build_model(config), config)
    inference.warm_up(256)
    return inference, inference.model.count_params()


class Actor:
    """One server, K worlds on it and a BatchedSearch over them (a context manager)."""

    def __init__(self, inference, k: int, cfg: SearchBenchConfig, *, max_time: float = 1000.0,
                 link: bool = True, pipeline: bool = True, batch_server: bool = True,
                 search: SearchConfig | None = None) -> None:
        """`search`: the search's settings (default: EXPI at `cfg.nodes_per_move`)."""
        self.server = TatServer(ServerConfig.for_clients(k, seed=cfg.seed, max_time=max_time)).start()
        if batch_server:
            pid = self.server.pid
            assert pid is not None  # started above
            serve_in_batches(pid)
        self.envs: list[TatLink] | list[TatEnvironment]
        try:
            if link:
                self.envs = open_links(self.server.address, k)
                self._closers = [env.close for env in self.envs]
            else:
                clients = [TatClient(*self.server.address) for _ in range(k)]
                self.envs = [TatEnvironment(c) for c in clients]
                self._closers = [c.close for c in clients]
        except BaseException:
            self.server.stop()
            raise
        search = search or expi(nodes_per_move=cfg.nodes_per_move)
        self.driver = BatchedSearch(self.envs, NetworkEvaluator(inference), search,
                                    np.random.default_rng(cfg.seed), pipeline=pipeline)

    def __enter__(self) -> Actor:
        return self

    def __exit__(self, *exc: object) -> None:
        for close in self._closers:
            close()
        self.server.stop()


def measure_moves(start_actor, k: int, moves: int, seconds: float) -> dict:
    """Simulations/s while K fresh games play their first `moves` moves.

    The runs are deterministic (seeded server and search, fixed network), so a repetition
    redoes exactly the same work: up to 3 are made within `seconds` and the median is kept
    (other work on the machine lands in single runs). Fixed work, not a fixed time, so that
    every K and variant measures the same phase of the game: the descent's depth, and with
    it the cost per simulation, changes as an episode goes on."""
    measured: list[dict] = []
    began = time.perf_counter()
    while not measured or (len(measured) < 3 and time.perf_counter() - began < seconds):
        with start_actor() as actor:
            driver = actor.driver
            driver.start(k)
            before, t0 = replace(driver.stats), time.perf_counter()
            while driver.running and not all(g is None or g.moves > moves for g in driver.games):
                driver.round()
            wall = time.perf_counter() - t0
            measured.append(_rates(before, driver.stats, driver.simulations, wall))
    measured.sort(key=lambda m: m["sims_per_s"])
    return {**measured[len(measured) // 2], "runs_sims_per_s": [m["sims_per_s"] for m in measured],
            "runs_simulations": sorted({m["simulations"] for m in measured})}


def _rates(before, after, sims: int, wall: float) -> dict:
    d = {f: getattr(after, f) - getattr(before, f) for f in
         ("rounds", "leaves", "stages", "env_calls", "round_s", "env_s", "encode_s", "network_s")}
    tree = d["round_s"] - d["env_s"] - d["encode_s"] - d["network_s"]
    per_sim = lambda s: 1e6 * s / max(sims, 1)  # noqa: E731 - µs per simulation
    return {
        "simulations": sims, "wall_s": wall, "sims_per_s": sims / wall,
        "us_per_sim": per_sim(wall), "network_us": per_sim(d["network_s"]),
        "env_us": per_sim(d["env_s"]), "encode_us": per_sim(d["encode_s"]), "tree_us": per_sim(tree),
        "other_us": per_sim(wall - d["round_s"]),
        "leaves_per_round": d["leaves"] / max(d["rounds"], 1),
        "calls_per_sim": d["env_calls"] / max(sims, 1),
        "us_per_call": 1e6 * d["env_s"] / max(d["env_calls"], 1),
        "stages_per_round": d["stages"] / max(d["rounds"], 1),
    }


def sweep(cfg: SearchBenchConfig, inferences: dict) -> list[dict]:
    rows = []
    for net, (inference, params) in inferences.items():
        for k in cfg.games:
            rate = measure_moves(lambda: Actor(inference, k, cfg), k, cfg.moves, cfg.seconds)
            rows.append({"network": net.name, "params": params, "games": k, **rate})
            print(f"  {net.name} K={k}: {rate['sims_per_s']:,.0f} sims/s", file=sys.stderr)
    return rows


ABLATION: tuple[tuple[str, dict[str, Any]], ...] = (
    ("TatClient adapter (full decode of every reply), calls one by one",
     dict(link=False, pipeline=False, batch_server=False)),
    ("TatLink raw replies, calls one by one", dict(link=True, pipeline=False, batch_server=False)),
    ("TatLink, pipelined across the games", dict(link=True, pipeline=True, batch_server=False)),
    ("TatLink, pipelined, server SCHED_BATCH (the default)", dict(link=True, pipeline=True, batch_server=True)),
)


def ablation(cfg: SearchBenchConfig, inference) -> list[dict]:
    """The same work (same seeds: same trees) through each variant of the server path."""
    rows = []
    k = max(cfg.games)
    for label, options in ABLATION:
        rate = measure_moves(lambda: Actor(inference, k, cfg, **options), k, cfg.moves, cfg.seconds)
        rows.append({"variant": label, "games": k, **rate})
        print(f"  {label}: {rate['sims_per_s']:,.0f} sims/s", file=sys.stderr)
    return rows


def episodes(cfg: SearchBenchConfig, inference) -> dict:
    """K whole episodes (cut at episode_cut_s) from reset; the first move timed apart."""
    k = cfg.episode_games
    with Actor(inference, k, cfg, max_time=cfg.episode_cut_s) as actor:
        driver = actor.driver
        driver.start(k)
        began = time.perf_counter()
        first_move = None
        trajectories = []
        while driver.running:
            trajectories += driver.round()
            if first_move is None and all(g is None or g.moves >= 1 for g in driver.games):
                first_move = time.perf_counter() - began
        wall = time.perf_counter() - began
        stats = driver.stats
    moves = [len(t.actions) for t in trajectories]
    return {
        "games": k, "cut_s": cfg.episode_cut_s, "wall_s": wall, "first_move_s": first_move,
        "moves_mean": float(np.mean(moves)), "moves_max": int(max(moves)),
        "return_mean": float(np.mean([t.total_return for t in trajectories])),
        "simulations": driver.simulations, "sims_per_s": driver.simulations / wall,
        "sims_per_move": driver.simulations / sum(moves),
        "core_s_per_episode": wall / k, "s_per_move_all_games": wall / float(np.mean(moves)),
        "thesis_ratio": THESIS_EPISODE_S / (wall / k),
        "network_share": stats.network_s / wall, "env_share": stats.env_s / wall,
        "encode_share": stats.encode_s / wall, "tree_share": stats.tree_s / wall,
    }


def bare_network(inferences: dict, batches=(1, 16, 64, 128)) -> list[dict]:
    """Median time of one compiled call per batch size (after a few untimed calls)."""
    rows = []
    for net, (inference, _) in inferences.items():
        for b in batches:
            obs = np.zeros((b, *inference.config.input_shape), np.float32)
            valid = np.ones((b, inference.config.actions), bool)
            times = []
            for i in range(max(13, 600 // b)):
                began = time.perf_counter()
                inference(obs, valid)
                if i >= 3:
                    times.append(time.perf_counter() - began)
            call = float(np.median(times))
            rows.append({"network": net.name, "batch": b, "ms_per_call": 1e3 * call, "us_per_row": 1e6 * call / b})
    return rows


def run(cfg: SearchBenchConfig) -> dict:
    pin_one_core(cfg.core)
    inferences = {net: make_inference(net, cfg.seed) for net in (RESNET20, TINY)}
    print("search: bare network …", file=sys.stderr)
    network = bare_network(inferences)
    print("search: sweep …", file=sys.stderr)
    rows = sweep(cfg, inferences)
    print("search: ablation …", file=sys.stderr)
    variants = ablation(cfg, inferences[TINY][0])
    print(f"search: {cfg.episode_games} whole episodes …", file=sys.stderr)
    episode = episodes(cfg, inferences[RESNET20][0])
    return {"config": asdict(cfg), "network": network, "sweep": rows, "ablation": variants,
            "episodes": episode, "thesis_episode_s": THESIS_EPISODE_S}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tat.actor.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=SearchBenchConfig.seconds)
    parser.add_argument("--moves", type=int, default=SearchBenchConfig.moves)
    parser.add_argument("--episode-games", type=int, default=SearchBenchConfig.episode_games)
    parser.add_argument("--core", type=int, default=SearchBenchConfig.core)
    args = parser.parse_args(argv)
    cfg = SearchBenchConfig(seconds=args.seconds, moves=args.moves, episode_games=args.episode_games,
                            core=args.core)
    json.dump(run(cfg), sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
