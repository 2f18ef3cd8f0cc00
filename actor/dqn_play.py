"""DQN self-play (§4.1.3, §8.2.1): K games in lockstep, ε-greedy on the Q network.

ε(episode) = 2 − 0.0005 · episode, clipped to [0.05, 1]: the episode number is the
learner's global count at the last weights snapshot plus the episodes this actor has
finished since, so ε falls with the whole run's progress, not one actor's."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tat.actor.episodes import state_arrays
from tat.bus.schemas import Episode
from tat.sim.client import TatClient, step_all
from tat.sim.observation import to_batch
from tat.sim.protocol import INPUT_RESET


def epsilon(episode: int, start: float = 2.0, slope: float = 0.0005, low: float = 0.05, high: float = 1.0) -> float:
    """DQN's exploration rate at global episode `episode` (§8.2.1: 2 − 0.0005 · episode, in [0.05, 1])."""
    return min(high, max(low, start - slope * episode))


def epsilon_greedy(greedy: np.ndarray, valid: np.ndarray, eps: float, rng: np.random.Generator) -> np.ndarray:
    """Per row: a uniformly random valid action with probability eps, else the greedy one."""
    actions = greedy.astype(np.int64).copy()
    for i in np.flatnonzero(rng.random(len(actions)) < eps):
        actions[i] = rng.choice(np.flatnonzero(valid[i]))
    return actions


@dataclass
class GameRecord:
    """One game's record so far."""

    states: list[Any] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    started: float = field(default_factory=time.monotonic)


def finish(record: GameRecord, service: Any) -> Episode:
    maps, gold, target, valid = state_arrays(record.states)
    rewards = np.asarray(record.rewards, dtype=np.float32)
    config = service.config
    return Episode(id=service.sender.new_id(), actor=config.actor_id, agent="dqn",
                   weights_version=service.stats.weights_version, maps=maps, gold=gold, target=target,
                   valid=valid, actions=np.asarray(record.actions, dtype=np.uint8),
                   policies=np.zeros((len(record.actions), valid.shape[1]), np.float32), rewards=rewards,
                   total_return=float(rewards.sum(dtype=np.float64)), terminal=bool(record.states[-1].terminal),
                   created=time.time(), wall_time=time.monotonic() - record.started)


def play_dqn(service: Any, address: tuple[str, int], stop: threading.Event) -> None:
    """Play until `stop`, publishing every finished episode through `service`."""
    rng = np.random.default_rng(service.config.seed)
    clients = [TatClient(*address) for _ in range(service.config.games)]
    records = [GameRecord() for _ in clients]
    try:
        for client, record in zip(clients, records):
            record.states.append(client.reset())
        local_since_weights, version = 0, service.stats.weights_version
        while not stop.is_set():
            if service.swap_weights() or service.stats.weights_version != version:
                local_since_weights, version = 0, service.stats.weights_version
            observations = [r.states[-1] for r in records]
            valid = np.stack([o.valid for o in observations])
            _, greedy = service.inference(to_batch(observations), valid)
            actions = epsilon_greedy(greedy, valid, epsilon(service.global_episodes + local_since_weights), rng)
            for i, (client, action, obs) in enumerate(zip(clients, actions, step_all(clients, actions))):
                record = records[i]
                record.actions.append(int(action))
                record.rewards.append(float(obs.reward))
                record.states.append(obs)
                if obs.terminal or obs.truncated:
                    service.publish(finish(record, service), len(record.actions), sum(record.rewards))
                    local_since_weights += 1
                    client.send((INPUT_RESET,))
                    records[i] = GameRecord(states=[client.recv(1)[0]])
            service.tick()
    finally:
        for client in clients:
            client.close()
