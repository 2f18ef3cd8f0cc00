"""EXPI/EXPIRE search against exact expecti-max ground truth on small Python MDPs."""
from __future__ import annotations

import numpy as np
import pytest

from support.mdps import GAMBLE, run_search
from support.toy import ModelEnvironment, OracleEvaluator, TableMDP, UniformEvaluator, exact_q_values
from tat.actor.config import expi, expire
from tat.actor.leaf import NetworkEvaluator
from tat.actor.mcts import Search
from tat.actor.selfplay import Game
from tat.actor.tree import subtree


def expectimax(mdp: TableMDP, state) -> np.ndarray:
    """Q(state, a) by exhaustive recursion over the table (-inf where invalid)."""
    def v(s):
        return 0.0 if mdp.terminal(s) else max(expectimax(mdp, s))
    return np.array([sum(p * (r + v(n)) for p, n, r in mdp.table[(state, a)])
                     if (state, a) in mdp.table else -np.inf for a in range(mdp.actions)])


def env(mdp: TableMDP = GAMBLE, seed: int = 0) -> ModelEnvironment:
    return ModelEnvironment(mdp, np.random.default_rng(seed))


def test_ground_truth_of_the_gamble():
    q = expectimax(GAMBLE, "S0")
    np.testing.assert_allclose(q, [2.4, 2.9375, 1.18])
    np.testing.assert_allclose(exact_q_values(GAMBLE, "S0"), q)


@pytest.mark.parametrize("config", [expi(nodes_per_move=1000), expire(nodes_per_move=1000)],
                         ids=["EXPI", "EXPIRE"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_finds_the_optimal_first_action_with_a_uniform_evaluator(config, seed):
    best = int(np.argmax(expectimax(GAMBLE, "S0")))
    search = run_search(env(seed=seed), config, UniformEvaluator(), seed=seed)
    assert search.choose() == best, search.root.child_N
    assert search.policy()[best] > 0.5


def test_finds_it_through_a_tiny_keras_network_on_the_compiled_path():
    import keras

    from tat.net.network import Inference, NetworkConfig, build_model

    keras.utils.set_random_seed(0)  # the found action is robust to the init (seeds 0-9 checked)
    config = NetworkConfig(board=3, planes=2, actions=3, filters=(4,), blocks_per_stage=1,
                           input_divisors=(1.0, 1.0))
    model = build_model(config)
    value = model.get_layer("value_dense")  # untrained: keep the random policy, neutral value
    value.set_weights([np.zeros_like(w) for w in value.get_weights()])
    inference = Inference(model, config, buckets=(1, 4))
    evaluator = NetworkEvaluator(inference)
    search = run_search(env(), expi(nodes_per_move=2000), evaluator)
    assert search.choose() == 1, search.root.child_N
    assert inference.trace_count == 1 and evaluator.calls == search.evaluations


def test_chance_values_approach_exact_q_with_exact_leaf_values():
    q = expectimax(GAMBLE, "S0")
    search = run_search(env(), expi(nodes_per_move=2000), OracleEvaluator(GAMBLE, GAMBLE.decode))
    root = search.root
    seen = root.child_N >= 50
    estimate = root.child_W / np.maximum(root.child_N, 1)
    np.testing.assert_allclose(estimate[seen], q[seen], atol=0.1)
    assert np.argmax(root.child_N) == np.argmax(q)


def test_every_search_ends_within_its_budget_even_on_a_fully_known_tree():
    environment = env()
    search = run_search(environment, expire(nodes_per_move=3000), UniformEvaluator())
    nodes = list(subtree(search.root))
    assert search.root.N == 3000 and search.simulations == 2999
    assert len(nodes) < 60  # the tree is complete: nearly all simulations hit known terminals
    assert search.evaluations == sum(not n.terminal for n in nodes)
    assert environment.restores == search.simulations - 1  # the first runs from the save


def test_decision_nodes_are_state_reward_pairs():
    mdp = TableMDP({("S", 0): [(0.5, "T", 1.0), (0.5, "T", 2.0)], ("T", 0): [(1.0, "E", 0.0)]},
                   initial="S", actions=1)
    search = run_search(env(mdp), expi(nodes_per_move=50), UniformEvaluator())
    keys = sorted(search.root.children[0])
    assert keys == [(b"'T'", 1.0), (b"'T'", 2.0)]
    assert search.root.child_W[0] / search.root.child_N[0] == pytest.approx(1.5, abs=0.2)


def test_backup_is_the_running_mean_of_reward_plus_child_value():
    mdp = TableMDP({("A", 0): [(1.0, "B", 1.0)], ("B", 0): [(1.0, "C", 2.0)]},
                   initial="A", actions=1)
    search = run_search(env(mdp), expi(nodes_per_move=4), UniformEvaluator(value=10.0))
    # root: net 10, then samples 1 + 10 (B new), 1 + 2 + 0 (C terminal, new), 3 (C known).
    root, b = search.root, search.root.children[0][(b"'B'", 1.0)]
    assert root.N == 4 and root.value == pytest.approx((10 + 11 + 3 + 3) / 4)
    assert b.N == 3 and b.value == pytest.approx((10 + 2 + 2) / 3)
    assert root.child_W[0] / root.child_N[0] == pytest.approx((11 + 3 + 3) / 3)


def test_root_prior_gets_dirichlet_noise_on_valid_actions_only():
    mdp = TableMDP({("S", 0): [(1.0, "E", 1.0)], ("S", 2): [(1.0, "E", 0.0)]}, "S", actions=3)
    search = Search(env(mdp), expi(), np.random.default_rng(0))
    search.start(search.env.reset())
    request = search.next_request()
    search.incorporate(np.array([0.5, 0.0, 0.5]), 0.0)
    prior = search.root.prior
    assert request.valid.tolist() == [True, False, True]
    assert prior[1] == 0 and prior.sum() == pytest.approx(1.0) and prior[0] != 0.5


def test_a_game_plays_to_the_end_and_labels_states_with_the_return_to_go():
    game = Game(env(seed=3), expi(nodes_per_move=200), np.random.default_rng(3))
    evaluator = UniformEvaluator()
    while (request := game.next_request()) is not None:
        prior, value = evaluator.evaluate(request.features[None], request.valid[None])
        game.incorporate(prior[0], value[0])
    trajectory = game.trajectory()
    assert game.finished and len(trajectory.samples) == 3  # every path of the gamble: 3 moves
    assert trajectory.actions[0] == 1
    rewards = np.array(trajectory.rewards)
    for t, sample in enumerate(trajectory.samples):
        assert sample.value == pytest.approx(rewards[t:].sum())
        assert sample.policy.sum() == pytest.approx(1.0) and np.all(sample.policy[~sample.valid] == 0)
    assert trajectory.samples[0].features.argmax() == GAMBLE.states.index("S0")


def test_reused_root_keeps_its_visits_and_search_tops_it_up_to_m():
    search = run_search(env(seed=5), expi(nodes_per_move=300), UniformEvaluator())
    action = search.choose()
    kept = {key: node.N for key, node in search.root.children[action].items()}
    before = search.simulations
    outcome = search.play(action)
    reached = (outcome.key, outcome.reward)
    assert search.root.key == reached and search.root.N == kept[reached] > 1
    assert search.root.parent is None
    evaluator = UniformEvaluator()
    while (request := search.next_request()) is not None:
        prior, value = evaluator.evaluate(request.features[None], request.valid[None])
        search.incorporate(prior[0], value[0])
    assert search.simulations - before == 300 - kept[reached]
    assert search.root.N == 300
