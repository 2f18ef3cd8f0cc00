"""§7.2.1's motivating case: "up then right" and "right then up" reach the same distribution.

With exact leaf values every chance node is worth the same (V_r = 0 everywhere), so EXPI
splits its simulations by the prior alone; EXPIRE must recognise one of the two transposed
chance nodes as redundant and spend its simulations on the sibling instead.
"""
from __future__ import annotations

import numpy as np

from support.mdps import grid_transposition, run_search
from support.toy import ModelEnvironment, OracleEvaluator
from tat.actor.config import expi, expire
from tat.actor.tree import subtree

UP, RIGHT = 0, 1
AFTER_UP, AFTER_RIGHT = (b"(0, 1, -1, 1)", 1.0), (b"(1, 0, -1, 1)", 1.0)
M = 300


def search(config):
    mdp = grid_transposition()
    return run_search(ModelEnvironment(mdp, np.random.default_rng(0)), config,
                      OracleEvaluator(mdp, mdp.decode))


def transposed(root):
    """The chance nodes "up, then right" and "right, then up" as (decision node, action)."""
    return (root.children[UP][AFTER_UP], RIGHT), (root.children[RIGHT][AFTER_RIGHT], UP)


def test_expire_spends_the_redundant_transpositions_simulations_elsewhere():
    plain = search(expi(nodes_per_move=M, dirichlet_epsilon=0.0))
    checked = search(expire(nodes_per_move=M, dirichlet_epsilon=0.0))
    index = checked.index
    refs = transposed(checked.root)
    assert index.domain_of[refs[0]] == index.domain_of[refs[1]]  # one equivalence class
    primes = [index.is_prime(r) for r in refs]
    assert sorted(primes) == [False, True]
    redundant = refs[primes.index(False)]
    node, action = redundant
    sibling = 1 - action
    plain_node = plain.root.children[node.action][node.key]

    print(f"\nEXPI   visits at {node.key[0]!r}: {plain_node.child_N}  (transposed action {action})")
    print(f"EXPIRE visits at {node.key[0]!r}: {node.child_N}  R = {node.child_R.round(3)}")
    print(f"root visits EXPI {plain.root.child_N}, EXPIRE {checked.root.child_N}")

    assert node.child_R[action] > 0.9 and node.own_R[action] > 0.9
    # EXPI: the two actions share the node's simulations evenly.
    assert abs(plain_node.child_N[0] - plain_node.child_N[1]) <= 2
    # EXPIRE: the redundant chance node is starved, its sibling gets the simulations.
    assert node.child_N[action] < 0.25 * node.child_N[sibling]
    assert node.child_N[sibling] > plain_node.child_N[sibling] + 30
    assert checked.root.N == plain.root.N == M


def test_tree_reuse_prunes_the_domain_hashmap_to_the_new_root():
    checked = search(expire(nodes_per_move=M, dirichlet_epsilon=0.0))
    checked.play(UP)
    root, index = checked.root, checked.index
    alive = {id(n) for n in subtree(root)}
    refs = {(id(node), a) for node, a in index.domain_of}
    assert refs and all(node in alive for node, _ in refs)
    members = {(id(node), a) for cls in index.classes.values() for node, a in cls.members()}
    assert members == refs
    for (node, a), domain in index.domain_of.items():
        assert domain == frozenset(node.children[a])
    # The transposition one level down survives the pruning: (0, 2) then right and (1, 1)
    # then up both reach (1, 2) with the coin already drawn.
    for coin in (0, 1):
        left = root.child(UP, (f"(0, 2, {coin}, 2)".encode(), 1.0))
        middle = root.child(RIGHT, (f"(1, 1, {coin}, 2)".encode(), 1.0))
        assert index.domain_of[(left, RIGHT)] == index.domain_of[(middle, UP)]
        assert index.is_prime((left, RIGHT)) != index.is_prime((middle, UP))
