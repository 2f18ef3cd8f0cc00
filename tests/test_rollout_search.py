"""The search's rollout leaf (AlphaGo's V = (1 - lambda) v + lambda z) on the real tat-server.

At the first state a house or a wall can be built on the target field [6, 6]. Nothing falls
within a small search's horizon, so with a network that knows nothing (uniform prior, one
constant value) every action looks the same; an idle rollout from each leaf tells them apart:
the house, which spawns 4 infected when it falls, costs the main building ~5 s against ~3 s
for the wall (measured: idle survival 24.7 s, after a wall 21.9 s, after a house 19.5 s)."""
from __future__ import annotations

import numpy as np
import pytest

from support.toy import UniformEvaluator
from tat.actor.config import expi
from tat.actor.leaf import evaluate_requests
from tat.actor.link import TatLink
from tat.actor.mcts import Search
from tat.actor.simulator import RolloutEnvironment, TatEnvironment
from tat.sim.client import TatClient
from tat.sim.protocol import Action

pytestmark = pytest.mark.timeout(120)


def _root_values(env, rollout_weight: float, nodes: int = 150, seed: int = 0) -> np.ndarray:
    config = expi(nodes_per_move=nodes, rollout_weight=rollout_weight, dirichlet_epsilon=0.0)
    search = Search(env, config, np.random.default_rng(seed))
    search.start(env.reset())
    evaluator = UniformEvaluator(value=13.0)
    while (request := search.next_request()) is not None:
        prior, value = evaluate_requests(evaluator, [request])
        search.incorporate(prior[0], value[0])
    assert search.evaluations > 1
    return search.root.chance_values()


def test_only_the_rollout_tells_a_house_from_a_wall(start_server) -> None:
    server = start_server(seed=7)
    with TatLink(("127.0.0.1", server.port)) as link:
        assert isinstance(link, RolloutEnvironment)
        blind = _root_values(link, rollout_weight=0.0)
        seeing = _root_values(link, rollout_weight=1.0)
    house, wall, idle = Action.HOUSE, Action.WALL, Action.IDLE
    # Without rollouts a house and a wall are worth the same: the steps' 1 s each plus the
    # constant (the more visited an action, the deeper its subtree and the more steps it sums).
    assert blind[house] == pytest.approx(blind[wall])
    # With them, the search prefers the wall to the house, and building nothing to either.
    assert seeing[wall] > seeing[house] + 1.0, seeing
    assert seeing[idle] > seeing[wall], seeing


def test_the_mixed_value_on_the_client_adapter(start_server) -> None:
    server = start_server(seed=8)
    with TatClient("127.0.0.1", server.port) as client:
        env = TatEnvironment(client)
        out = env.reset()
        z = env.rollout(0)
        assert z.key[:8] == out.key[:8] and z.reward > 0  # same gold, target, mask; a return
        half = _root_values(env, rollout_weight=0.5, nodes=60)
    assert half[Action.HOUSE] < half[Action.IDLE]


def test_batched_self_play_with_rollouts_over_pipelined_links(start_server) -> None:
    from tat.actor.link import open_links
    from tat.actor.selfplay import BatchedSearch, run_pipelined

    server = start_server(seed=9, max_time=12)
    links = open_links(("127.0.0.1", server.port), 3)
    try:
        config = expi(nodes_per_move=12, rollout_weight=0.5)
        driver = BatchedSearch(links, UniformEvaluator(13.0), config, np.random.default_rng(1))
        assert driver.executor is run_pipelined
        trajectories = driver.play(episodes=3)
    finally:
        for link in links:
            link.close()
    assert len(trajectories) == 3
    for t in trajectories:  # max_time 12 s at dt 1 s: whole episodes, one second per move
        assert 1 <= len(t.samples) <= 12 and t.total_return == pytest.approx(len(t.samples), abs=1.0)
    assert driver.stats.leaves > 0
