"""A finished game as the replay stores it: `Trajectory` (the search's view) → `Episode`."""
from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, Protocol, cast

import numpy as np

from tat.actor.game import Trajectory
from tat.bus.schemas import Episode


class Observed(Protocol):
    """An outcome of a `tat.sim` server (TatOutcome, RawOutcome): it keeps the decoded
    Observation it came from, which the episode ships."""

    @property
    def observation(self) -> Any: ...


def state_arrays(observations: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(maps uint8[N,13,13], gold float32[N], target uint8[N,2], valid bool[N,10]) of
    decoded `tat.sim` Observations."""
    maps = np.stack([o.map for o in observations]).astype(np.uint8)
    gold = np.array([o.gold for o in observations], dtype=np.float32)
    target = np.array([o.target for o in observations], dtype=np.uint8)
    valid = np.stack([o.valid for o in observations]).astype(bool)
    return maps, gold, target, valid


def to_episode(trajectory: Trajectory, *, episode_id: str, actor: str, agent: str,
               weights_version: int, wall_time: float, timing: dict[str, float] | None = None) -> Episode:
    """The Episode of a trajectory whose `states` hold the T+1 outcomes s_0..s_T."""
    # The search sees its states as plain Outcomes; an actor's come from a tat.sim server.
    states = cast("Sequence[Observed]", trajectory.states)
    observations = [state.observation for state in states]
    maps, gold, target, valid = state_arrays(observations)
    policies = np.stack([s.policy for s in trajectory.samples]).astype(np.float32) if trajectory.samples \
        else np.zeros((0, valid.shape[1]), np.float32)
    final = observations[-1]
    return Episode(
        id=episode_id, actor=actor, agent=agent, weights_version=int(weights_version),
        maps=maps, gold=gold, target=target, valid=valid,
        actions=np.asarray(trajectory.actions, dtype=np.uint8),
        policies=policies,
        rewards=np.asarray(trajectory.rewards, dtype=np.float32),
        total_return=float(np.asarray(trajectory.rewards, dtype=np.float32).sum(dtype=np.float64)),
        terminal=bool(final.terminal), created=time.time(), wall_time=float(wall_time),
        timing=dict(timing or {}),
        root_values=np.asarray(trajectory.root_values, dtype=np.float32) if trajectory.root_values else None,
        trained=None if all(trajectory.trained) else np.asarray(trajectory.trained, dtype=bool),
        seed=trajectory.seed)
