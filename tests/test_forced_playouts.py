"""Forced playouts and policy target pruning (KataGo; SearchConfig.forced_playouts): every
root action gets a floor of visits on a full move, and the policy target gives back the
forced visits that UCT would not have spent."""
from __future__ import annotations

import math

import numpy as np
import pytest

from support.mdps import GAMBLE, run_search
from support.toy import ModelEnvironment, UniformEvaluator
from tat.actor.config import ActorConfig, expi, expire
from tat.actor.tree import DecisionNode, forced_action, pruned_policy, visit_policy

K = 2.0
E = math.sqrt(2.0)


def node_with(valid, prior, n, w) -> DecisionNode:
    node = DecisionNode((b"s", 0.0), np.array(valid, bool), False)
    node.set_prior(np.array(prior, float))
    node.child_N[:] = n
    node.child_W[:] = w
    node.N = int(np.sum(n)) + 1
    node.W = float(np.sum(w)) + 1.0
    return node


def test_the_action_furthest_below_its_floor_is_forced() -> None:
    node = node_with([True, True, True], [0.6, 0.3, 0.1], [10, 0, 0], [100, 0, 0])
    assert forced_action(node, K) == 1  # floors sqrt(2 P 10): 3.46, 2.45, 1.41; deficits -, 2.45, 1.41
    node.child_N[:] = [10, 4, 2]
    assert forced_action(node, K) is None  # every action at or above its floor
    fresh = node_with([True, False, True], [0.5, 0.0, 0.5], [0, 0, 0], [0, 0, 0])
    assert forced_action(fresh, K) is None  # no visits yet: every floor is 0
    node.child_N[:] = [10, 0, 0]
    assert forced_action(node, K, np.array([False, True, False])) == 2  # a redundant action is never forced
    assert forced_action(node, K, np.array([False, True, True])) is None


def reference_pruned(node: DecisionNode, k: float, exploration: float, redundancy=None) -> np.ndarray:
    """The pruning as KataGo describes it, by bisection on the (decreasing) UCT score of
    equation 4.8 (7.1 with R) in the visits, written with arrays."""
    valid, n, prior = node.valid, node.child_N.astype(float), node.prior
    parent = node.W / node.N
    q = np.where(n > 0, node.child_W / np.maximum(n, 1), parent)
    lo, hi = q[valid].min(), q[valid].max()
    relative = (q - lo) / (hi - lo) if hi - lo > 1e-12 * max(1.0, abs(hi)) else np.zeros_like(q)
    scale = exploration * math.sqrt(node.N)
    best = int(np.argmax(np.where(valid, n, -1)))
    cost = np.zeros(n.size) if redundancy is None else redundancy

    def score(a: int, visits: float) -> float:
        return relative[a] + prior[a] * (scale / (visits + 1.0) - cost[a])

    ceiling, total = score(best, n[best]), n[valid].sum()
    out = np.where(valid, n, 0.0)
    for a in np.flatnonzero(valid):
        if a == best or n[a] == 0:
            continue
        low = max(0.0, n[a] - math.sqrt(k * prior[a] * total))
        if score(a, low) > ceiling:  # the score falls with the visits: find where it meets the ceiling
            top = n[a]
            if score(a, top) > ceiling:
                low = top
            else:
                for _ in range(200):
                    mid = (low + top) / 2
                    low, top = (mid, top) if score(a, mid) > ceiling else (low, mid)
                low = top
        out[a] = 0.0 if low < n[a] and low <= 1.0 else low
    return out / out.sum()


def test_pruning_matches_the_reference_on_random_nodes() -> None:
    rng = np.random.default_rng(1)
    for _ in range(2000):
        valid = rng.random(10) < 0.7
        valid[rng.integers(10)] = True
        n = np.where(valid, rng.integers(0, 30, 10), 0)
        w = n * rng.choice([0.5, 1.0, 3.0, rng.random() * 20], 10)
        node = node_with(valid, rng.random(10) + 0.01, n, w)
        exploration = float(rng.choice([0.5, E, 3.0]))
        cost = rng.choice([0.0, 0.3, 1.0], 10) if rng.random() < 0.5 else None
        got = pruned_policy(node, K, exploration, cost)
        assert got.sum() == pytest.approx(1.0)
        np.testing.assert_allclose(got, reference_pruned(node, K, exploration, cost), atol=1e-9)
        raw = np.where(valid, n, 0)
        if raw.sum():
            best = int(np.argmax(np.where(valid, n, -1)))
            kept = got / got[best] * raw[best]  # the pruned visits, in visits: the best keeps all of its own
            assert np.all(kept <= raw + 1e-6) and np.all(got[~valid] == 0)


