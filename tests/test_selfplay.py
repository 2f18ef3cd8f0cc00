"""K games' searches advanced in lock-step with one evaluator call per round."""
from __future__ import annotations

import numpy as np

from support.mdps import grid_transposition
from support.toy import ModelEnvironment, RandomMDP, UniformEvaluator
from tat.actor.config import expi, expire
from tat.actor.leaf import NetworkEvaluator
from tat.actor.selfplay import BatchedSearch


class RecordingEvaluator(UniformEvaluator):
    """Uniform, and remembers the size of every batch it was asked for."""

    def __init__(self) -> None:
        super().__init__()
        self.batches: list[int] = []

    def evaluate(self, features, valid):
        self.batches.append(len(features))
        return super().evaluate(features, valid)


def envs(k: int, mdp: RandomMDP) -> list[ModelEnvironment]:
    return [ModelEnvironment(mdp, np.random.default_rng(100 + i)) for i in range(k)]


def test_one_evaluator_call_per_round_serves_all_games():
    mdp = RandomMDP(seed=4, horizon=4, actions=3)
    evaluator = RecordingEvaluator()
    driver = BatchedSearch(envs(4, mdp), evaluator, expire(nodes_per_move=40), np.random.default_rng(0))
    trajectories = driver.play(episodes=6)
    assert len(trajectories) == 6 and driver.stats.episodes == 6
    assert evaluator.calls == driver.stats.rounds == len(evaluator.batches)
    assert max(evaluator.batches) == 4 and sum(evaluator.batches) == driver.stats.leaves
    assert np.mean(evaluator.batches) > 2.5  # mostly full batches
    for trajectory in trajectories:
        assert len(trajectory.samples) == mdp.horizon
        assert np.isclose(trajectory.samples[0].value, trajectory.total_return)
        for sample in trajectory.samples:
            assert np.isclose(sample.policy.sum(), 1.0) and np.all(sample.policy[~sample.valid] == 0)
    assert all(g is None for g in driver.games)
    assert driver.moves == sum(len(t.actions) for t in trajectories)  # finished games' moves


def test_moves_count_the_unfinished_games_too():
    mdp = RandomMDP(seed=4, horizon=6, actions=3)
    driver = BatchedSearch(envs(3, mdp), UniformEvaluator(), expi(nodes_per_move=10), np.random.default_rng(0))
    driver.start(3)
    seen = [driver.moves]
    while driver.running:
        driver.round()
        seen.append(driver.moves)
    assert seen == sorted(seen) and seen[-1] == 3 * mdp.horizon
    assert any(0 < m < 3 * mdp.horizon for m in seen)  # moves show before any game ends


def test_batched_through_the_compiled_network():
    from tat.net.network import Inference, NetworkConfig, build_model

    config = NetworkConfig(board=3, planes=2, actions=3, filters=(4,), blocks_per_stage=1,
                           input_divisors=(1.0, 1.0))
    inference = Inference(build_model(config), config, buckets=(1, 2, 4, 8))
    evaluator = NetworkEvaluator(inference)
    mdp = RandomMDP(seed=1, horizon=3, actions=3)
    driver = BatchedSearch(envs(8, mdp), evaluator, expi(nodes_per_move=20), np.random.default_rng(1))
    trajectories = driver.play(episodes=8)
    assert len(trajectories) == 8
    assert evaluator.calls == driver.stats.rounds < driver.stats.leaves
    assert inference.trace_count <= 4  # one graph per bucket, however many rounds


def test_the_search_counts_run_on_across_the_games_that_ended():
    """Network calls and transpositions are summed like simulations: every state the
    evaluator saw counted once, the ended games' kept; only the graph finds transpositions."""
    counts = {}
    for graph in (False, True):
        mdp = grid_transposition()  # up-then-right and right-then-up meet in the same states
        driver = BatchedSearch([ModelEnvironment(mdp, np.random.default_rng(i)) for i in range(2)],
                               UniformEvaluator(), expi(nodes_per_move=50, graph=graph), np.random.default_rng(0))
        driver.start(4)
        seen = [driver.counts()]
        while driver.running:
            driver.round()
            seen.append(driver.counts())
        assert driver.stats.episodes == 4 and all(g is None for g in driver.games)  # all from the ended games
        for field in ("simulations", "moves", "network_calls", "transpositions"):
            assert [getattr(c, field) for c in seen] == sorted(getattr(c, field) for c in seen), field
        assert seen[-1].network_calls == driver.stats.leaves > 0 and seen[-1].simulations == driver.simulations
        counts[graph] = seen[-1]
    assert counts[False].transpositions == 0 < counts[True].transpositions
    assert counts[True].network_calls < counts[False].network_calls  # a shared node is evaluated once
