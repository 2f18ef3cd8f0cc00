"""EXPIRE's redundancy check (§7.2.2): equivalence classes of chance-node outcome domains.

The domain of a chance node is the set of (state, reward) keys of its decision children. The
`RedundancyIndex` maps each domain present in the tree to its *prime* (the first chance node
found with it) and its non-prime members, and is kept current as chance nodes gain children:
a node leaving a class it was prime of hands the role to a random remaining member.

A non-prime chance node c with prime p is scored by equation 7.4 on the visit counts of
their outcomes (7.2 cosine similarity, 7.3 confidence = the smallest count). Redundancy then
propagates upwards: a decision node's R is the min over its valid chance nodes (an unvisited
one has R = 0), a chance node's propagated R the visit-weighted mean over its decision
children. A chance node's R is the larger of its own (7.4) and its propagated value: it is
redundant if it duplicates a prime or if everything below it does.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tat.actor.tree import DecisionNode, Key, subtree

ChanceRef = tuple[DecisionNode, int]
Domain = frozenset[Key]

SIMILAR = 0.9
"""Cosine similarity above which two outcome distributions are claimed equal (eq. 7.4)."""


# === Equations 7.2-7.4 ==============================================================


def similarity(p: Sequence[float], q: Sequence[float]) -> float:
    """Equation 7.2: cosine similarity of two outcome-count vectors over the same domain."""
    norm = math.sqrt(sum(a * a for a in p)) * math.sqrt(sum(b * b for b in q))
    return float(sum(a * b for a, b in zip(p, q)) / norm) if norm > 0 else 0.0


def confidence(p: Sequence[float], q: Sequence[float]) -> float:
    """Equation 7.3: the smallest outcome count of either node - the scarcest evidence."""
    return float(min(min(p), min(q)))


def redundancy(p: Sequence[float], q: Sequence[float]) -> float:
    """Equation 7.4 for a non-prime: similarity pulled towards [sim > 0.9] by confidence.
    In plain Python: a domain has a few outcomes, and this runs for many chance nodes after
    every simulation (numpy's calls cost more than its arithmetic at that size)."""
    sim = similarity(p, q)
    conf = confidence(p, q)
    return sim + (float(sim > SIMILAR) - sim) * conf / (1.0 + abs(conf))


# === The domain hashmap =============================================================


@dataclass
class DomainClass:
    """The chance nodes sharing one outcome domain."""

    prime: ChanceRef
    others: dict[ChanceRef, None] = field(default_factory=dict)
    """Non-prime members (a dict as an insertion-ordered set, for reproducible draws)."""

    def members(self) -> list[ChanceRef]:
        return [self.prime, *self.others]


def outcome_counts(ref: ChanceRef, keys: list[Key]) -> list[int]:
    """How often each outcome was sampled: the visit count of the decision child."""
    outcomes = ref[0].children[ref[1]]
    return [outcomes[k].N for k in keys]


class RedundancyIndex:
    """The hashmap of §7.2.2 plus the bookkeeping that keeps every R in the tree current."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.classes: dict[Domain, DomainClass] = {}
        self.domain_of: dict[ChanceRef, Domain] = {}

    # --- membership -----------------------------------------------------------------

    def is_prime(self, ref: ChanceRef) -> bool:
        domain = self.domain_of.get(ref)
        return domain is None or self.classes[domain].prime == ref

    def move(self, ref: ChanceRef) -> set[ChanceRef]:
        """`ref` gained a child: re-file it under its new domain. Returns the chance nodes
        whose own R may have changed (a new prime changes every member's comparison)."""
        touched = {ref}
        old = self.domain_of.pop(ref, None)
        if old is not None:
            touched |= self._leave(old, ref)
        new = frozenset(ref[0].children[ref[1]])
        self.domain_of[ref] = new
        cls = self.classes.get(new)
        if cls is None:
            self.classes[new] = DomainClass(prime=ref)
        else:
            cls.others[ref] = None
        return touched

    def _leave(self, domain: Domain, ref: ChanceRef) -> set[ChanceRef]:
        cls = self.classes[domain]
        if cls.prime != ref:
            del cls.others[ref]
            return set()
        if not cls.others:
            del self.classes[domain]
            return set()
        candidates = list(cls.others)
        cls.prime = candidates[self.rng.integers(len(candidates))]
        del cls.others[cls.prime]
        return set(cls.members())

    def prune(self, root: DecisionNode) -> None:
        """Forget chance nodes outside `root`'s subtree (after tree reuse), then refresh all."""
        alive = {id(node) for node in subtree(root)}
        dead = [r for r in self.domain_of if id(r[0]) not in alive]
        # Non-primes first, so that a dead prime's successor is drawn among the living.
        for ref in sorted(dead, key=self.is_prime):
            self._leave(self.domain_of.pop(ref), ref)
        self.refresh_subtree(root)

    # --- redundancy values ------------------------------------------------------------

    def own(self, ref: ChanceRef) -> float:
        """R of equation 7.4: 0 for a prime (or an unvisited node), else vs the prime."""
        domain = self.domain_of.get(ref)
        if domain is None:
            return 0.0
        prime = self.classes[domain].prime
        if prime == ref:
            return 0.0
        keys = list(domain)
        return redundancy(outcome_counts(prime, keys), outcome_counts(ref, keys))

    def after_simulation(self, path: list[ChanceRef], touched: set[ChanceRef]) -> None:
        """Bring every R up to date after one backup along `path` (root first).

        The counts changed along the path, so its chance nodes, the classes they are prime
        of, and `touched` (returned by `move`) need their own R recomputed; then the changes
        propagate up - off-path nodes until nothing changes, the path to the root in full
        (its visit weights changed).
        """
        dirty = set(touched) | set(path)
        for ref in path:
            domain = self.domain_of.get(ref)
            if domain is not None and self.classes[domain].prime == ref:
                dirty |= set(self.classes[domain].others)
        for node, action in dirty:
            node.own_R[action] = self.own((node, action))
        on_path = set(path)
        for node, action in dirty - on_path:
            _propagate(node, action)
        for node, action in reversed(path):
            _refresh_chance(node, action)
            node.R = _decision_redundancy(node)

    def refresh_subtree(self, root: DecisionNode) -> None:
        """Recompute every own and propagated R below `root`, children before parents."""
        for node in reversed(list(subtree(root))):
            for action in node.children:
                node.own_R[action] = self.own((node, action))
                _refresh_chance(node, action)
            node.R = _decision_redundancy(node)


def _refresh_chance(node: DecisionNode, action: int) -> None:
    """child_R = max(own R, visit-weighted mean R of the decision children)."""
    visits, weighted = 0, 0.0
    for child in node.children.get(action, {}).values():
        visits += child.N
        weighted += child.R * child.N
    node.child_R[action] = max(float(node.own_R[action]), weighted / visits if visits > 0 else 0.0)


def _decision_redundancy(node: DecisionNode) -> float:
    """A decision node is as redundant as its least redundant valid chance node."""
    if node.terminal:
        return 0.0
    r = node.child_R.tolist()
    return min(r[a] for a in node.actions)


def _propagate(node: DecisionNode, action: int) -> None:
    """Recompute chance node (node, action) and walk up while decision R values change."""
    while True:
        _refresh_chance(node, action)
        new = _decision_redundancy(node)
        if new == node.R or node.parent is None:
            node.R = new
            return
        node.R = new
        node, action = node.parent, node.action
