"""The agent as it is played beside the thesis's metric, on the same episodes' seeds.

The thesis's metric (§8.3, `tat.evaluator.service.play_greedy`) plays the network alone.
Self-play adds the search, so its returns tell what the agent is worth as it plays, but its
episodes are other worlds with root noise on. `same_seeds` plays both with the same N
episode seeds: move t of episode k follows the seed move_seed(s_k, t) on either side
(docs/protocol.md "Seed"), so the chance of each move is drawn from the same stream
whatever the search drew before it. The worlds part only as the two agents act
differently, which is what a comparison on common seeds means here. The search is the actor's
(`tat.actor.selfplay.BatchedSearch`, one batched network call per round for the N games),
with the root's Dirichlet noise off and every move searched fully: the agent at its best,
not at its most exploratory. The Gumbel root (the default) keeps its Gumbel sample: it picks
the actions sequential halving considers, so it is part of that search, not noise added to it.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import cast

import numpy as np

from tat.actor.config import SearchConfig
from tat.actor.game import Trajectory
from tat.actor.leaf import NetworkEvaluator
from tat.actor.link import TatLink
from tat.actor.selfplay import BatchedSearch
from tat.bus.stats import ci95
from tat.evaluator.service import play_greedy
from tat.net.network import Inference
from tat.sim.launcher import ServerConfig, TatServer
from tat.sim.protocol import SEED_LIMIT

NETWORK_ALONE, WITH_SEARCH = "network alone", "with search"
"""The two parts of `same_seeds`, as its progress names them."""
Progress = Callable[[int], None]
"""Told the episodes finished so far while they are played, often (at every network call), so
that the caller decides when to say something; once more with all of them at the end."""


class CountingInference:
    """An inference engine that tells `progress` the episodes `play_greedy` has finished before
    each call: it calls the network once per step with one row per unfinished episode
    (tat.evaluator.service), so N minus the rows have ended."""

    def __init__(self, inference: Inference, episodes: int, progress: Progress) -> None:
        self.inference, self.config = inference, inference.config
        self.episodes, self.progress = episodes, progress

    def __call__(self, obs: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.progress(self.episodes - len(obs))
        return self.inference(obs, valid)


def play_network(inference: Inference, address: tuple[str, int], episodes: int, seeds: Sequence[int] = (),
                 progress: Progress | None = None) -> tuple[np.ndarray, int]:
    """`play_greedy`, the network alone (the thesis's metric), telling `progress` as it plays."""
    if progress is None:
        return play_greedy(inference, address, episodes, seeds)
    # play_greedy uses an engine's call and its `config` only, which the counter has.
    counted = cast(Inference, CountingInference(inference, episodes, progress))
    returns, moves = play_greedy(counted, address, episodes, seeds)
    progress(episodes)
    return returns, moves


def as_evaluated(search: SearchConfig) -> SearchConfig:
    """The self-play search without its exploration: no root noise, no fast moves."""
    return replace(search, dirichlet_epsilon=0.0, temperature=0.0, fast_fraction=0.0)


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """The N episodes' seeds of a comparison seeded `seed`."""
    return [int(s) for s in np.random.default_rng(seed).integers(0, SEED_LIMIT, size=episodes, dtype=np.uint64)]


def play_searched(inference: Inference, address: tuple[str, int], episodes: int, search: SearchConfig,
                  rng_seed: int, seeds: Sequence[int] = (), progress: Progress | None = None
                  ) -> tuple[np.ndarray, int]:
    """(return of each of `episodes` episodes played with the search on the server at
    `address`, one game per connection, with the episode seeds `seeds` (`Game`); moves played).
    `progress` is told the episodes finished after every round (one network call)."""
    links = [TatLink(address) for _ in range(episodes)]
    try:
        batched = BatchedSearch(links, NetworkEvaluator(inference), search, np.random.default_rng(rng_seed),
                                episode_seeds=seeds)
        batched.start(episodes)
        trajectories: list[Trajectory] = []
        while batched.running:  # `BatchedSearch.play`, with a word after every round
            trajectories.extend(batched.round())
            if progress is not None:
                progress(len(trajectories))
    finally:
        for link in links:
            link.close()
    return np.array([t.total_return for t in trajectories]), sum(len(t.actions) for t in trajectories)


@dataclass(frozen=True)
class Returns:
    """One agent's episodes: mean, standard deviation and 95% interval of the returns."""

    mean: float
    std: float
    ci95: float
    episodes: int
    moves: int

    @classmethod
    def of(cls, returns: np.ndarray, moves: int) -> Returns:
        std = float(returns.std())
        return cls(float(returns.mean()), std, ci95(std, len(returns)), len(returns), moves)


@dataclass(frozen=True)
class SameSeeds:
    seed: int
    network: Returns
    """The network alone, greedy (the thesis's metric)."""
    searched: Returns
    """The network plus the search (`as_evaluated`)."""
    nodes: int

    def to_dict(self) -> dict:
        return {"seed": self.seed, "nodes": self.nodes, "network": vars(self.network), "searched": vars(self.searched)}


def same_seeds(inference: Inference, search: SearchConfig, episodes: int, seed: int,
               dt: float | None = None, max_time: float | None = None,
               progress: Callable[[str, int], None] | None = None) -> SameSeeds:
    """Both metrics of one network, each on a fresh tat-server seeded with `seed`; `progress`
    is told (NETWORK_ALONE or WITH_SEARCH, episodes finished) as they are played (`Progress`)."""
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, not {episodes}")
    server = ServerConfig.for_clients(episodes, dt=dt, seed=seed, max_time=max_time)
    seeds = episode_seeds(seed, episodes)
    with TatServer(server) as greedy_server:
        greedy, greedy_moves = play_network(inference, greedy_server.address, episodes, seeds,
                                            None if progress is None else partial(progress, NETWORK_ALONE))
    with TatServer(server) as search_server:
        searched, searched_moves = play_searched(inference, search_server.address, episodes, as_evaluated(search),
                                                 seed, seeds,
                                                 None if progress is None else partial(progress, WITH_SEARCH))
    return SameSeeds(seed, Returns.of(greedy, greedy_moves), Returns.of(searched, searched_moves),
                     search.nodes_per_move)
