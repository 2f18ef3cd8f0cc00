"""When the learner trains on what: the thesis's schedule and a continuous one.

    thesis, EXPI/EXPIRE   every N new episodes (cursor over the replay's episodes query), one
                          pass over their positions in shuffled batches, then publish
                          (Algorithm 4.2 lines 30-34, N = 50 in §8.2.2)
    thesis, DQN           one training step per new episode (the update "between lines
                          20/21" of §4.1.3), then publish
    continuous, any       train on uniform replay samples whenever the samples trained stay
                          within replay_ratio x positions stored; publish every K steps

The replay's episode stream is read in every mode: it numbers the episodes (DQN's target
sync every 100 episodes and the epsilon of §8.2.1 count them) and their positions (the
replay ratio's denominator). That costs one download of each episode, less than the samples
drawn from it whenever the ratio is >= 1.

This module is pure logic over a `Trainer` and a fetch function, so it is tested without
TensorFlow or a bus; `Progress` is what a checkpoint keeps of it.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from tat.bus.schemas import Episode

Item = tuple[int, Episode]
"""(replay sequence number, episode)."""
Fetch = Callable[[int, int], Sequence[Item]]
"""fetch(after, limit): up to `limit` stored episodes with sequence number > after, ascending."""


@dataclass
class Progress:
    """The learner's counters; all of it goes into a checkpoint."""

    version: int = 0
    """Version of the newest published weights (0: the initial random ones)."""
    steps: int = 0
    """Gradient steps taken."""
    samples: int = 0
    """Samples trained (a DQN sample once per epoch)."""
    cursor: int = 0
    """Replay sequence number of the last episode counted (the episodes query's `after`)."""
    episodes: int = 0
    """Episodes counted (thesis EXPI/EXPIRE: trained on)."""
    positions: int = 0
    """Positions (moves) of those episodes."""
    synced_at: int = 0
    """`episodes` at the last DQN target sync."""
    target_syncs: int = 0
    """DQN target syncs so far."""
    train_time: float = 0.0
    """Wall seconds the learner has run, summed over restarts (the x axis of Figure 8.3)."""

    def count(self, seq: int, episode: Episode) -> None:
        self.cursor = seq
        self.episodes += 1
        self.positions += episode.moves

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(doc: dict[str, float]) -> Progress:
        names = {f.name for f in dataclasses.fields(Progress)}
        if set(doc) != names:
            raise ValueError(f"progress fields {sorted(doc)} != {sorted(names)}")
        counters: dict[str, Any] = {k: (float(v) if k == "train_time" else int(v)) for k, v in doc.items()}
        return Progress(**counters)


@dataclass(frozen=True)
class Trained:
    """What a training call did."""

    samples: int = 0
    steps: int = 0


class Trainer(Protocol):
    """The network side of a schedule."""

    @property
    def samples_per_batch(self) -> int:
        """Samples one `train_sampled` batch counts for (DQN: batch x epochs)."""

    def train_episodes(self, episodes: Sequence[Episode]) -> Trained:
        """One pass over the positions of `episodes` in shuffled batches."""

    def train_sampled(self, batches: int) -> Trained:
        """Draw `batches` batches uniformly from the replay and train on each (a DQN batch is
        one training step of several epochs); Trained() if the replay has nothing yet."""

    def sync_target(self) -> None:
        """DQN: copy the candidate into the target network."""


@dataclass(frozen=True)
class StepResult:
    """One schedule step: what was trained, and whether the weights should be published."""

    trained: Trained
    publish: bool

    @property
    def idle(self) -> bool:
        return self.trained.samples == 0 and not self.publish


IDLE = StepResult(Trained(), False)


class EpisodeFeed:
    """The replay's episodes after a cursor, page by page."""

    def __init__(self, fetch: Fetch, cursor: int, page: int) -> None:
        self.fetch, self.cursor, self.page = fetch, cursor, page

    def take(self, limit: int) -> list[Item]:
        """Up to `limit` episodes after the ones already taken (fewer if there are none yet)."""
        out: list[Item] = []
        while len(out) < limit:
            items = list(self.fetch(self.cursor, min(self.page, limit - len(out))))
            if not items:
                break
            self.cursor = items[-1][0]
            out += items
        return out


