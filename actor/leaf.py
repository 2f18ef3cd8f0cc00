"""Leaf evaluators: a batch of states in, priors and values (seconds) out.

The search never calls a network directly; it hands out `Request`s and takes back the
evaluator's answer, so that one call can serve the leaves of many games (minigo's
`run_many`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from tat.actor.simulator import Outcome

if TYPE_CHECKING:  # TensorFlow is imported only by those who build a network
    from tat.net.lite import Engine


@dataclass(frozen=True)
class Request:
    """A state the search needs evaluated before its simulation can finish."""

    outcome: Outcome
    """The state; its network input is computed when the batch is built."""
    valid: np.ndarray
    """bool[A]: the state's valid actions (the prior must be 0 elsewhere)."""

    @property
    def features(self) -> np.ndarray:
        """The network input of the state."""
        return self.outcome.features()


class Evaluator(Protocol):
    """Maps a batch to (prior [B, A] summing to 1 over valid actions, value [B] in seconds)."""

    def evaluate(self, features: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def stack_requests(requests: list[Request]) -> tuple[np.ndarray, np.ndarray]:
    """The batch of `requests`, in order: (features [B, ...], valid [B, A]).

    Outcomes that can encode many of their kind at once (a `batch_features(outcomes)`
    static method, as `tat.actor.link.RawOutcome` has) are encoded in one vectorised call.
    """
    outcomes = [r.outcome for r in requests]
    encode = getattr(outcomes[0], "batch_features", None)
    features = encode(outcomes) if encode is not None else np.stack([o.features() for o in outcomes])
    return features, np.stack([r.valid for r in requests])


def evaluate_requests(evaluator: Evaluator, requests: list[Request]) -> tuple[np.ndarray, np.ndarray]:
    """One evaluator call for all `requests` (stacked in order)."""
    return evaluator.evaluate(*stack_requests(requests))


class NetworkEvaluator:
    """The policy/value network through an inference engine (`tat.net.lite.make_inference`:
    TensorFlow's compiled graphs or TensorFlow Lite's interpreters, bucketed alike)."""

    def __init__(self, inference: Engine) -> None:
        if inference.config.head != "policy_value":
            raise ValueError("the search needs a policy_value network, not a Q network")
        self.inference = inference
        self.calls = 0

    def evaluate(self, features: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        return self.inference(features, valid)
