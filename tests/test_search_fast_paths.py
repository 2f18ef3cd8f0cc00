"""The search's per-simulation arithmetic in plain Python (the Gumbel root's selection, EXPIRE's
redundancy) decides as the numpy formulas it replaced: those formulas are written out here."""
from __future__ import annotations

import numpy as np

from tat.actor.gumbel import GumbelRoot
from tat.actor.redundancy import confidence, redundancy, similarity

EPS = 1e-12


def reference_scores(root: GumbelRoot, n: np.ndarray, w: np.ndarray) -> np.ndarray:
    """logit + sigma(normalised completed q), as numpy arrays (the paper's formulas)."""
    valid = root.valid
    visited = valid & (n > 0)
    q = np.where(visited, w / np.maximum(n, 1), 0.0)
    prior = np.exp(root.logits - root.logits[valid].max()) * valid
    prior /= prior.sum()
    total = n[visited].sum()
    if visited.any():
        weighted = float((prior[visited] * q[visited]).sum() / max(prior[visited].sum(), EPS))
        v_mix = (root.value + total * weighted) / (1.0 + total)
    else:
        v_mix = root.value
    q = np.where(visited, q, v_mix)
    lo, hi = q[valid].min(), q[valid].max()
    q01 = (q - lo) / (hi - lo) if hi - lo > EPS * max(1.0, abs(hi)) else np.zeros_like(q)
    sigma = (root.config.c_visit + float(np.max(n))) * root.config.c_scale * q01
    return np.where(valid, root.logits + sigma, -np.inf)


def reference_select(root: GumbelRoot, n: np.ndarray, w: np.ndarray) -> int:
    visits = (n - root.base)[root.considered]
    target = root.schedule[min(int(visits.sum()), len(root.schedule) - 1)]
    due = visits == target
    if not due.any():
        due = visits == visits.min()
    score = (root.gumbel + reference_scores(root, n, w))[root.considered]
    return int(root.considered[np.flatnonzero(due)[np.argmax(score[due])]])


def test_the_gumbel_root_selects_and_scores_as_the_numpy_formulas() -> None:
    rng = np.random.default_rng(0)
    for trial in range(400):
        valid = rng.random(10) < 0.7
        valid[rng.integers(10)] = True
        prior = np.full(10, 0.1) if trial % 3 == 0 else rng.dirichlet(np.ones(10))  # ties, and none
        base = np.where(valid, rng.integers(0, 4, 10), 0).astype(float) if trial % 2 else np.zeros(10)
        root = GumbelRoot(prior, valid, 13.0, 32, base, np.random.default_rng(trial))
        n, w = base.copy(), base * 13.0
        for _ in range(32):
            action = root.select(n, w)
            assert action == reference_select(root, n, w)
            n[action] += 1
            w[action] += 13.0 if trial % 4 == 0 else rng.normal(13.0, 3.0)  # equal returns: ties
        assert np.allclose(root._scores(n, w), reference_scores(root, n, w), rtol=1e-12, atol=1e-12)
        visits = (n - root.base)[root.considered]
        top = visits == visits.max()
        score = (root.gumbel + reference_scores(root, n, w))[root.considered]
        assert root.action(n, w) == int(root.considered[np.flatnonzero(top)[np.argmax(score[top])]])


def test_redundancy_of_counts_is_the_numpy_formula_bit_for_bit() -> None:
    rng = np.random.default_rng(1)
    for _ in range(500):
        size = int(rng.integers(1, 6))
        p, q = rng.integers(0, 60, size).tolist(), rng.integers(0, 60, size).tolist()
        a, b = np.asarray(p, np.float64), np.asarray(q, np.float64)
        norm = np.linalg.norm(a) * np.linalg.norm(b)
        sim = float(a @ b / norm) if norm > 0 else 0.0
        conf = float(min(a.min(), b.min()))
        assert similarity(p, q) == sim and confidence(p, q) == conf
        assert redundancy(p, q) == sim + (float(sim > 0.9) - sim) * conf / (1.0 + abs(conf))