def test_a_forced_action_that_did_not_earn_its_visits_drops_out_of_the_target() -> None:
    # Action 0 is best (value 5 per visit); action 2 is poor (value 0) with 3 forced visits.
    node = node_with([True, True, True], [0.5, 0.3, 0.2], [40, 12, 3], [200, 36, 0])
    target = pruned_policy(node, K, E)
    assert target[2] == 0.0 and target[0] > visit_policy(node)[0]
    np.testing.assert_allclose(target, reference_pruned(node, K, E))


@pytest.mark.parametrize("make", [expi, expire])
def test_a_full_search_gives_every_action_its_floor_and_trains_on_the_pruned_counts(make) -> None:
    changed = 0
    for seed in range(20):
        search = run_search(ModelEnvironment(GAMBLE, np.random.default_rng(seed)),
                            make(nodes_per_move=60, forced_playouts=K), UniformEvaluator(), seed=seed)
        root = search.root
        total = root.child_N[root.valid].sum()
        floors = np.sqrt(K * root.prior * total)
        forced = root.valid if search.index is None else root.valid & (root.child_R < search.config.redundant_threshold)
        assert np.all(root.child_N[forced] >= floors[forced] - 2.0)  # forced up to (almost) the floor
        policy = search.policy()
        best = int(np.argmax(np.where(root.valid, root.child_N, -1)))
        assert np.all(policy / policy[best] * root.child_N[best] <= root.child_N + 1e-9)  # visits only taken back
        changed += not np.allclose(policy, visit_policy(root))
        q = np.divide(root.child_W, root.child_N, out=np.zeros(root.child_W.size), where=root.child_N > 0)
        assert search.root_value() == pytest.approx(float(policy @ q))  # the pruned policy's value
    assert changed > 0  # pruning does change some targets


def test_without_forcing_the_floor_is_not_met() -> None:
    """The floor assertion above means something: the thesis's search leaves actions below it."""
    below = 0
    for seed in range(20):
        root = run_search(ModelEnvironment(GAMBLE, np.random.default_rng(seed)), expi(nodes_per_move=60),
                          UniformEvaluator(), seed=seed).root
        floors = np.sqrt(K * root.prior * root.child_N[root.valid].sum())
        below += bool(np.any(root.child_N[root.valid] < floors[root.valid] - 2.0))
    assert below > 0


def test_fast_moves_are_not_forced() -> None:
    """A fast move searches as without the option, visit for visit; a full one does not."""
    forced = expi(nodes_per_move=40, fast_fraction=0.5, fast_nodes=12, forced_playouts=K)
    plain = expi(nodes_per_move=40, fast_fraction=0.5, fast_nodes=12)
    kinds = set()
    for seed in range(30):
        a, b = (run_search(ModelEnvironment(GAMBLE, np.random.default_rng(seed)), config, UniformEvaluator(),
                           seed=seed) for config in (forced, plain))
        assert a.full == b.full  # the same draw decides
        if not a.full:
            np.testing.assert_array_equal(a.root.child_N, b.root.child_N)
            np.testing.assert_array_equal(a.policy(), b.policy())
        kinds.add((a.full, bool(np.array_equal(a.root.child_N, b.root.child_N))))
    assert (False, True) in kinds and (True, False) in kinds


def test_the_option_is_checked() -> None:
    for bad in (-1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="--forced-playouts"):
            ActorConfig(forced_playouts=bad)
    with pytest.raises(ValueError, match="--forced-playouts is for the UCT root"):
        ActorConfig(forced_playouts=K, root_selection="gumbel")
    assert ActorConfig(forced_playouts=K, root_selection="uct").search_config().forced_playouts == K
    assert expi().forced_playouts == 0.0  # off by default: the thesis's search
