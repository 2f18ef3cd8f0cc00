"""The expecti-max tree (§4.2): decision nodes holding their chance nodes as arrays.

A decision node is a (state, reward) pair. Its chance nodes - one per action - are not
objects: they are the entries of the node's arrays (minigo's `child_N`/`child_W`/prior).
The decision children of chance node `a` live in `children[a]`, a dict from (state key,
reward) to node, created lazily. Selection (`uct_action`) reads the arrays once as Python
lists and scores the valid actions in a loop: with at most 10 actions a numpy call costs
more than its arithmetic, and selection runs at every level of every simulation.

Values follow equation 4.7 with gamma = 1: a decision node's value is the running mean of
the remaining return seen from it (the network's estimate counts as its first sample, a
terminal is worth 0); a chance node's value is the mean of reward + child value over the
simulations that passed through it.
"""
from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

Key = tuple[bytes, float]
"""Decision nodes below a chance node are told apart by (state bytes, reward)."""

_TIE = 1e-12
"""Relative spread under which chance values count as equal (float noise, not signal)."""


class DecisionNode:
    """One (state, reward) pair and the statistics of its chance nodes."""

    __slots__ = ("key", "valid", "actions", "terminal", "parent", "action", "N", "W", "prior",
                 "child_N", "child_W", "children", "child_R", "own_R", "R", "evaluated")

    def __init__(self, key: Key, valid: np.ndarray, terminal: bool,
                 parent: DecisionNode | None = None, action: int = -1) -> None:
        self.key = key
        self.valid = np.asarray(valid, dtype=bool)
        # On a 10-element mask a comprehension beats np.flatnonzero (~1 us vs ~4 us).
        self.actions: tuple[int, ...] = tuple(a for a, ok in enumerate(self.valid.tolist()) if ok)
        # A state with no valid action cannot be searched further: treat it as an end.
        self.terminal = bool(terminal) or not self.actions
        self.parent = parent
        self.action = action
        self.N = 0
        self.W = 0.0
        # One allocation for the five per-action arrays (rows of one block): a node is made
        # at nearly every simulation.
        block = np.zeros((5, self.valid.shape[0]))
        self.prior, self.child_N, self.child_W = block[0], block[1], block[2]
        self.children: dict[int, dict[Key, DecisionNode]] = {}
        self.child_R = block[3]  # EXPIRE: R of each chance node (own or propagated)
        self.own_R = block[4]    # EXPIRE: R of equation 7.4 alone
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

    def link_child(self, action: int, node: DecisionNode) -> None:
        """Make `node`, reached before by another path, this chance node's outcome too (a
        transposition: its statistics and subtree are shared; its parent link stays the first)."""
        self.children.setdefault(action, {})[node.key] = node

    def set_prior(self, prior: np.ndarray) -> None:
        """Network prior restricted to the valid actions and renormalised over them."""
        prior = np.where(self.valid, np.asarray(prior, dtype=np.float64), 0.0)
        total = prior.sum()
        self.prior = prior / total if total > 0 else self.valid / self.valid.sum()


def normalised_values(node: DecisionNode, n: list[float], w: list[float]) -> tuple[list[float], float, float]:
    """V_r of equation 4.8 as (q, lo, spread): V_r(a) = (q[i] - lo) / spread for the i-th of
    `node.actions`, the chance values min-max normalised over the valid actions (0 for all
    when they are equal: spread is then 0), an unvisited one valued as its parent. `n` and
    `w` are the node's child_N and child_W as lists; the caller divides, in its own loop."""
    parent_value = node.W / node.N if node.N else 0.0
    q = [w[a] / n[a] if n[a] > 0 else parent_value for a in node.actions]
    lo, hi = min(q), max(q)
    spread = hi - lo
    return q, lo, (spread if spread > _TIE * max(1.0, abs(hi)) else 0.0)


