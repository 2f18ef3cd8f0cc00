"""Gumbel root selection with sequential halving (Danihelka et al., "Policy improvement by
planning with Gumbel", ICLR 2022), for the expecti-max search's root decision node.

The thesis's search (Algorithm 4.2) explores the root by UCT plus Dirichlet noise and trains
on the visit counts. With few simulations both are poor: the counts of 16 simulations say
little, and UCT need not improve on the prior. Here instead, at each move:

1. sample g(a) ~ Gumbel(0, 1) per valid action and consider the m actions with the highest
   g(a) + logit(a) (m = `considered`; the Gumbel-max trick: a sample of the prior without
   replacement);
2. spend the move's simulations by sequential halving over them: ceil(log2 m) phases, every
   action still in gets the same visits in a phase, then the better half by
   g + logit + sigma(q) goes on. `visit_schedule` says, simulation by simulation, how many
   visits of this move the next action to visit must already have;
3. play the survivor with the highest g + logit + sigma(q), and train the policy on
   softmax(logit + sigma(completed q)): unvisited actions get the value v_mix (the network's
   root value, blended with the visited actions' prior-weighted q), so the target is an
   improvement of the prior even where nothing was searched.

sigma(q) = (c_visit + max_b N(b)) * c_scale * q, with q the root's chance values min-max
normalised to [0, 1] (returns here are seconds survived, not in [-1, 1]). Visits count from
the start of the move (`base`), so a root kept from the previous move (tree reuse) keeps its
statistics but not its schedule. The root's Dirichlet noise is not used with this selection,
and with EXPIRE the redundancy check (eq. 7.1) applies below the root only: the considered
actions are the Gumbel sample's, redundant or not.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_EPS = 1e-12


@dataclass(frozen=True)
class GumbelConfig:
    considered: int = 16
    """m: actions considered at the root (at most the valid ones)."""
    c_visit: float = 50.0
    c_scale: float = 0.1


def visit_schedule(m: int, n: int) -> list[int]:
    """For simulations 0..n-1 of a move, the visits (this move) that the action visited next
    has before it: sequential halving over m actions in ceil(log2 m) phases, every remaining
    action visited in turn; at least one visit per action per phase."""
    if m <= 1:
        return list(range(n))
    phases = math.ceil(math.log2(m))
    visits = [0] * m
    remaining = m
    out: list[int] = []
    while len(out) < n:
        per_action = max(1, n // (phases * remaining))
        for _ in range(per_action):
            for i in range(remaining):
                out.append(visits[i])
                visits[i] += 1
        remaining = max(2, remaining // 2)
    return out[:n]


class GumbelRoot:
    """One move's root selection; the tree's arrays are passed in at each step."""

    def __init__(self, prior: np.ndarray, valid: np.ndarray, value: float, budget: int, base: np.ndarray,
                 rng: np.random.Generator, config: GumbelConfig = GumbelConfig()) -> None:
        self.valid = np.asarray(valid, dtype=bool)
        self.logits = np.where(self.valid, np.log(np.maximum(np.asarray(prior, dtype=np.float64), _EPS)), -np.inf)
        self.value = float(value)
        """v-hat: the root's value estimate (seconds), for the unvisited actions' completed q."""
        self.base = np.asarray(base, dtype=np.float64).copy()
        self.config = config
        self.gumbel = np.where(self.valid, rng.gumbel(size=self.valid.shape), -np.inf)
        m = min(config.considered, int(self.valid.sum()))
        order = np.argsort(-(self.gumbel + self.logits), kind="stable")
        self.considered = np.sort(order[:m])
        self.schedule = visit_schedule(m, max(budget, 1))

    def _move_visits(self, child_n: np.ndarray) -> np.ndarray:
        return np.asarray(child_n, dtype=np.float64) - self.base

    def sigma(self, q01: np.ndarray, child_n: np.ndarray) -> np.ndarray:
        return (self.config.c_visit + float(np.max(child_n))) * self.config.c_scale * q01

    def completed_q(self, child_n: np.ndarray, child_w: np.ndarray) -> np.ndarray:
        """Every valid action's q (seconds): its mean where visited, else v_mix."""
        n = np.asarray(child_n, dtype=np.float64)
        visited = self.valid & (n > 0)
        q = np.where(visited, np.asarray(child_w, dtype=np.float64) / np.maximum(n, 1), 0.0)
        prior = np.exp(self.logits - self.logits[self.valid].max()) * self.valid
        prior /= prior.sum()
        total = n[visited].sum()
        if visited.any():
            weighted = float((prior[visited] * q[visited]).sum() / max(prior[visited].sum(), _EPS))
            v_mix = (self.value + total * weighted) / (1.0 + total)
        else:
            v_mix = self.value
        return np.where(visited, q, v_mix)

    def _scores(self, child_n: np.ndarray, child_w: np.ndarray) -> np.ndarray:
        """logit + sigma(normalised completed q) per action (-inf where invalid)."""
        q = self.completed_q(child_n, child_w)
        lo, hi = q[self.valid].min(), q[self.valid].max()
        q01 = (q - lo) / (hi - lo) if hi - lo > _EPS * max(1.0, abs(hi)) else np.zeros_like(q)
        return np.where(self.valid, self.logits + self.sigma(q01, child_n), -np.inf)

    def select(self, child_n: np.ndarray, child_w: np.ndarray) -> int:
        """The root action of the next simulation."""
        visits = self._move_visits(child_n)[self.considered]
        k = int(visits.sum())
        target = self.schedule[min(k, len(self.schedule) - 1)]
        due = visits == target
        if not due.any():  # past the schedule (budget grown) or out of step: the least visited
            due = visits == visits.min()
        score = (self.gumbel + self._scores(child_n, child_w))[self.considered]
        return int(self.considered[np.flatnonzero(due)[np.argmax(score[due])]])

    def action(self, child_n: np.ndarray, child_w: np.ndarray) -> int:
        """The move: among the most visited considered actions (the last phase's survivors),
        the highest g + logit + sigma(q)."""
        visits = self._move_visits(child_n)[self.considered]
        top = visits == visits.max()
        score = (self.gumbel + self._scores(child_n, child_w))[self.considered]
        return int(self.considered[np.flatnonzero(top)[np.argmax(score[top])]])

    def policy(self, child_n: np.ndarray, child_w: np.ndarray) -> np.ndarray:
        """The training target: softmax(logit + sigma(completed q)) over the valid actions."""
        scores = self._scores(child_n, child_w)
        z = np.exp(scores - scores[self.valid].max()) * self.valid
        return z / z.sum()
