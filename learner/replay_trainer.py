"""The learner's trainer over the replay: `schedule.Trainer` done by the TensorFlow trainers
(`tat.learner.training`) on what the replay's queries (`tat.replay.client`) answer.

A replay that does not answer costs a turn of the loop, not the learner: the query is asked
again on the next turn, with at most one warning every `REPLAY_LOG_INTERVAL` seconds.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import fields

import numpy as np

from tat.bus.schemas import Episode, SchemaError
from tat.learner.config import LearnerConfig
from tat.learner.schedule import Item, Trained
from tat.learner.training import LossTotals, PolicyValueTrainer, QTrainer, ValueBootstrap
from tat.replay.client import ReplayClient, ReplayError
from tat.replay.messages import Positions, Transitions

log = logging.getLogger(__name__)

REPLAY_LOG_INTERVAL = 60.0
"""Seconds between repeated "replay does not answer" warnings."""


def _rows(t: Transitions, rows: slice) -> Transitions:
    """The transitions of `rows` (one training batch of a bigger sample)."""
    return Transitions(**{f.name: getattr(t, f.name)[rows] for f in fields(t)})


class ReplayTrainer:
    """`schedule.Trainer` over the TensorFlow trainers and the replay's queries."""

    def __init__(self, config: LearnerConfig, client: ReplayClient, trainer: PolicyValueTrainer | QTrainer,
                 rng: np.random.Generator, totals: LossTotals, bootstrap: ValueBootstrap | None = None) -> None:
        self.config, self.client, self.trainer, self.rng, self.totals = config, client, trainer, rng, totals
        self.bootstrap = bootstrap
        """n-step value targets (LearnerConfig.value_bootstrap), or None."""
        self._warned = float("-inf")  # monotonic time of the last replay warning

    @property
    def batch_size(self) -> int:
        """Positions per gradient step: the config's, auto resolved for the device (`LearnerService`)."""
        if self.config.batch_size is None:
            raise ValueError("ReplayTrainer needs a batch size, not auto: tat.learner.device chooses it")
        return self.config.batch_size

    @property
    def samples_per_batch(self) -> int:
        return self.batch_size * (self.config.dqn_epochs if self.config.dqn else 1)

    def train_episodes(self, episodes: Sequence[Episode]) -> Trained:
        assert isinstance(self.trainer, PolicyValueTrainer)
        data = Positions.from_episodes(episodes)
        steps = self.trainer.train_pass(data, self.batch_size, self.rng, self.totals)
        return Trained(len(data), steps)

    def train_sampled(self, batches: int) -> Trained:
        b = self.batch_size
        try:
            if isinstance(self.trainer, QTrainer):
                t = self.client.transitions(batches * b)
                if t is None:
                    return Trained()
                epochs = self.config.dqn_epochs
                steps = sum(self.trainer.step(_rows(t, slice(i, i + b)), epochs, self.totals)
                            for i in range(0, batches * b, b))
                return Trained(batches * b * epochs, steps)
            p = self.client.sample(batches * b, 0 if self.bootstrap is None else self.config.value_bootstrap)
        except ReplayError as exc:
            self._replay_trouble(exc)
            return Trained()
        if p is None:
            return Trained()
        data = p
        if self.bootstrap is not None:
            data = self.bootstrap.targets(p)
        for i in range(0, batches * b, b):
            self.totals.add(self.trainer.train_batch(data.take(np.arange(i, i + b))), b)
        return Trained(batches * b, batches)

    def sync_target(self) -> None:
        assert isinstance(self.trainer, QTrainer)
        self.trainer.sync_target()
        log.info("DQN target network synced with the candidate")

    def fetch(self, after: int, limit: int) -> Sequence[Item]:
        """schedule.Fetch over the episodes query; none while the replay does not answer."""
        try:
            return self.client.episodes(after, limit).items
        except ReplayError as exc:
            self._replay_trouble(exc)
            return ()
        except SchemaError as exc:  # nothing after this cursor could ever be read: stop loudly
            raise RuntimeError(f"the replay served an invalid episode batch after #{after}: {exc}") from exc

    def _replay_trouble(self, exc: Exception) -> None:
        now = time.monotonic()
        if now - self._warned >= REPLAY_LOG_INTERVAL:
            self._warned = now
            log.warning("replay query failed (retrying): %s", exc)
