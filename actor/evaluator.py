"""Leaf evaluators: a batch of states in, priors and values (seconds) out.

The search never calls a network directly; it hands out `Request`s and takes back the
evaluator's answer, so that one call can serve the leaves of many games (minigo's
`run_many`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:  # TensorFlow is imported only by those who build a network
    from tat.network import Inference


@dataclass(frozen=True)
class Request:
    """A state the search needs evaluated before its simulation can finish."""

    features: np.ndarray
    """The network input of the state."""
    valid: np.ndarray
    """bool[A]: the state's valid actions (the prior must be 0 elsewhere)."""


class Evaluator(Protocol):
    """Maps a batch to (prior [B, A] summing to 1 over valid actions, value [B] in seconds)."""

    def evaluate(self, features: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def evaluate_requests(evaluator: Evaluator, requests: list[Request]) -> tuple[np.ndarray, np.ndarray]:
    """One evaluator call for all `requests` (stacked in order)."""
    features = np.stack([r.features for r in requests])
    valid = np.stack([r.valid for r in requests])
    return evaluator.evaluate(features, valid)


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


class NetworkEvaluator:
    """The policy/value network through `tat.network.Inference` (compiled, bucketed)."""

    def __init__(self, inference: Inference) -> None:
        if inference.config.head != "policy_value":
            raise ValueError("the search needs a policy_value network, not a Q network")
        self.inference = inference
        self.calls = 0

    def evaluate(self, features: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        return self.inference(features, valid)
