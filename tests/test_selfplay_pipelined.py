"""The multi-game driver with pipelined environment calls: same games as the sequential
driver (and as K games played alone), every game progresses, the calls have the shape
promised (restore + action in one write), and it runs against the real tat-server."""
from __future__ import annotations

import numpy as np
import pytest

from support.toy import ModelEnvironment, PipelinedModelEnvironment, RandomMDP
from tat.actor.config import expi, expire
from tat.actor.leaf import evaluate_requests
from tat.actor.selfplay import BatchedSearch, Game, run_pipelined, run_sequential
from tat.actor.simulator import ACTION_CALLS, RESET, RESTORE, SAVE, TatEnvironment
from tat.actor.tree import subtree


class RowEvaluator:
    """Prior and value a fixed function of each row alone, so that how the leaves are
    batched cannot change any answer (a network may differ in the last bit per bucket)."""

    def __init__(self) -> None:
        self.batches: list[int] = []

    def evaluate(self, features: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.batches.append(len(features))
        rows = features.reshape(len(features), -1).astype(np.float64)
        signature = rows.sum(axis=1, keepdims=True) + rows[:, :1]
        logits = np.cos(np.arange(1, valid.shape[1] + 1) * signature)
        prior = np.where(valid, np.exp(logits), 0.0)
        return prior / prior.sum(axis=1, keepdims=True), 3.0 * np.sin(signature[:, 0])


MDP = RandomMDP(seed=7, horizon=5, actions=4, branching=3)


def toy_envs(k: int, pipelined: bool):
    kind = PipelinedModelEnvironment if pipelined else ModelEnvironment
    return [kind(MDP, np.random.default_rng(50 + i)) for i in range(k)]


def tree_stats(driver: BatchedSearch) -> list[list[tuple]]:
    """Every running game's tree, node by node: key, visits, value sum, child counts."""
    return [[(n.key, n.N, n.W, n.child_N.tolist()) for n in subtree(g.search.root)]
            for g in driver.games if g is not None and g.search.root is not None]


def same_games(a, b) -> None:
    assert [t.actions for t in a] == [t.actions for t in b]
    assert [t.rewards for t in a] == [t.rewards for t in b]
    for ta, tb in zip(a, b):
        for sa, sb in zip(ta.samples, tb.samples):
            np.testing.assert_array_equal(sa.policy, sb.policy)


@pytest.mark.parametrize("config", [expi(nodes_per_move=60), expire(nodes_per_move=60)],
                         ids=["EXPI", "EXPIRE"])
def test_pipelined_driver_plays_the_same_games_as_the_sequential_one(config):
    runs = {}
    for pipelined in (False, True):
        driver = BatchedSearch(toy_envs(6, pipelined), RowEvaluator(), config, np.random.default_rng(3))
        assert driver.executor is (run_pipelined if pipelined else run_sequential)
        driver.start(9)
        for _ in range(25):
            driver.round()
        mid = tree_stats(driver)
        runs[pipelined] = (mid, driver.play(0), driver)
    (mid_a, done_a, a), (mid_b, done_b, b) = runs[False], runs[True]
    assert mid_a == mid_b and len(mid_a) == 6
    same_games(done_a, done_b)
    assert len(done_a) == 9
    for field in ("rounds", "leaves", "stages", "env_calls", "episodes"):
        assert getattr(a.stats, field) == getattr(b.stats, field), field
    assert a.evaluator.batches == b.evaluator.batches


def test_each_batched_game_is_the_game_it_would_be_alone():
    """K games in lock-step, pipelined, give exactly the K games played one by one."""
    k, config = 5, expi(nodes_per_move=40)
    driver = BatchedSearch(toy_envs(k, True), RowEvaluator(), config, np.random.default_rng(11))
    together = driver.play(k)  # in completion order
    seeds = np.random.default_rng(11).integers(2**63, size=k)
    alone = []
    for env, seed in zip(toy_envs(k, False), seeds):
        game, evaluator = Game(env, config, np.random.default_rng(int(seed))), RowEvaluator()
        while (request := game.next_request()) is not None:
            prior, value = evaluate_requests(evaluator, [request])
            game.incorporate(prior[0], value[0])
        alone.append(game.trajectory())
    assert sorted(t.actions for t in together) == sorted(t.actions for t in alone)
    assert sorted(t.rewards for t in together) == sorted(t.rewards for t in alone)


def test_every_game_progresses_and_calls_have_the_promised_shape():
    envs = toy_envs(8, True)
    driver = BatchedSearch(envs, RowEvaluator(), expi(nodes_per_move=30), np.random.default_rng(0))
    driver.start(1000)  # more than will finish: no slot ever runs dry
    finished = []
    for _ in range(300):
        finished += driver.round()
    assert driver.evaluator.batches == [8] * 300  # every game brings a leaf to every round
    steps = [env.steps for env in envs]
    assert min(steps) > 0.5 * max(steps)  # all games advance, none starves
    assert len(finished) >= 8 and {t.samples[0].features.shape for t in finished} == {(3, 3, 2)}
    firsts = {SAVE, RESTORE}
    for env in envs:
        for call in env.calls:
            assert (call in ACTION_CALLS or call == bytes((RESET,))
                    or (len(call) == 2 and call[0] in firsts and call[1:] in ACTION_CALLS))
    openers = sum(len(c) == 2 for env in envs for c in env.calls)
    moves = sum(len(t.actions) for t in finished) + sum(g.moves for g in driver.games)
    # Each simulation opens with one "save/restore + a" write; so does each move but the
    # first after a new root (the world is still there, nothing to restore).
    assert driver.simulations <= openers <= driver.simulations + moves
    assert driver.stats.env_calls == sum(len(env.calls) for env in envs)


def test_trace_count_stays_constant_over_a_whole_multi_game_run():
    from tat.actor.leaf import NetworkEvaluator
    from tat.net.network import Inference, NetworkConfig, build_model

    config = NetworkConfig(board=3, planes=2, actions=4, filters=(4,), blocks_per_stage=1,
                           input_divisors=(1.0, 1.0))
    inference = Inference(build_model(config), config, buckets=(1, 2, 4, 8))
    inference.warm_up()
    traced = (inference.trace_count, inference.traces)
    assert traced == (4, 4)
    mdp = RandomMDP(seed=2, horizon=4, actions=4, feature_shape=(3, 3, 2))
    envs = [PipelinedModelEnvironment(mdp, np.random.default_rng(i)) for i in range(7)]
    evaluator = NetworkEvaluator(inference)
    driver = BatchedSearch(envs, evaluator, expi(nodes_per_move=25), np.random.default_rng(0))
    trajectories = driver.play(17)  # slots empty at different times: batches of 7 down to 1
    assert len(trajectories) == 17 and evaluator.calls == driver.stats.rounds
    assert driver.stats.leaves < 7 * driver.stats.rounds  # the batch size did vary
    assert (inference.trace_count, inference.traces) == traced


# === Against the real tat-server ===================================================


@pytest.fixture
def seeded(start_server):
    """A fresh server with --seed 5 and episodes cut at 10 s (at most 10 moves)."""
    return lambda: start_server(seed=5, max_time=10)


def server_run(server, k: int, pipeline: bool, kind: str):
    from tat.actor.link import open_links
    from tat.sim.client import TatClient

    if kind == "link":
        envs = open_links(server.address, k)
    else:
        envs = [TatEnvironment(TatClient(*server.address)) for _ in range(k)]
    try:
        driver = BatchedSearch(envs, RowEvaluator(), expire(nodes_per_move=25),
                               np.random.default_rng(1), pipeline=pipeline)
        return driver.play(k), driver
    finally:
        for env in envs:
            (env.client if kind == "client" else env).close()


@pytest.mark.timeout(60)
def test_four_games_on_the_real_server_pipelined_equal_sequential(seeded):
    """Same seed, same connection order: every connection replays the same stream, so the
    pipelined and sequential drivers - and the TatClient adapter - see the same worlds."""
    (seq, a), (pipe, b), (client, c) = (server_run(seeded(), 4, p, kind) for p, kind in
                                        ((False, "link"), (True, "link"), (True, "client")))
    same_games(seq, pipe)
    same_games(pipe, client)
    assert len(pipe) == 4 and all(1 <= len(t.samples) <= 10 for t in pipe)
    assert all(t.samples[0].features.shape == (13, 13, 8) for t in pipe)
    assert a.stats.env_calls == b.stats.env_calls == c.stats.env_calls
    # calls of several games share a stage: 1.85 calls a stage on these games, 1 unpipelined
    assert b.stats.stages < b.stats.env_calls * 2 / 3
    assert b.stats.env_s > 0 and b.stats.network_s > 0 and b.stats.tree_s > 0


@pytest.mark.timeout(60)
def test_four_games_through_the_compiled_network_on_the_server(seeded):
    from tat.actor.leaf import NetworkEvaluator
    from tat.actor.link import open_links
    from tat.net.network import Inference, NetworkConfig, build_model

    config = NetworkConfig(filters=(4,), blocks_per_stage=1)  # real 13x13x8 input, tiny body
    inference = Inference(build_model(config), config, buckets=(1, 2, 4))
    inference.warm_up()
    server = seeded()
    envs = open_links(server.address, 4)
    try:
        driver = BatchedSearch(envs, NetworkEvaluator(inference), expi(nodes_per_move=30),
                               np.random.default_rng(2))
        trajectories = driver.play(6)
    finally:
        for env in envs:
            env.close()
    assert len(trajectories) == 6 and driver.stats.episodes == 6
    assert all(0 < t.wall_time < 60 for t in trajectories)
    for t in trajectories:
        assert t.total_return == pytest.approx(len(t.samples), abs=1.0)  # 1 s per move until the end
    assert inference.trace_count == 3