def uct_action(node: DecisionNode, exploration: float, redundancy: np.ndarray | None = None) -> int:
    """argmax over the valid actions of equation 4.8 (7.1 when `redundancy` R is given).

    Score: V_r + P * (E * sqrt(T(d)) / (T(c) + 1) - R) (`normalised_values` for V_r). Ties
    go to the lowest action id, as np.argmax would.
    """
    n, prior = node.child_N.tolist(), node.prior.tolist()
    cost = redundancy.tolist() if redundancy is not None else None
    q, lo, spread = normalised_values(node, n, node.child_W.tolist())
    scale = exploration * math.sqrt(node.N)
    actions = node.actions
    best, best_score = actions[0], -math.inf
    for a, qa in zip(actions, q):
        explore = scale / (n[a] + 1.0)
        if cost is not None:
            explore -= cost[a]
        score = ((qa - lo) / spread if spread else 0.0) + prior[a] * explore
        if score > best_score:
            best, best_score = a, score
    return best


def forced_action(node: DecisionNode, k: float, redundant: np.ndarray | None = None) -> int | None:
    """KataGo's forced playouts: the valid action furthest below sqrt(k x P(a) x the node's
    chance visits), or None when none is below (ties to the lowest id). Actions marked
    `redundant` (EXPIRE: R at or over its threshold) are never forced."""
    n, prior = node.child_N.tolist(), node.prior.tolist()
    skip = redundant.tolist() if redundant is not None else None
    total = sum(n[a] for a in node.actions)
    best, deficit = None, 0.0
    for a in node.actions:
        short = math.sqrt(k * prior[a] * total) - n[a]
        if short > deficit and not (skip and skip[a]):
            best, deficit = a, short
    return best


def pruned_policy(node: DecisionNode, k: float, exploration: float,
                  redundancy: np.ndarray | None = None) -> np.ndarray:
    """KataGo's policy target pruning after forced playouts (k): every action but the most
    visited gives back as many of its forced visits sqrt(k x P(a) x total) as it can while
    its UCT score (4.8, or 7.1 with the redundancy R as `uct_action`) stays at most the most
    visited one's, and an action left with a single visit drops out; the rest normalised."""
    n, prior = node.child_N.tolist(), node.prior.tolist()
    cost = redundancy.tolist() if redundancy is not None else [0.0] * len(n)
    actions = node.actions
    total = sum(n[a] for a in actions)
    if total <= 0:
        return visit_policy(node)
    q, lo, spread = normalised_values(node, n, node.child_W.tolist())
    values = {a: (qa - lo) / spread if spread else 0.0 for a, qa in zip(actions, q)}
    scale = exploration * math.sqrt(node.N)
    best = max(actions, key=lambda a: (n[a], -a))
    ceiling = values[best] + prior[best] * (scale / (n[best] + 1.0) - cost[best])
    counts = np.zeros(node.valid.size)
    for a in actions:
        keep = n[a]
        if a != best and keep > 0 and prior[a] > 0:
            # score(v) = V_r + P (scale / (v + 1) - R) falls with v: the fewest visits at
            # which it is at most the ceiling are what UCT would have given the action
            room = (ceiling - values[a]) / prior[a] + cost[a]
            earned = scale / room - 1.0 if room > 0 else math.inf
            keep = min(n[a], max(n[a] - math.sqrt(k * prior[a] * total), earned, 0.0))
            if keep < n[a] and keep <= 1.0:
                keep = 0.0
        counts[a] = keep
    return counts / counts.sum()


def backup(path: list[tuple[DecisionNode, int]], leaf: DecisionNode, value: float) -> None:
    """Equation 4.7 from `leaf` back along `path` (the (node, action) pairs the simulation
    took, root first): each node sees reward + its child's sample. Along the path, not the
    parent links, so that a node shared by several paths (a graph search) is backed up into
    the one this simulation came by."""
    node, sample = leaf, float(value)
    node.N += 1
    node.W += sample
    for parent, action in reversed(path):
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
    """Every decision node below `node` once (a graph search shares some), a parent before
    its children in a tree."""
    stack, seen = [node], {id(node)}
    while stack:
        current = stack.pop()
        yield current
        for outcomes in current.children.values():
            for child in outcomes.values():
                if id(child) not in seen:
                    seen.add(id(child))
                    stack.append(child)

