"""The graph search (`SearchConfig.graph`): transposed paths share one decision node.

On §7.2.1's grid, "up then right" and "right then up" reach the same states (1, 1, coin).
The tree keeps two copies of each, each evaluated and visited on its own; the graph keeps
one, reached through both chance nodes, so it evaluates fewer states for the same budget
and every visit of a shared node came through one of its two edges. The same search on the
real tat-server plays a whole episode.
"""
from __future__ import annotations

import numpy as np
import pytest

from support.mdps import grid_transposition, run_search
from support.toy import ModelEnvironment, OracleEvaluator
from tat.actor.config import ActorConfig, expi, expire
from tat.actor.leaf import evaluate_requests
from tat.actor.tree import subtree

UP, RIGHT = 0, 1
AFTER_UP, AFTER_RIGHT = (b"(0, 1, -1, 1)", 1.0), (b"(1, 0, -1, 1)", 1.0)
MEETINGS = [(f"(1, 1, {coin}, 2)".encode(), 1.0) for coin in (0, 1)]
M = 300


def search(config, mdp=None):
    mdp = mdp or grid_transposition()
    return run_search(ModelEnvironment(mdp, np.random.default_rng(0)), config, OracleEvaluator(mdp, mdp.decode))


def test_transposed_paths_share_one_node_and_one_evaluation() -> None:
    tree = search(expi(nodes_per_move=M, dirichlet_epsilon=0.0))
    graph = search(expi(nodes_per_move=M, dirichlet_epsilon=0.0, graph=True))
    up, right = graph.root.children[UP][AFTER_UP], graph.root.children[RIGHT][AFTER_RIGHT]
    for key in MEETINGS:
        assert up.child(RIGHT, key) is right.child(UP, key)  # one node, two ways in
        t_up, t_right = tree.root.children[UP][AFTER_UP], tree.root.children[RIGHT][AFTER_RIGHT]
        assert t_up.child(RIGHT, key) is not t_right.child(UP, key)  # the tree's two copies
    shared = [up.child(RIGHT, key) for key in MEETINGS]
    # every visit of the shared nodes came through one of the two chance nodes that lead there
    assert sum(node.N for node in shared) == up.child_N[RIGHT] + right.child_N[UP]
    assert graph.evaluations < tree.evaluations
    assert len(list(subtree(graph.root))) < len(list(subtree(tree.root)))
    assert graph.root.N == tree.root.N == M
    # the value of every state is the same here, so both find the same root values
    assert np.allclose(graph.root.chance_values(), tree.root.chance_values())


def test_the_kept_subtree_is_the_graph_one_level_down() -> None:
    graph = search(expi(nodes_per_move=M, dirichlet_epsilon=0.0, graph=True))
    graph.play(UP)
    root, table = graph.root, graph.table
    assert table is not None and table[(0, root.key)] is root
    assert {id(node) for node in table.values()} == {id(node) for node in subtree(root)}
    assert all(node.parent is None for node in subtree(root))  # no link out to the dropped part of the graph
    for (depth, key), node in table.items():
        assert node.key == key and (depth > 0) == (node is not root)
    while (request := graph.next_request()) is not None:  # the next move's search goes on from it
        prior, value = evaluate_requests(OracleEvaluator(grid_transposition(), grid_transposition().decode),
                                         [request])
        graph.incorporate(prior[0], value[0])
    assert graph.root.N >= M


def test_the_graph_is_expis_alone() -> None:
    with pytest.raises(ValueError, match="graph search is EXPI's"):
        expire(graph=True)
    with pytest.raises(ValueError, match="--graph-search is EXPI's"):
        ActorConfig(agent="expire", graph_search=True)
    with pytest.raises(ValueError, match="not dqn's"):
        ActorConfig(agent="dqn", graph_search=True)
    assert ActorConfig(agent="expi", graph_search=True).search_config().graph
    assert not ActorConfig(agent="expi").search_config().graph


def test_a_graph_search_episode_on_the_server() -> None:
    from tat.actor.leaf import NetworkEvaluator
    from tat.actor.selfplay import BatchedSearch
    from tat.actor.simulator import TatEnvironment
    from tat.net.network import Inference, NetworkConfig, build_model
    from tat.sim.client import TatClient
    from tat.sim.launcher import ServerNotFoundError, find_binary

    try:
        find_binary()
    except ServerNotFoundError:
        pytest.skip("tat-server is not built")
    config = NetworkConfig(filters=(4,), blocks_per_stage=1)
    evaluator = NetworkEvaluator(Inference(build_model(config), config, buckets=(1,)))
    with TatClient(seed=1, max_time=8) as client:
        driver = BatchedSearch([TatEnvironment(client)], evaluator, expi(nodes_per_move=30, graph=True),
                               np.random.default_rng(0))
        (trajectory,) = driver.play(episodes=1)
    assert 1 <= len(trajectory.samples) <= 8
    assert trajectory.total_return == pytest.approx(len(trajectory.samples), abs=1.0)
    assert driver.simulations > 0
