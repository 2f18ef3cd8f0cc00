"""Small stochastic MDPs in Python behind the `Environment` interface, and their exact values.

An `MDPModel` lists, for each (state, action), its outcomes with probabilities. From it
`ModelEnvironment` samples steps (save/restore copy the state only, the generator keeps
running, as the TAT server does) and `exact_q_values` computes expecti-max ground truth by
exhaustive recursion. They let the search be tested and benchmarked without the server.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import numpy as np

from tat.actor.simulator import Call, run_call

State = Hashable


class MDPModel(Protocol):
    """A finite-horizon stochastic MDP with explicit transition probabilities."""

    actions: int
    """Size of the action space (valid masks have this length)."""

    def initial(self) -> State: ...

    def terminal(self, state: State) -> bool: ...

    def valid(self, state: State) -> np.ndarray:
        """bool[actions]; at least one action is valid in a non-terminal state."""

    def outcomes(self, state: State, action: int) -> Sequence[tuple[float, State, float]]:
        """(probability, next state, reward) triples; the probabilities sum to 1."""

    def features(self, state: State) -> np.ndarray:
        """The network input for `state`."""


@dataclass(frozen=True, eq=False)
class ToyOutcome:
    """An `Outcome` of a model environment."""

    state: State
    reward: float
    valid: np.ndarray
    terminal: bool
    model: MDPModel

    @property
    def key(self) -> bytes:
        return repr(self.state).encode()

    def features(self) -> np.ndarray:
        return self.model.features(self.state)


class ModelEnvironment:
    """`Environment` sampling an `MDPModel`; counts its calls for tests and benchmarks."""

    def __init__(self, model: MDPModel, rng: np.random.Generator) -> None:
        self.model = model
        self.rng = rng
        self.state = model.initial()
        self.saved: State | None = None
        self.steps = 0
        self.restores = 0

    def _outcome(self, reward: float = 0.0) -> ToyOutcome:
        model, state = self.model, self.state
        terminal = model.terminal(state)
        valid = np.zeros(model.actions, bool) if terminal else np.asarray(model.valid(state), bool)
        return ToyOutcome(state, reward, valid, terminal, model)

    def reset(self) -> ToyOutcome:
        self.state = self.model.initial()
        return self._outcome()

    def step(self, action: int) -> ToyOutcome:
        if self.model.terminal(self.state) or not self.model.valid(self.state)[action]:
            raise ValueError(f"action {action} is not valid in {self.state!r}")
        self.steps += 1
        outcomes = self.model.outcomes(self.state, action)
        pick = self.rng.choice(len(outcomes), p=[p for p, _, _ in outcomes])
        _, self.state, reward = outcomes[pick]
        return self._outcome(float(reward))

    def save(self) -> ToyOutcome:
        self.saved = self.state
        return self._outcome()

    def restore(self) -> ToyOutcome:
        if self.saved is None:
            raise RuntimeError("restore before save")
        self.restores += 1
        self.state = self.saved
        return self._outcome()


class PipelinedModelEnvironment(ModelEnvironment):
    """A `ModelEnvironment` taking calls ahead of their replies, as a pipelined server does:
    each call runs when it is written, its outcome waits to be read (tests of the drivers)."""

    def __init__(self, model: MDPModel, rng: np.random.Generator) -> None:
        super().__init__(model, rng)
        self.calls: list[Call] = []
        """Every call written, in order."""
        self._replies: deque[ToyOutcome] = deque()

    def send_call(self, call: Call) -> None:
        self.calls.append(call)
        self._replies.append(run_call(self, call))

    def recv_call(self) -> ToyOutcome:
        return self._replies.popleft()


def exact_q_values(model: MDPModel, state: State) -> np.ndarray:
    """Expecti-max Q(state, a) for every action (-inf where invalid), by exhaustive recursion."""
    values: dict[State, float] = {}

    def value(s: State) -> float:
        if model.terminal(s):
            return 0.0
        if s not in values:
            values[s] = float(np.max(q(s)))
        return values[s]

    def q(s: State) -> np.ndarray:
        valid = model.valid(s)
        return np.array([sum(p * (r + value(n)) for p, n, r in model.outcomes(s, a)) if valid[a]
                         else -np.inf for a in range(model.actions)])

    return q(state)


def exact_value(model: MDPModel, state: State) -> float:
    return 0.0 if model.terminal(state) else float(np.max(exact_q_values(model, state)))


class OracleEvaluator:
    """Uniform prior and the exact expecti-max value: isolates the search from value noise."""

    def __init__(self, model: MDPModel, decode) -> None:
        self.model = model
        self.decode = decode  # features -> state: the oracle has to know which state it sees
        self.calls = 0

    def evaluate(self, features: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        valid = np.asarray(valid, bool)
        values = [exact_value(self.model, self.decode(f)) for f in features]
        return valid / np.maximum(valid.sum(1, keepdims=True), 1), np.array(values)


# === A random MDP for tests and benchmarks ============================================


@dataclass(frozen=True)
class RandomMDP:
    """A random tree-shaped MDP, generated on demand from (seed, state, action).

    States are (depth, code); the episode ends at `horizon`. Action 0 is always valid, the
    others with probability `p_valid`; each chance node has 1..`branching` outcomes with
    Dirichlet probabilities and rewards in [0, 1).
    """

    seed: int = 0
    horizon: int = 4
    actions: int = 3
    branching: int = 3
    p_valid: float = 0.8
    codes: int = 1 << 30
    feature_shape: tuple[int, ...] = (3, 3, 2)

    def initial(self) -> State:
        return (0, 0)

    def terminal(self, state: State) -> bool:
        return state[0] >= self.horizon

    def valid(self, state: State) -> np.ndarray:
        return _random_valid(self, state)

    def outcomes(self, state: State, action: int) -> Sequence[tuple[float, State, float]]:
        return _random_outcomes(self, state, action)

    def features(self, state: State) -> np.ndarray:
        return _random_features(self, state)


@lru_cache(maxsize=1 << 16)
def _random_valid(mdp: RandomMDP, state: State) -> np.ndarray:
    rng = np.random.default_rng((mdp.seed, 1, *state))
    valid = rng.random(mdp.actions) < mdp.p_valid
    valid[0] = True
    valid.flags.writeable = False
    return valid


@lru_cache(maxsize=1 << 16)
def _random_outcomes(mdp: RandomMDP, state: State, action: int) -> tuple:
    rng = np.random.default_rng((mdp.seed, 2, *state, action))
    k = int(rng.integers(1, mdp.branching + 1))
    probs = rng.dirichlet(np.ones(k))
    codes = rng.integers(mdp.codes, size=k)
    rewards = rng.random(k)
    return tuple((float(p), (state[0] + 1, int(c)), float(r)) for p, c, r in zip(probs, codes, rewards))


@lru_cache(maxsize=1 << 16)
def _random_features(mdp: RandomMDP, state: State) -> np.ndarray:
    features = np.random.default_rng((mdp.seed, 3, *state)).random(mdp.feature_shape, np.float32)
    features.flags.writeable = False
    return features


class TableMDP:
    """An MDP written out as a table: {(state, action): [(probability, next, reward), ...]}.

    A state without entries is terminal. Features are a one-hot of the state's index (in
    order of first appearance) laid out in `feature_shape`, so a tiny network can read them.
    """

    def __init__(self, table: dict[tuple[State, int], Sequence[tuple[float, State, float]]],
                 initial: State, actions: int, feature_shape: tuple[int, ...] = (3, 3, 2)) -> None:
        self.table = {k: tuple(v) for k, v in table.items()}
        self._initial = initial
        self.actions = actions
        self.feature_shape = feature_shape
        states = [initial]
        for (s, _), outs in self.table.items():
            states += [s] + [n for _, n, _ in outs]
        self.states = list(dict.fromkeys(states))
        if len(self.states) > int(np.prod(feature_shape)):
            raise ValueError("feature_shape too small for a one-hot of every state")
        self._index = {s: i for i, s in enumerate(self.states)}

    def initial(self) -> State:
        return self._initial

    def terminal(self, state: State) -> bool:
        return not any((state, a) in self.table for a in range(self.actions))

    def valid(self, state: State) -> np.ndarray:
        return np.array([(state, a) in self.table for a in range(self.actions)])

    def outcomes(self, state: State, action: int) -> Sequence[tuple[float, State, float]]:
        return self.table[(state, action)]

    def features(self, state: State) -> np.ndarray:
        onehot = np.zeros(int(np.prod(self.feature_shape)), np.float32)
        onehot[self._index[state]] = 1.0
        return onehot.reshape(self.feature_shape)

    def decode(self, features: np.ndarray) -> State:
        """The state a one-hot feature tensor stands for (for `OracleEvaluator`)."""
        return self.states[int(np.argmax(features))]


class UniformEvaluator:
    """Uniform prior over the valid actions and a constant value: MCTS without a network."""

    def __init__(self, value: float = 0.0) -> None:
        self.value = float(value)
        self.calls = 0

    def evaluate(self, features: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        valid = np.asarray(valid, dtype=bool)
        counts = np.maximum(valid.sum(axis=1, keepdims=True), 1)
        return valid / counts, np.full(valid.shape[0], self.value)
