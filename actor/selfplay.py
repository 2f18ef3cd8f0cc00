"""Self-play episodes (Algorithm 4.2 lines 5-29) and K of them sharing one network call.

`Game` is one episode as a resumable state machine: `next_request()` runs its search (and
its moves) until a leaf needs the network, `incorporate()` hands the answer back. The
`BatchedSearch` driver keeps K games on K environments in lock-step: each round it takes
one request from every running game and answers them all with ONE evaluator call
(minigo's strategies.py). Environment calls of different games are still sequential.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .config import SearchConfig
from .env import Environment
from .evaluator import Evaluator, Request, evaluate_requests
from .mcts import Search


@dataclass(frozen=True)
class Sample:
    """One training example (s_t, p_t, return-to-go) of Algorithm 4.2 line 28."""

    features: np.ndarray
    """Network input of s_t."""
    valid: np.ndarray
    """bool[A]: valid actions at s_t (the policy loss masks with it)."""
    policy: np.ndarray
    """p_t: root visit counts, normalised (0 on invalid actions)."""
    value: float
    """Return-to-go in seconds: sum of the rewards from t to the end (gamma = 1). Train the
    value head on value / NetworkConfig.value_scale (`tat.network.value_target`)."""


@dataclass(frozen=True)
class Trajectory:
    """A finished episode."""

    samples: tuple[Sample, ...]
    rewards: tuple[float, ...]
    """r_{t+1} of every move; their sum is the survival time."""
    actions: tuple[int, ...]

    @property
    def total_return(self) -> float:
        return float(sum(self.rewards))


class Game:
    """One episode of self-play on one environment, advanced request by request."""

    def __init__(self, env: Environment, config: SearchConfig, rng: np.random.Generator) -> None:
        self.search = Search(env, config, rng)
        self.env = env
        self.finished = False
        self._started = False
        self._steps: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._rewards: list[float] = []
        self._actions: list[int] = []

    def next_request(self) -> Request | None:
        """The next leaf to evaluate, playing moves as budgets run out; None at the end."""
        if not self._started:
            self._started = True
            outcome = self.env.reset()
            if outcome.terminal:
                self.finished = True
                return None
            self.search.start(outcome)
        while not self.finished:
            request = self.search.next_request()
            if request is not None:
                return request
            self._move()
        return None

    def incorporate(self, prior: np.ndarray, value: float) -> None:
        self.search.incorporate(prior, value)

    def _move(self) -> None:
        """Lines 20-25 of Algorithm 4.2: record (s_t, p_t), play a_t, note r_{t+1}."""
        state = self.search.root_outcome
        policy = self.search.policy()
        action = self.search.choose()
        outcome = self.search.play(action)
        self._steps.append((state.features(), np.array(state.valid, dtype=bool), policy))
        self._rewards.append(float(outcome.reward))
        self._actions.append(action)
        self.finished = bool(outcome.terminal)

    def trajectory(self) -> Trajectory:
        """Lines 27-29: every state paired with the return that followed it."""
        to_go = np.cumsum(np.asarray(self._rewards[::-1], dtype=np.float64))[::-1]
        samples = tuple(Sample(f, v, p, float(g)) for (f, v, p), g in zip(self._steps, to_go))
        return Trajectory(samples, tuple(self._rewards), tuple(self._actions))


@dataclass
class BatchStats:
    """Counters of a `BatchedSearch`, for selfplay/* metrics."""

    rounds: int = 0
    """Evaluator calls made (one per round)."""
    leaves: int = 0
    """States evaluated (the summed batch sizes)."""
    episodes: int = 0


class BatchedSearch:
    """K searches over K environments, one batched evaluator call per round."""

    def __init__(self, envs: Sequence[Environment], evaluator: Evaluator, config: SearchConfig,
                 rng: np.random.Generator) -> None:
        if not envs:
            raise ValueError("need at least one environment")
        self.envs = list(envs)
        self.evaluator = evaluator
        self.config = config
        self.rng = rng
        self.stats = BatchStats()
        self.games: list[Game | None] = [None] * len(self.envs)
        self._to_start = 0
        self._finished_simulations = 0

    @property
    def simulations(self) -> int:
        """Simulations run by all games so far (finished ones included)."""
        running = sum(g.search.simulations for g in self.games if g is not None)
        return self._finished_simulations + running

    def _new_game(self, slot: int) -> Game | None:
        if self._to_start <= 0:
            return None
        self._to_start -= 1
        # Each game its own stream, so a game's search does not depend on the others'.
        return Game(self.envs[slot], self.config, np.random.default_rng(self.rng.integers(2**63)))

    def round(self) -> list[Trajectory]:
        """One request from each running game, one evaluator call; returns finished episodes."""
        finished: list[Trajectory] = []
        requests: list[Request] = []
        owners: list[Game] = []
        for slot, game in enumerate(self.games):
            while game is not None:
                request = game.next_request()
                if request is not None:
                    requests.append(request)
                    owners.append(game)
                    break
                finished.append(game.trajectory())
                self._finished_simulations += game.search.simulations
                self.stats.episodes += 1
                game = self.games[slot] = self._new_game(slot)
        if requests:
            priors, values = evaluate_requests(self.evaluator, requests)
            for game, prior, value in zip(owners, priors, values):
                game.incorporate(prior, value)
            self.stats.rounds += 1
            self.stats.leaves += len(requests)
        return finished

    def play(self, episodes: int) -> list[Trajectory]:
        """Run `episodes` episodes over the K environments (in completion order)."""
        self._to_start += episodes
        for slot in range(len(self.games)):
            if self.games[slot] is None:
                self.games[slot] = self._new_game(slot)
        trajectories: list[Trajectory] = []
        while any(g is not None for g in self.games):
            trajectories.extend(self.round())
        return trajectories
