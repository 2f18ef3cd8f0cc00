"""One game's expecti-max search (§4.2, §4.3, Algorithm 4.2) as a resumable state machine.

The search never waits on anything itself. `need()` says what it waits for, the driver
answers, and the search moves on:

    need = search.need()
    Call      an environment call (env.Call: "save/restore, then action a", or just "a");
              answer with search.feed(outcome of the call's last input)
    Request   a leaf for the network; answer with search.incorporate(prior, value)
    None      T(root) >= M: the move's budget is spent; policy(), choose(), play(action)

A simulation is: select at the root (no environment needed for that), one call "restore +
a0" - both inputs in one write - then one call "a" per level while the descent stays inside
the tree, then either a new leaf (a Request; its backup happens in `incorporate`) or a
terminal (backed up at once). Because every call and every leaf is handed out, a driver can
hold them for many games: write the pending calls of all K games, then read all replies
(selfplay.BatchedSearch), and evaluate the leaves of all K games in one network call.
`next_request()` runs the same machine sequentially on `self.env`, for one game.

The first call after a new root is "save + a0" instead of "restore + a0": saving is
deferred until the search leaves the root, so that it travels in the same write.
Every simulation raises T(root) by one, so a move takes at most M of them.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from tat.actor.config import SearchConfig
from tat.actor.gumbel import GumbelConfig, GumbelRoot
from tat.actor.leaf import Request
from tat.actor.redundancy import ChanceRef, RedundancyIndex
from tat.actor.simulator import ACTION_CALLS, RESTORE, ROLLOUT_CALLS, SAVE, Call, Environment, Outcome, run_call
from tat.actor.tree import (
    DecisionNode,
    Key,
    add_dirichlet_noise,
    backup,
    choose_action,
    forced_action,
    pruned_policy,
    uct_action,
    visit_policy,
)
from tat.sim.protocol import seed_input

Need = Call | Request | None
"""What a search or a game waits for: an environment call, an evaluation, or nothing."""

_FIRST_CALLS = {prelude: tuple(bytes((prelude, a)) for a in range(len(ACTION_CALLS)))
                for prelude in (SAVE, RESTORE)}
"""Prebuilt "save + a" and "restore + a" calls: one per simulation, so no concatenation."""


class Machine(Protocol):
    """Anything advanced by need()/feed(): a Search, a Game."""

    def need(self) -> Need: ...

    def feed(self, outcome: Outcome) -> None: ...


def drive(machine: Machine, env: Environment) -> Request | None:
    """Answer `machine`'s environment calls on `env` one by one until it needs the network
    (or nothing more): the sequential driver of one game."""
    need = machine.need()
    while isinstance(need, bytes):
        machine.feed(run_call(env, need))
        need = machine.need()
    return need


def select(node: DecisionNode, config: SearchConfig, check: bool) -> tuple[int, bool]:
    """The chance node to descend into (eq. 4.8, or 7.1 while `check`) and whether the
    redundancy check still applies below it: not after a redundant node won anyway (§7.2.2)."""
    action = uct_action(node, config.exploration, node.child_R if check else None)
    return action, still_checked(node, action, config, check)


def still_checked(node: DecisionNode, action: int, config: SearchConfig, check: bool) -> bool:
    """Whether the redundancy check applies below `action` of `node`: not after a redundant
    chance node was chosen anyway (§7.2.2)."""
    return bool(check and node.child_R[action] < config.redundant_threshold)


@dataclass
class _Simulation:
    """One descent from the root, suspended while it waits for the env or the network."""

    leaf: DecisionNode
    """The node reached so far; the new or terminal node once the descent ends."""
    check: bool = False
    """EXPIRE: the redundancy check still applies at the next selection."""
    path: list[ChanceRef] = field(default_factory=list)
    """The chance nodes selected on the way, root first."""
    touched: set[ChanceRef] = field(default_factory=set)
    """Chance nodes whose domain class changed (EXPIRE)."""
    leaf_outcome: Outcome | None = None
    """The new leaf's state while its rollout is pending (rollout_weight > 0)."""
    rollout_return: float = 0.0
    """z: the return of the rollout from the new leaf, seconds."""


