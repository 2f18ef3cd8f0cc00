"""The scalar selection of the search's hot path against equations 4.8/7.1 written as arrays."""
from __future__ import annotations

import numpy as np
import pytest

from tat.actor.tree import DecisionNode, uct_action

TIE = 1e-12


def reference_scores(node: DecisionNode, exploration: float, redundancy=None) -> np.ndarray:
    """Equation 4.8 (7.1 with R) over every action, -inf for the invalid ones."""
    q = node.chance_values()
    lo, hi = q[node.valid].min(), q[node.valid].max()
    relative = (q - lo) / (hi - lo) if hi - lo > TIE * max(1.0, abs(hi)) else np.zeros_like(q)
    explore = exploration * np.sqrt(node.N) / (node.child_N + 1.0)
    if redundancy is not None:
        explore = explore - redundancy
    return np.where(node.valid, relative + node.prior * explore, -np.inf)


def random_node(rng: np.random.Generator) -> DecisionNode:
    valid = rng.random(10) < 0.6
    valid[rng.integers(10)] = True
    node = DecisionNode((b"s", 0.0), valid, False)
    node.child_N[:] = np.where(valid, rng.integers(0, 4, 10), 0)
    node.child_W[:] = node.child_N * rng.choice([1.0, 2.0, rng.random() * 30], 10)
    node.N = int(node.child_N.sum()) + 1
    node.W = float(node.child_W.sum()) + rng.random()
    node.set_prior(rng.choice([0.1, 0.2, 0.3], 10))  # repeated values: ties happen
    return node


@pytest.mark.parametrize("with_redundancy", [False, True])
def test_uct_action_is_the_argmax_of_the_equation(with_redundancy):
    rng = np.random.default_rng(0)
    for _ in range(3000):
        node = random_node(rng)
        cost = rng.choice([0.0, 0.5, 1.0], 10) if with_redundancy else None
        exploration = float(rng.choice([0.0, 1.0, np.sqrt(2.0)]))
        expected = int(np.argmax(reference_scores(node, exploration, cost)))
        assert uct_action(node, exploration, cost) == expected


def test_fresh_node_follows_the_prior():
    node = DecisionNode((b"s", 0.0), np.array([True, False, True, True]), False)
    node.set_prior(np.array([0.2, 0.5, 0.5, 0.3]))
    node.N = 1
    assert uct_action(node, 1.0) == 2  # the invalid action 1 never wins, whatever its prior
