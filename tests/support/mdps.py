"""Hand-made MDPs shared by the search tests."""
from __future__ import annotations

import numpy as np

from support.toy import ModelEnvironment, TableMDP
from tat.actor.leaf import evaluate_requests
from tat.actor.mcts import Search

# "Gamble": action 0 grabs 2 at once but leads nowhere (2.4), action 2 is a lottery whose
# best outcome (10) dwarfs everything yet is worth 1.18 in expectation, action 1 pays
# nothing now and 2.9375 in expectation - only a search that looks ahead AND averages over
# chance outcomes (rather than maximising over them) prefers it.
GAMBLE = TableMDP({
    ("S0", 0): [(1.0, "G", 2.0)],
    ("S0", 1): [(0.5, "I1", 0.0), (0.5, "I2", 0.5)],
    ("S0", 2): [(0.1, "END", 10.0), (0.9, "L", 0.0)],
    ("G", 0): [(1.0, "G2", 0.2)],
    ("G", 1): [(0.5, "G2", 0.0), (0.5, "G2b", 0.4)],
    ("G2", 0): [(1.0, "END", 0.2)],
    ("G2b", 0): [(1.0, "END", 0.2)],
    ("I1", 0): [(1.0, "I3", 1.5)],
    ("I1", 1): [(0.4, "I3", 3.0), (0.6, "END", 0.0)],
    ("I2", 0): [(1.0, "I3", 1.0)],
    ("I2", 2): [(0.5, "I3", 2.0), (0.5, "I4", 2.0)],
    ("I3", 0): [(1.0, "END", 1.0)],
    ("I3", 1): [(0.5, "END", 2.5), (0.5, "END", 0.0)],
    ("I4", 0): [(1.0, "END", 0.0)],
    ("L", 0): [(1.0, "L2", 0.1)],
    ("L2", 0): [(1.0, "END", 0.1)],
}, initial="S0", actions=3)


def run_search(env: ModelEnvironment, config, evaluator, seed: int = 0) -> Search:
    """One move's search from env's current state, one evaluation per request."""
    search = Search(env, config, np.random.default_rng(seed))
    search.start(env.reset())
    while (request := search.next_request()) is not None:
        prior, value = evaluate_requests(evaluator, [request])
        search.incorporate(prior[0], value[0])
    return search


def grid_transposition(horizon: int = 3) -> TableMDP:
    """Walk up (action 0) or right (action 1) from (0, 0) for `horizon` steps, 1 s per step.

    The second step also flips a fair coin that stays in the state. "Up then right" and
    "right then up" therefore lead to the same distribution over (1, 1, coin): the two
    chance nodes are transpositions of each other, and every state is worth the same.
    """
    table = {}
    frontier = {(0, 0, -1, 0)}
    for t in range(horizon):
        nxt = set()
        for state in sorted(frontier):
            x, y, coin, _ = state
            for action, (dx, dy) in enumerate([(0, 1), (1, 0)]):
                coins = [0, 1] if t == 1 else [coin]
                outs = [(1.0 / len(coins), (x + dx, y + dy, c, t + 1), 1.0) for c in coins]
                table[(state, action)] = outs
                nxt |= {o[1] for o in outs}
        frontier = nxt
    return TableMDP(table, initial=(0, 0, -1, 0), actions=2, feature_shape=(3, 3, 2))
