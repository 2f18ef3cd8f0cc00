"""One game's expecti-max search (§4.2, §4.3, Algorithm 4.2), one simulation at a time.

A simulation is split at the network call so that many games can share one batch:

    request = search.next_request()     # restore, select, step the env, expand a leaf
    prior, value = evaluate(request)    # by whoever batches the requests
    search.incorporate(prior, value)    # backup (eq. 4.7), redundancy upkeep (EXPIRE)

`next_request` returns None once T(root) >= M; then `policy()`, `choose()` and
`play(action)` make the move, reusing the subtree of the reached state when it is known.
Simulations that end on a terminal state need no evaluation and finish inside
`next_request`; every simulation raises T(root) by one, so a move takes at most M of them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import SearchConfig
from .env import Environment, Outcome
from .evaluator import Request
from .redundancy import ChanceRef, RedundancyIndex
from .tree import (DecisionNode, add_dirichlet_noise, backup, choose_action, uct_scores,
                   visit_policy)


def select(node: DecisionNode, config: SearchConfig, check: bool) -> tuple[int, bool]:
    """The chance node to descend into (eq. 4.8, or 7.1 while `check`) and whether the
    redundancy check still applies below it: not after a redundant node won anyway (§7.2.2)."""
    scores = uct_scores(node, config.exploration, node.child_R if check else None)
    action = int(np.argmax(scores))
    return action, bool(check and node.child_R[action] < config.redundant_threshold)


@dataclass
class _Pending:
    """A simulation waiting for the value of its leaf."""

    leaf: DecisionNode
    path: list[ChanceRef] = field(default_factory=list)
    """The chance nodes selected on the way, root first."""
    touched: set[ChanceRef] = field(default_factory=set)
    """Chance nodes whose domain class changed (EXPIRE)."""


class Search:
    """The tree of one game over its environment; the environment must not be used meanwhile."""

    def __init__(self, env: Environment, config: SearchConfig, rng: np.random.Generator) -> None:
        self.env = env
        self.config = config
        self.rng = rng
        self.root: DecisionNode | None = None
        self.root_outcome: Outcome | None = None
        self.index: RedundancyIndex | None = None
        self.simulations = 0
        self.evaluations = 0
        self._pending: _Pending | None = None
        self._at_root = False  # the env is at the saved root state: restore can be skipped

    # --- the move's search ----------------------------------------------------------

    def start(self, outcome: Outcome) -> None:
        """A fresh tree rooted at `outcome`, the environment's current (non-terminal) state."""
        if outcome.terminal:
            raise ValueError("cannot search from a terminal state")
        self.root = DecisionNode((outcome.key, 0.0), outcome.valid, False)  # (s_t, 0), line 9
        self.root_outcome = outcome
        self.index = RedundancyIndex(self.rng) if self.config.redundancy else None
        self.env.save()
        self._at_root = True

    @property
    def done(self) -> bool:
        """The move's budget is spent: T(root) >= M."""
        return self.root.evaluated and self.root.N >= self.config.nodes_per_move

    def next_request(self) -> Request | None:
        """Run simulations until one needs the network; None when the budget is spent."""
        if self._pending is not None:
            raise RuntimeError("incorporate() the pending evaluation first")
        if not self.root.evaluated:
            self._pending = _Pending(self.root)
            return Request(self.root_outcome.features(), self.root.valid)
        while self.root.N < self.config.nodes_per_move:
            request = self._simulate()
            if request is not None:
                return request
        return None

    def incorporate(self, prior: np.ndarray, value: float) -> None:
        """The evaluation of the pending leaf: its prior, and its value (seconds) backed up."""
        pending, self._pending = self._pending, None
        if pending is None:
            raise RuntimeError("no evaluation is pending")
        pending.leaf.set_prior(prior)
        pending.leaf.evaluated = True
        self.evaluations += 1
        if pending.leaf is self.root:
            add_dirichlet_noise(self.root, self.config.dirichlet_epsilon,
                                self.config.dirichlet_alpha, self.rng)
        self._finish(pending, float(value))

    def _simulate(self) -> Request | None:
        """Restore, descend by UCT to a new or terminal node; return its request if new."""
        if not self._at_root:
            self.env.restore()
        self._at_root = False
        self.simulations += 1
        pending = _Pending(self.root)
        node, check = self.root, self.index is not None
        while True:
            action, check = select(node, self.config, check)
            pending.path.append((node, action))
            outcome = self.env.step(action)
            key = (outcome.key, float(outcome.reward))
            child = node.child(action, key)
            if child is None:
                child = node.add_child(action, key, outcome.valid, outcome.terminal)
                if self.index is not None:
                    pending.touched |= self.index.move((node, action))
                pending.leaf = child
                if child.terminal:
                    self._finish(pending, 0.0)
                    return None
                self._pending = pending
                return Request(outcome.features(), child.valid)
            if child.terminal:  # known end: no new node, but the visit counts (budget)
                pending.leaf = child
                self._finish(pending, 0.0)
                return None
            node = child

    def _finish(self, pending: _Pending, value: float) -> None:
        backup(pending.leaf, value)
        if self.index is not None:
            self.index.after_simulation(pending.path, pending.touched)

    # --- the move -------------------------------------------------------------------

    def policy(self) -> np.ndarray:
        """p_t: the root's chance-node visit counts, normalised."""
        return visit_policy(self.root)

    def choose(self) -> int:
        """a_t: argmax p_t, or a sample at the configured temperature."""
        return choose_action(self.root, self.config.temperature, self.rng)

    def play(self, action: int) -> Outcome:
        """Execute `action` from the root state and re-root the tree at the outcome."""
        if self._pending is not None:
            raise RuntimeError("incorporate() the pending evaluation first")
        if not self._at_root:
            self.env.restore()
        self._at_root = False
        outcome = self.env.step(action)
        if outcome.terminal:
            return outcome
        child = self.root.child(action, (outcome.key, float(outcome.reward)))
        if self.config.reuse_tree and child is not None and child.evaluated:
            self._reroot(child, outcome)
        else:
            self.start(outcome)
        return outcome

    def _reroot(self, child: DecisionNode, outcome: Outcome) -> None:
        """The reached state is in the tree: keep its subtree, only M - T(child) to add."""
        child.parent, child.action = None, -1
        self.root, self.root_outcome = child, outcome
        add_dirichlet_noise(child, self.config.dirichlet_epsilon, self.config.dirichlet_alpha, self.rng)
        if self.index is not None:
            self.index.prune(child)
        self.env.save()
        self._at_root = True
