"""One self-play episode (Algorithm 4.2 lines 5-29) as a resumable state machine.

`Game` adds the episode around a `Search`: the reset that opens it, and after every
search the move (record (s_t, p_t), play a_t, note r_{t+1}). Like the search it asks for
what it needs - `need()` gives an environment call, a leaf to evaluate, or None once the
episode is over - so that a driver can interleave many games (selfplay.BatchedSearch).
`next_request()` drives it sequentially on its own environment.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from tat.actor.config import SearchConfig
from tat.actor.leaf import Request
from tat.actor.mcts import Need, Search, drive
from tat.actor.simulator import RESET, Environment, Outcome, SeededEnvironment
from tat.sim.protocol import SEED_LIMIT, move_seed

_RESET_CALL = bytes((RESET,))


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
    value head on value / NetworkConfig.value_scale (`tat.net.network.value_target`)."""


@dataclass(frozen=True)
class Trajectory:
    """A finished episode."""

    samples: tuple[Sample, ...]
    rewards: tuple[float, ...]
    """r_{t+1} of every move; their sum is the survival time."""
    actions: tuple[int, ...]
    states: tuple[Outcome, ...] = ()
    """s_0 .. s_T: the outcome of the reset, then of every move (the actor ships them)."""
    wall_time: float = 0.0
    """Seconds from the episode's reset to its end (shared with the other games of a
    BatchedSearch: this is elapsed time, not this game's share of the core)."""
    root_values: tuple[float, ...] = ()
    """The search's value of each s_t: its root's mean backed-up return when the move was chosen."""
    trained: tuple[bool, ...] = ()
    """Per move, whether it was a full search, a training position (playout-cap randomisation)."""
    seed: int | None = None
    """Move t was played right after the seed `move_seed(seed, t)` (`Game`); None: unseeded."""

    @property
    def total_return(self) -> float:
        return float(sum(self.rewards))


class Game:
    """One episode of self-play on one environment, advanced call by call.

    On an environment that takes seeds (TAT's SEED input) each move is played right after
    the seed `move_seed(seed, t)`, the episode's seed drawn from `rng`: the draws of the
    search between two moves then change nothing of the moves' outcomes, and the episode
    replays from its seed and actions (a stored position can be searched again)."""

    def __init__(self, env: Environment, config: SearchConfig, rng: np.random.Generator,
                 seed: int | None = None) -> None:
        """`seed`: the episode's seed (default: drawn from `rng` where the environment takes seeds)."""
        self.search = Search(env, config, rng)
        self.env = env
        if seed is None and isinstance(env, SeededEnvironment):
            seed = int(rng.integers(0, SEED_LIMIT, dtype=np.uint64))
        self.seed = seed
        self.finished = False
        self._call: bytes | None = _RESET_CALL  # the game's own call: the reset, or a move
        self._move: int | None = None           # the action of the move being played
        self._steps: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._rewards: list[float] = []
        self._actions: list[int] = []
        self._root_values: list[float] = []
        self._trained: list[bool] = []
        self._states: list[Outcome] = []
        self._began: float | None = None  # monotonic time of the first need()
        self._ended: float | None = None

    @property
    def moves(self) -> int:
        """Moves played so far (the one being played included)."""
        return len(self._actions)

    def need(self) -> Need:
        """The next call or leaf, starting a move whenever a search's budget is spent."""
        if self._call is not None:
            if self._began is None:
                self._began = time.monotonic()
            return self._call
        if self.finished:
            if self._ended is None:
                self._ended = time.monotonic()
            return None
        need = self.search.need()
        if need is None:
            need = self._call = self._begin_move()
        return need

    def feed(self, outcome: Outcome) -> None:
        """The outcome of the pending call (the game's own, or its search's)."""
        if self._call is None:
            self.search.feed(outcome)
        elif self._move is None:
            self._call = None
            self._reset(outcome)
        else:
            self._call = None
            self._end_move(outcome)

    def incorporate(self, prior: np.ndarray, value: float) -> None:
        self.search.incorporate(prior, value)

    def next_request(self) -> Request | None:
        """The next leaf to evaluate, playing moves as budgets run out; None at the end."""
        return drive(self, self.env)

    def _reset(self, outcome: Outcome) -> None:
        self._states.append(outcome)
        if outcome.terminal:
            self.finished = True
        else:
            self.search.start(outcome)

    def _begin_move(self) -> bytes:
        """Lines 20-22 of Algorithm 4.2: record (s_t, p_t), choose a_t, ask to play it."""
        state = self.search.root_outcome
        policy = self.search.policy()
        action = self.search.choose()
        self._steps.append((state.features(), np.array(state.valid, dtype=bool), policy))
        self._root_values.append(self.search.root_value())
        self._trained.append(self.search.full)
        self._actions.append(action)
        self._move = action
        seed = None if self.seed is None else move_seed(self.seed, len(self._actions) - 1)
        return self.search.play_call(action, seed)

    def _end_move(self, outcome: Outcome) -> None:
        """Lines 23-25: note r_{t+1} and move the search's root to s_{t+1}."""
        action, self._move = self._move, None
        assert action is not None  # feed() ends a move only while one is being played
        self._rewards.append(float(outcome.reward))
        self._states.append(outcome)
        self.search.played(action, outcome)
        self.finished = bool(outcome.terminal)

    def trajectory(self) -> Trajectory:
        """Lines 27-29: every state paired with the return that followed it."""
        to_go = np.cumsum(np.asarray(self._rewards[::-1], dtype=np.float64))[::-1]
        samples = tuple(Sample(f, v, p, float(g)) for (f, v, p), g in zip(self._steps, to_go))
        began = self._began if self._began is not None else time.monotonic()
        ended = self._ended if self._ended is not None else time.monotonic()
        return Trajectory(samples, tuple(self._rewards), tuple(self._actions), tuple(self._states), ended - began,
                          tuple(self._root_values), tuple(self._trained), self.seed)
