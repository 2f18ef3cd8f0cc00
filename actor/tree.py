"""The expecti-max tree (§4.2): decision nodes holding their chance nodes as arrays.

A decision node is a (state, reward) pair. Its chance nodes - one per action - are not
objects: they are the entries of the node's arrays (minigo's `child_N`/`child_W`/prior), so
selection is one vectorised score and one argmax. The decision children of chance node `a`
live in `children[a]`, a dict from (state key, reward) to node, created lazily.

Values follow equation 4.7 with gamma = 1: a decision node's value is the running mean of
the remaining return seen from it (the network's estimate counts as its first sample, a
terminal is worth 0); a chance node's value is the mean of reward + child value over the
simulations that passed through it.
"""
from __future__ import annotations

from collections.abc import Iterator

import numpy as np

Key = tuple[bytes, float]
"""Decision nodes below a chance node are told apart by (state bytes, reward)."""

_TIE = 1e-12
"""Relative spread under which chance values count as equal (float noise, not signal)."""


class DecisionNode:
    """One (state, reward) pair and the statistics of its chance nodes."""

    __slots__ = ("key", "valid", "terminal", "parent", "action", "N", "W", "prior",
                 "child_N", "child_W", "children", "child_R", "own_R", "R", "evaluated")

    def __init__(self, key: Key, valid: np.ndarray, terminal: bool,
                 parent: DecisionNode | None = None, action: int = -1) -> None:
        self.key = key
        self.valid = np.asarray(valid, dtype=bool)
        # A state with no valid action cannot be searched further: treat it as an end.
        self.terminal = bool(terminal) or not self.valid.any()
        self.parent = parent
        self.action = action
        self.N = 0
        self.W = 0.0
        actions = self.valid.shape[0]
        self.prior = np.zeros(actions)
        self.child_N = np.zeros(actions)
        self.child_W = np.zeros(actions)
        self.children: dict[int, dict[Key, DecisionNode]] = {}
        self.child_R = np.zeros(actions)  # EXPIRE: R of each chance node (own or propagated)
        self.own_R = np.zeros(actions)    # EXPIRE: R of equation 7.4 alone
        self.R = 0.0                      # EXPIRE: min over the chance nodes
        self.evaluated = self.terminal    # a terminal needs no network call

    @property
    def reward(self) -> float:
        return self.key[1]

    @property
    def value(self) -> float:
        """V(d) of equation 4.7: expected remaining return (0 before any sample)."""
        return self.W / self.N if self.N else 0.0

    def chance_values(self) -> np.ndarray:
        """V(c) per action; an unvisited chance node takes its parent's value (neutral)."""
        visited = self.child_N > 0
        return np.where(visited, self.child_W / np.maximum(self.child_N, 1), self.value)

    def child(self, action: int, key: Key) -> DecisionNode | None:
        return self.children.get(action, {}).get(key)

    def add_child(self, action: int, key: Key, valid: np.ndarray, terminal: bool) -> DecisionNode:
        node = DecisionNode(key, valid, terminal, parent=self, action=action)
        self.children.setdefault(action, {})[key] = node
        return node

    def set_prior(self, prior: np.ndarray) -> None:
        """Network prior restricted to the valid actions and renormalised over them."""
        prior = np.where(self.valid, np.asarray(prior, dtype=np.float64), 0.0)
        total = prior.sum()
        self.prior = prior / total if total > 0 else self.valid / self.valid.sum()


def uct_scores(node: DecisionNode, exploration: float, redundancy: np.ndarray | None = None) -> np.ndarray:
    """Equation 4.8 (or 7.1 when `redundancy` R per action is given); -inf for invalid actions.

    V_r is the min-max normalised chance value over the valid actions (0 when all are equal).
    """
    q = node.chance_values()
    valid_q = q[node.valid]
    lo, hi = valid_q.min(), valid_q.max()
    if hi - lo > _TIE * max(1.0, abs(hi)):
        relative = (q - lo) / (hi - lo)
    else:
        relative = np.zeros_like(q)
    explore = exploration * np.sqrt(node.N) / (node.child_N + 1.0)
    if redundancy is not None:
        explore = explore - redundancy
    return np.where(node.valid, relative + node.prior * explore, -np.inf)


def backup(leaf: DecisionNode, value: float) -> None:
    """Equation 4.7 from `leaf` to the root: each parent sees reward + its child's sample."""
    node, sample = leaf, float(value)
    node.N += 1
    node.W += sample
    while node.parent is not None:
        parent, action = node.parent, node.action
        sample = node.reward + sample
        parent.child_N[action] += 1
        parent.child_W[action] += sample
        parent.N += 1
        parent.W += sample
        node = parent


def add_dirichlet_noise(node: DecisionNode, epsilon: float, alpha: float,
                        rng: np.random.Generator) -> None:
    """Algorithm 4.2 line 11: P <- (1 - eps) P + eps Dir(alpha), over the valid actions."""
    if epsilon <= 0:
        return
    index = np.flatnonzero(node.valid)
    noise = rng.dirichlet(np.full(index.size, alpha))
    node.prior[index] = (1.0 - epsilon) * node.prior[index] + epsilon * noise


def visit_policy(node: DecisionNode) -> np.ndarray:
    """p_t of Algorithm 4.2 line 20: the chance nodes' visit counts, normalised."""
    counts = np.where(node.valid, node.child_N, 0.0)
    total = counts.sum()
    return counts / total if total > 0 else node.valid / node.valid.sum()


def choose_action(node: DecisionNode, temperature: float, rng: np.random.Generator) -> int:
    """argmax of the visit counts (ties broken at random), or a sample at a temperature."""
    counts = np.where(node.valid, node.child_N, -1.0)
    if temperature > 0 and counts.max() > 0:
        weights = np.where(node.valid, node.child_N, 0.0) ** (1.0 / temperature)
        return int(rng.choice(weights.size, p=weights / weights.sum()))
    best = np.flatnonzero(counts == counts.max())
    return int(rng.choice(best))


def subtree(node: DecisionNode) -> Iterator[DecisionNode]:
    """Every decision node of `node`'s subtree, parents before children."""
    stack = [node]
    while stack:
        current = stack.pop()
        yield current
        for outcomes in current.children.values():
            stack.extend(outcomes.values())