class Search:
    """The tree of one game; its environment calls go through whoever answers `need()`."""

    def __init__(self, env: Environment, config: SearchConfig, rng: np.random.Generator) -> None:
        self.env = env
        """Used only by the sequential `next_request()` and `play()`."""
        self.config = config
        self.rng = rng
        self.root: DecisionNode
        self.root_outcome: Outcome
        """The tree's root and its state: set by `start()`, which comes before any other call."""
        self.index: RedundancyIndex | None = None
        self.table: dict[tuple[int, Key], DecisionNode] | None = {} if config.graph else None
        """Graph search: the decision node of each (depth below the root, (state, reward)) in
        the kept graph; a path that reaches one again shares it instead of growing a copy."""
        self.gumbel: GumbelRoot | None = None
        """The move's Gumbel root selection (config.root_selection == "gumbel"), made once the root is evaluated."""
        self.budget = config.nodes_per_move
        """T(root) at which this move's search stops: M, or fast_nodes on a fast move."""
        self.full = True
        """This move is a full search (a training position), not a fast one (playout-cap randomisation)."""
        self.simulations = 0
        self.evaluations = 0
        """States handed to the network and incorporated: each new leaf and each fresh root
        (a kept subtree's root is evaluated already); a terminal leaf costs none."""
        self.transpositions = 0
        """Graph search: descents that reached a node of the table by another path and linked
        it instead of growing a copy (always 0 for the tree)."""
        self._sim: _Simulation | None = None
        self._call: Call | None = None        # the environment call the descent waits for
        self._request: Request | None = None  # the leaf the simulation waits for
        self._fresh = False  # the env is at a new root that is not saved yet

    # --- the move's search ----------------------------------------------------------

    def start(self, outcome: Outcome) -> None:
        """A fresh tree rooted at `outcome`, the environment's current (non-terminal) state."""
        if outcome.terminal:
            raise ValueError("cannot search from a terminal state")
        self.root = DecisionNode((outcome.key, 0.0), outcome.valid, False)  # (s_t, 0), line 9
        self.root_outcome = outcome
        self.gumbel = None
        if self.table is not None:
            self.table = {}
        self.index = RedundancyIndex(self.rng) if self.config.redundancy else None
        self._fresh = True
        self._draw_budget()

    def _draw_budget(self) -> None:
        """Full or fast, for the move about to be searched (no draw, no random number, when
        playout caps are off: the thesis's search stays bit for bit the same)."""
        c = self.config
        self.full = not (c.fast_fraction > 0 and self.rng.random() < c.fast_fraction)
        self.budget = c.nodes_per_move if self.full else min(c.fast_nodes, c.nodes_per_move)

    @property
    def done(self) -> bool:
        """The move's budget is spent: T(root) >= M (or the fast move's budget)."""
        return self.root.evaluated and self.root.N >= self.budget

    def need(self) -> Need:
        """What the search waits for; asking again before answering returns the same."""
        if self._call is not None:
            return self._call
        if self._request is not None:
            return self._request
        if not self.root.evaluated:
            self._sim = _Simulation(self.root)
            self._request = Request(self.root_outcome, self.root.valid)
            return self._request
        if self.root.N >= self.budget:
            return None
        return self._begin_simulation()

    def feed(self, outcome: Outcome) -> None:
        """The outcome of the pending call: descend one level, end at a leaf, or (a rollout's
        reply) ask for the new leaf's evaluation."""
        if self._call is None:
            raise RuntimeError("no environment call is pending")
        self._call = None
        sim = self._sim
        assert sim is not None  # a call is pending only inside a simulation
        if sim.leaf_outcome is not None:
            sim.rollout_return = float(outcome.reward)
            self._request = Request(sim.leaf_outcome, sim.leaf.valid)
            sim.leaf_outcome = None
            return
        self._descend(outcome)

    def incorporate(self, prior: np.ndarray, value: float) -> None:
        """The evaluation of the pending leaf: its prior, and its value (seconds) backed up."""
        if self._request is None:
            raise RuntimeError("no evaluation is pending")
        sim, self._request = self._sim, None
        assert sim is not None  # an evaluation is pending only inside a simulation
        sim.leaf.set_prior(prior)
        sim.leaf.evaluated = True
        self.evaluations += 1
        root = sim.leaf is self.root
        if root and self.config.root_selection != "gumbel" and self.full:  # a fast move explores nothing
            add_dirichlet_noise(self.root, self.config.dirichlet_epsilon, self.config.dirichlet_alpha, self.rng)
        elif not root:  # the root has no rollout: its value is never backed up into a choice
            lam = self.config.rollout_weight
            value = (1.0 - lam) * float(value) + lam * sim.rollout_return if lam else value
        self._finish(sim, float(value))
        if root and self.config.root_selection == "gumbel":
            self._begin_gumbel(float(value))  # after the root's own backup: M - T(root) simulations are left

    def next_request(self) -> Request | None:
        """Run simulations on `self.env` until one needs the network; None when the budget is spent."""
        if self._request is not None:
            raise RuntimeError("incorporate() the pending evaluation first")
        return drive(self, self.env)

    def _begin_simulation(self) -> Call:
        """Select at the root; the call restores (or saves) the root and takes that action."""
        self.simulations += 1
        sim = _Simulation(self.root, check=self.index is not None)
        if self.gumbel is not None:  # below the root, the thesis's selection (and check) as ever
            action = self.gumbel.select(self.root.child_N, self.root.child_W)
            sim.check = still_checked(self.root, action, self.config, sim.check)
        elif self.full and self.config.forced_playouts and (
                forced := forced_action(self.root, self.config.forced_playouts, self._redundant_at_root())) is not None:
            action = forced
            sim.check = still_checked(self.root, action, self.config, sim.check)
        else:
            action, sim.check = select(self.root, self.config, sim.check)
        sim.path.append((self.root, action))
        self._sim = sim
        self._call = _FIRST_CALLS[SAVE if self._fresh else RESTORE][action]
        self._fresh = False
        return self._call

    def _descend(self, outcome: Outcome) -> None:
        """Follow the sampled outcome: into a known child (next call), or end at a leaf."""
        sim = self._sim
        assert sim is not None  # called by feed(), inside a simulation
        node, action = sim.path[-1]
        key = (outcome.key, float(outcome.reward))
        child = node.child(action, key)
        if child is None and self.table is not None:
            child = self.table.get((len(sim.path), key))
            if child is not None:  # a transposition: reached before by another path
                node.link_child(action, child)
                self.transpositions += 1
        if child is None:
            child = node.add_child(action, key, outcome.valid, outcome.terminal)
            if self.table is not None:
                child.parent = None  # a graph node has several parents: a link to one would keep dropped trees alive
                self.table[(len(sim.path), key)] = child
            if self.index is not None:
                sim.touched |= self.index.move((node, action))
            sim.leaf = child
            if child.terminal:
                self._finish(sim, 0.0)
            elif self.config.rollout_weight > 0:  # z first, in the leaf's own state
                sim.leaf_outcome = outcome
                self._call = ROLLOUT_CALLS[self.config.rollout_policy]
            else:
                self._request = Request(outcome, child.valid)
            return
        sim.leaf = child
        if child.terminal:  # known end: no new node, but the visit counts (budget)
            self._finish(sim, 0.0)
            return
        action, sim.check = select(child, self.config, sim.check)
        sim.path.append((child, action))
        self._call = ACTION_CALLS[action]

    def _finish(self, sim: _Simulation, value: float) -> None:
        self._sim = None
        backup(sim.path, sim.leaf, value)
        if self.index is not None:
            self.index.after_simulation(sim.path, sim.touched)

    # --- the move -------------------------------------------------------------------

    def policy(self) -> np.ndarray:
        """p_t: the root's chance-node visit counts, normalised (Gumbel: the completed-q policy;
        forced playouts: the counts without the forced visits UCT would not have given)."""
        if self.gumbel is not None:
            return self.gumbel.policy(self.root.child_N, self.root.child_W)
        if self.full and self.config.forced_playouts:
            return pruned_policy(self.root, self.config.forced_playouts, self.config.exploration,
                                 self.root.child_R if self.index is not None else None)
        return visit_policy(self.root)

    def _redundant_at_root(self) -> np.ndarray | None:
        """EXPIRE: the root actions the redundancy check counts as redundant (never forced)."""
        if self.index is None:
            return None
        return self.root.child_R >= self.config.redundant_threshold

    def root_value(self) -> float:
        """The search's value of the root state (seconds): the mean of its backed-up returns
        (Gumbel: the improved policy's expected completed q, since sequential halving spends
        most visits on actions it then drops; forced playouts: the pruned policy's expected
        chance value, for the same reason)."""
        if self.gumbel is not None:
            q = self.gumbel.completed_q(self.root.child_N, self.root.child_W)
            return float(np.dot(self.policy(), np.where(self.root.valid, q, 0.0)))
        if self.full and self.config.forced_playouts:  # the forced visits' returns are not the policy's
            root = self.root
            q = np.divide(root.child_W, root.child_N, out=np.zeros_like(root.child_W), where=root.child_N > 0)
            return float(np.dot(self.policy(), q))
        return self.root.value

    def choose(self) -> int:
        """a_t: argmax p_t, or a sample at the configured temperature (Gumbel: its survivor)."""
        if self.gumbel is not None:
            return self.gumbel.action(self.root.child_N, self.root.child_W)
        return choose_action(self.root, self.config.temperature, self.rng)

    def _begin_gumbel(self, value: float) -> None:
        """The move's Gumbel selection over the evaluated root: its prior and value, the
        simulations left of M, and its visits so far (a kept root's do not count as this move's)."""
        root = self.root
        self.gumbel = GumbelRoot(root.prior, root.valid, value, max(self.budget - root.N, 1),
                                 root.child_N, self.rng, GumbelConfig(considered=self.config.gumbel_considered,
                                                             spread_floor=self.config.gumbel_q_floor))

    def play_call(self, action: int, seed: int | None = None) -> Call:
        """The call that plays `action` from the root state, right after the seed `seed`
        when one is given; answer it with `played`."""
        if self._call is not None or self._request is not None:
            raise RuntimeError("finish the pending simulation first")
        call = ACTION_CALLS[action] if self._fresh else _FIRST_CALLS[RESTORE][action]
        if seed is not None:
            call = call[:-1] + seed_input(seed) + call[-1:]
        self._fresh = False
        return call

    def played(self, action: int, outcome: Outcome) -> None:
        """Re-root the tree at the outcome of the move, keeping its subtree when known."""
        if outcome.terminal:
            return
        child = self.root.child(action, (outcome.key, float(outcome.reward)))
        if self.config.reuse_tree and child is not None and child.evaluated:
            self._reroot(child, outcome)
        else:
            self.start(outcome)

    def play(self, action: int) -> Outcome:
        """Execute `action` from the root state on `self.env` and re-root the tree."""
        outcome = run_call(self.env, self.play_call(action))
        self.played(action, outcome)
        return outcome

    def _reroot(self, child: DecisionNode, outcome: Outcome) -> None:
        """The reached state is in the tree: keep its subtree, only M - T(child) to add."""
        child.parent, child.action = None, -1
        self.root, self.root_outcome = child, outcome
        self._draw_budget()
        if self.config.root_selection == "gumbel":
            self._begin_gumbel(child.value)
        elif self.full:
            add_dirichlet_noise(child, self.config.dirichlet_epsilon, self.config.dirichlet_alpha, self.rng)
        if self.index is not None:
            self.index.prune(child)
        if self.table is not None:  # one level up: what was at depth d + 1 is at d now
            self.table = {}
            self._index_depths(child)
        self._fresh = True

    def _index_depths(self, root: DecisionNode) -> None:
        """The graph's table for a kept subtree: every node under its (shortest) depth."""
        assert self.table is not None
        level, depth = [root], 0
        while level:
            following: list[DecisionNode] = []
            for node in level:
                if (depth, node.key) not in self.table:
                    self.table[(depth, node.key)] = node
                    following.extend(c for outcomes in node.children.values() for c in outcomes.values())
            level, depth = following, depth + 1
