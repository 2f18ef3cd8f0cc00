"""EXPIRE's redundancy check (§7.2.2) on hand-made trees."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tat.actor.config import expire
from tat.actor.mcts import select
from tat.actor.redundancy import RedundancyIndex, confidence, redundancy, similarity
from tat.actor.tree import DecisionNode

VALID3 = np.ones(3, bool)


def test_thesis_example_less_confidence_for_fewer_counts():
    """§7.2.2: [1, 2] vs [10, 22] are more similar than [40, 80] vs [100, 221], yet judged
    with less confidence, so the latter is pushed further towards 'redundant'."""
    few = ([1, 2], [10, 22])
    many = ([40, 80], [100, 221])
    assert similarity(*few) > similarity(*many) > 0.9
    assert confidence(*few) == 1 < confidence(*many) == 40
    r_few, r_many = redundancy(*few), redundancy(*many)
    assert r_few < r_many < 1.0
    assert 1.0 - r_many < (1.0 - r_few) / 10
    # Equation 7.4 by hand for [1, 2] vs [10, 22]: sim + (1 - sim) * 1/2.
    sim = 54 / (math.sqrt(5) * math.sqrt(584))
    assert r_few == pytest.approx(sim + (1 - sim) * 0.5)
    print(f"\nR([1,2],[10,22]) = {r_few:.6f}   R([40,80],[100,221]) = {r_many:.6f}")


def test_dissimilar_distributions_are_pushed_towards_zero():
    sim = similarity([10, 1], [1, 10])
    assert sim < 0.9
    assert redundancy([10, 1], [1, 10]) == pytest.approx(sim - sim * 1 / 2)
    assert redundancy([100, 10], [10, 100]) < redundancy([10, 1], [1, 10])


def _root() -> tuple[DecisionNode, RedundancyIndex]:
    return DecisionNode((b"root", 0.0), VALID3, False), RedundancyIndex(np.random.default_rng(0))


def _add(index: RedundancyIndex, node: DecisionNode, action: int, state: bytes, visits: int = 1):
    child = node.add_child(action, (state, 1.0), VALID3, False)
    child.N = visits
    return child, index.move((node, action))


def _members(index: RedundancyIndex, *states: bytes):
    cls = index.classes[frozenset((s, 1.0) for s in states)]
    return cls.prime, set(cls.others)


def test_domain_hashmap_follows_chance_nodes_as_they_gain_children():
    root, index = _root()
    a, b, c = (root, 0), (root, 1), (root, 2)
    _add(index, root, 0, b"A")            # {A}: new domain, a is its prime
    _add(index, root, 1, b"A")            # {A}: b joins as non-prime
    _add(index, root, 2, b"B")            # {B}: c is prime
    assert _members(index, b"A") == (a, {b}) and _members(index, b"B") == (c, set())
    _add(index, root, 2, b"A")            # c moves to {A, B}; {B} is left empty and dropped
    assert frozenset({(b"B", 1.0)}) not in index.classes
    assert _members(index, b"A", b"B") == (c, set())
    _, touched = _add(index, root, 0, b"B")   # the prime a leaves {A}: b is appointed
    assert _members(index, b"A") == (b, set())
    assert _members(index, b"A", b"B") == (c, {a})
    assert b in touched and a in touched
    assert index.is_prime(b) and index.is_prime(c) and not index.is_prime(a)


def test_new_prime_is_drawn_at_random_among_the_non_primes():
    drawn = set()
    for seed in range(20):
        root = DecisionNode((b"root", 0.0), np.ones(4, bool), False)
        index = RedundancyIndex(np.random.default_rng(seed))
        for action in range(4):
            root.add_child(action, (b"A", 1.0), root.valid, False)
            index.move((root, action))
        root.add_child(0, (b"B", 1.0), root.valid, False)
        index.move((root, 0))  # the prime leaves
        drawn.add(index.classes[frozenset({(b"A", 1.0)})].prime[1])
    assert drawn == {1, 2, 3}


def test_own_redundancy_compares_outcome_counts_with_the_prime():
    root, index = _root()
    for state, n in ((b"A", 40), (b"B", 80)):
        _add(index, root, 0, state, n)
    for state, n in ((b"A", 100), (b"B", 221)):
        _add(index, root, 1, state, n)
    index.refresh_subtree(root)
    assert index.own((root, 0)) == 0.0  # the prime
    assert index.own((root, 1)) == pytest.approx(redundancy([40, 80], [100, 221]))
    assert root.child_R[1] == pytest.approx(redundancy([40, 80], [100, 221]))
    assert root.R == 0.0  # chance node 2 is unvisited, hence not redundant: min is 0


def test_propagation_min_over_chance_and_weighted_mean_over_decision_nodes():
    """Two copies of the subtree 'x -> {A}, y -> {B}' below chance node 1 of the root; the
    copies under the second one are non-primes, so the decision nodes there are redundant."""
    root, index = _root()
    two = np.array([True, True, False])
    first = root.add_child(0, (b"P", 1.0), two, False)
    second = root.add_child(1, (b"Q", 1.0), two, False)
    third = root.add_child(1, (b"S", 1.0), two, False)
    first.N, second.N, third.N = 10, 30, 10
    for node in (first, second):
        for action, state in ((0, b"A"), (1, b"B")):
            node.add_child(action, (state, 1.0), VALID3, False).N = 5
            index.move((node, action))
    third.add_child(0, (b"A", 1.0), VALID3, False).N = 5  # third: action 1 unvisited
    index.move((third, 0))
    index.move((root, 0))
    index.move((root, 1))
    index.refresh_subtree(root)
    assert second.child_R == pytest.approx([redundancy([5], [5]), redundancy([5], [5]), 0.0])
    assert second.R == pytest.approx(redundancy([5], [5]))  # min over its valid chance nodes
    assert third.R == 0.0                                 # its action 1 is still unvisited
    assert root.child_R[1] == pytest.approx(second.R * 30 / 40)  # visit-weighted mean
    assert root.child_R[0] == 0.0 and root.R == 0.0


def test_no_redundancy_check_below_a_redundant_node_selected_anyway():
    config = expire(exploration=1.0)
    node = DecisionNode((b"d", 0.0), VALID3, False)
    node.N, node.prior = 30, np.full(3, 1 / 3)
    node.child_N[:] = [10, 10, 10]
    node.child_W[:] = [20.0, 19.0, 10.0]  # relative values 1, 0.9, 0
    node.child_R[:] = [1.0, 0.0, 0.0]     # the best one is redundant: the runner-up wins
    assert select(node, config, check=True) == (1, True)
    node.child_R[:] = [1.0, 1.0, 0.0]     # both redundant: the best wins anyway, checks stop
    assert select(node, config, check=True) == (0, False)
    node.child_R[:] = [1.0, 0.0, 0.0]
    assert select(node, config, check=False) == (0, False)  # below it: plain eq. 4.8
