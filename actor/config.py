"""Configuration of the expecti-max search (EXPI) and its redundancy check (EXPIRE)."""
from __future__ import annotations

import math
from dataclasses import dataclass


ROLLOUT_POLICIES = {0: "idle", 1: "random"}
"""tat-server's rollout policies by id (the ROLLOUT input's low bits, docs/protocol.md)."""


@dataclass(frozen=True)
class SearchConfig:
    """Hyper-parameters of one move's search; defaults are the thesis's (§8.2.2)."""

    exploration: float = math.sqrt(2.0)
    """E of equations 4.8/7.1. The thesis gives no value; sqrt(2) is UCB1's constant for
    values in [0, 1], which is what the min-max normalisation of 4.6/4.8 produces."""
    nodes_per_move: int = 500
    """M: the search stops when the root's visit count T(root) reaches M (§8.2.2). Each
    simulation adds one decision node or revisits a known terminal, so it runs at most M."""
    dirichlet_epsilon: float = 0.25
    """epsilon of Algorithm 4.2 line 11: weight of the Dirichlet noise on the root prior."""
    dirichlet_alpha: float = 0.03
    """Concentration of the root noise (called gamma in Algorithm 4.2 and §8.2.2)."""
    temperature: float = 0.0
    """0 plays argmax p_t (Algorithm 4.2 line 21); > 0 samples a ~ N(a)^(1/temperature)."""
    reuse_tree: bool = True
    """Keep the reached child as the new root when it is in the tree (§4.3.2)."""
    redundancy: bool = False
    """EXPIRE: apply the redundancy check of §7.2.2 (UCT of equation 7.1)."""
    redundant_threshold: float = 0.5
    """A chance node with R >= this counts as redundant; when one is selected anyway, no
    redundancy check is applied below it for the rest of that simulation (§7.2.2)."""
    rollout_weight: float = 0.0
    """lambda of AlphaGo's leaf evaluation V = (1 - lambda) v + lambda z, z the return of a
    rollout played by tat-server from the new leaf (docs/protocol.md, ROLLOUT); 0: the
    network's value alone (the thesis), 1: the rollout alone (§4.2's standalone MCTS)."""
    rollout_policy: int = 0
    """The rollout's default policy: 0 idle (the no-op every step), 1 uniformly random."""

    def __post_init__(self) -> None:
        if self.nodes_per_move < 1:
            raise ValueError("nodes_per_move must be >= 1")
        if not 0.0 <= self.dirichlet_epsilon <= 1.0:
            raise ValueError("dirichlet_epsilon must be in [0, 1]")
        if not 0.0 <= self.rollout_weight <= 1.0:
            raise ValueError("rollout_weight must be in [0, 1]")
        if self.rollout_policy not in ROLLOUT_POLICIES:
            raise ValueError(f"rollout_policy must be one of {sorted(ROLLOUT_POLICIES)}")
        if self.dirichlet_alpha <= 0 or self.exploration < 0 or self.temperature < 0:
            raise ValueError("dirichlet_alpha must be > 0, exploration and temperature >= 0")


def check_rollout_flags(rollout_weight: float, rollout_policy: int) -> None:
    """SearchConfig's checks of --rollout-weight/--rollout-policy, with the flags' names."""
    try:
        SearchConfig(rollout_weight=rollout_weight, rollout_policy=rollout_policy)
    except ValueError as exc:  # "rollout_weight must be ..." -> "--rollout-weight must be ..."
        name, _, rest = str(exc).partition(" ")
        raise ValueError(f"--{name.replace('_', '-')} {rest}") from None


def expi(**overrides) -> SearchConfig:
    """The EXPI agent's search (§7.1)."""
    return SearchConfig(redundancy=False, **overrides)


def expire(**overrides) -> SearchConfig:
    """The EXPIRE agent's search (§7.2): EXPI plus the redundancy check."""
    return SearchConfig(redundancy=True, **overrides)