class Schedule:
    """Common state of the schedules: the counters, the feed and the trainer."""

    def __init__(self, progress: Progress, feed: EpisodeFeed, trainer: Trainer, target_sync: int = 0) -> None:
        self.progress, self.feed, self.trainer, self.target_sync = progress, feed, trainer, target_sync

    def step(self) -> StepResult:
        raise NotImplementedError

    def _trained(self, t: Trained) -> Trained:
        self.progress.samples += t.samples
        self.progress.steps += t.steps
        return t

    def _maybe_sync(self) -> None:
        """DQN: sync the target once `target_sync` episodes have passed since the last one."""
        p = self.progress
        if self.target_sync and p.episodes - p.synced_at >= self.target_sync:
            self.trainer.sync_target()
            p.synced_at, p.target_syncs = p.episodes, p.target_syncs + 1


class ThesisSchedule(Schedule):
    """EXPI/EXPIRE: after every N new episodes, one pass over their positions."""

    def __init__(self, progress: Progress, feed: EpisodeFeed, trainer: Trainer, episodes_per_update: int) -> None:
        super().__init__(progress, feed, trainer)
        self.n = episodes_per_update
        self.pending: list[Item] = []
        """Fetched but not trained on yet; not checkpointed (the replay still has them)."""

    def step(self) -> StepResult:
        if len(self.pending) < self.n:
            self.pending += self.feed.take(self.n - len(self.pending))
        if len(self.pending) < self.n:
            return IDLE
        batch, self.pending = self.pending[:self.n], self.pending[self.n:]
        trained = self._trained(self.trainer.train_episodes([ep for _, ep in batch]))
        for seq, ep in batch:
            self.progress.count(seq, ep)
        return StepResult(trained, True)


class ThesisDQNSchedule(Schedule):
    """DQN: one training step per new episode, the target synced every `target_sync` episodes."""

    def step(self) -> StepResult:
        items = self.feed.take(self.feed.page)
        samples = steps = 0
        for seq, ep in items:
            self.progress.count(seq, ep)
            t = self._trained(self.trainer.train_sampled(1))
            samples, steps = samples + t.samples, steps + t.steps
            self._maybe_sync()
        return StepResult(Trained(samples, steps), bool(items))


class ContinuousSchedule(Schedule):
    """Uniform replay samples while samples trained <= ratio x positions stored."""

    def __init__(self, progress: Progress, feed: EpisodeFeed, trainer: Trainer, replay_ratio: float,
                 publish_every: int, chunk: int, target_sync: int = 0) -> None:
        super().__init__(progress, feed, trainer, target_sync)
        self.ratio, self.publish_every, self.chunk = replay_ratio, publish_every, chunk
        self.unpublished = 0
        """Batches trained since the last publication."""

    def budget(self) -> int:
        """Batches the ratio allows now."""
        p = self.progress
        return max(0, int((self.ratio * p.positions - p.samples) // self.trainer.samples_per_batch))

    def step(self) -> StepResult:
        for seq, ep in self.feed.take(self.feed.page):
            self.progress.count(seq, ep)
        self._maybe_sync()
        batches = min(self.chunk, self.budget(), self.publish_every - self.unpublished)
        if batches < 1:
            return IDLE
        trained = self._trained(self.trainer.train_sampled(batches))
        if trained.samples:
            self.unpublished += batches
        publish = self.unpublished >= self.publish_every
        if publish:
            self.unpublished = 0
        return StepResult(trained, publish)


def make_schedule(kind: str, dqn: bool, progress: Progress, feed: EpisodeFeed, trainer: Trainer, *,
                  episodes_per_update: int, target_sync: int, replay_ratio: float, publish_every: int,
                  chunk: int) -> Schedule:
    """The schedule of `kind` ("thesis" or "continuous") for the agent."""
    if kind == "continuous":
        return ContinuousSchedule(progress, feed, trainer, replay_ratio, publish_every, chunk,
                                  target_sync if dqn else 0)
    if kind != "thesis":
        raise ValueError(f"unknown schedule {kind!r}")
    if dqn:
        return ThesisDQNSchedule(progress, feed, trainer, target_sync)
    return ThesisSchedule(progress, feed, trainer, episodes_per_update)
