"""What the learner asks the replay and what it gets back (the replay's queryables).

    key (tat.bus.session.Keys)        request              reply
    replay/sample             SampleRequest(n, k)  Positions     uniform over the last `window` positions
    replay/transitions        TransitionsRequest   Transitions   uniform over the last 5000 moves (DQN)
    replay/episodes           EpisodesRequest      EpisodeBatch  whole episodes after a sequence number
    replay/returns            ReturnsRequest       Returns       self-play returns per weights version
    replay/positions          StoredPositionsRequest  StoredPositions  positions of seeded episodes, for
                                                   an actor to search again (tat.bus.schemas; reanalyse)

Errors come back as zenoh error replies whose text starts with a reason ("empty: ...",
"bad_request: ..."); `tat.replay.client` turns them into None or `ReplayError`.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from tat.bus.schemas import (
    BOOL,
    F32,
    MAX_MOVES,
    MAX_REWARD,
    MAX_VERSION,
    POLICY_TOL,
    U8,
    Episode,
    Message,
    decode,
    encode,
    read_actions,
    read_bounded,
    read_states,
    state_fields,
)
from tat.bus.wire import MAX_PAYLOAD, Fields, Limits, pack, pack_array
from tat.sim.observation import encode_states
from tat.sim.protocol import N_ACTIONS

I64, F64 = "<i8", "<f8"
MAX_BATCH = 1 << 16
"""Rows of one sample reply."""
MAX_EPISODES = 10_000
"""Episodes of one EpisodesRequest."""


@dataclass(frozen=True, eq=False)
class SampleRequest(Message):
    """Ask for `n` positions drawn uniformly (with replacement) from the replay's window;
    with `bootstrap` = k > 0, also each position's state k moves later and the rewards
    between (Positions.bootstrap), for n-step value targets (LearnerConfig.value_bootstrap)."""

    TAG: ClassVar[str] = "sample_request"
    LIMITS: ClassVar[Limits] = Limits(4096, max_items=16, max_containers=2)
    n: int
    bootstrap: int = 0

    def fields(self) -> dict[str, Any]:
        # sent only when asked for: a replay that predates it still answers plain samples
        return {"n": int(self.n), **({"bootstrap": int(self.bootstrap)} if self.bootstrap else {})}

    @classmethod
    def read(cls, f: Fields) -> SampleRequest:
        return cls(f.int("n", 1, MAX_BATCH), f.int("bootstrap", 1, MAX_MOVES) if f.has("bootstrap") else 0)


@dataclass(frozen=True, eq=False)
class TransitionsRequest(Message):
    """Ask for `n` DQN transitions drawn uniformly from the replay's transition buffer."""

    TAG: ClassVar[str] = "transitions_request"
    LIMITS: ClassVar[Limits] = Limits(4096, max_items=16, max_containers=2)
    n: int

    def fields(self) -> dict[str, Any]:
        return {"n": int(self.n)}

    @classmethod
    def read(cls, f: Fields) -> TransitionsRequest:
        return cls(f.int("n", 1, MAX_BATCH))


@dataclass(frozen=True, eq=False)
class EpisodesRequest(Message):
    """Ask for up to `limit` whole episodes with sequence number > `after`, oldest first."""

    TAG: ClassVar[str] = "episodes_request"
    LIMITS: ClassVar[Limits] = Limits(4096, max_items=16, max_containers=2)
    after: int
    limit: int

    def fields(self) -> dict[str, Any]:
        return {"after": int(self.after), "limit": int(self.limit)}

    @classmethod
    def read(cls, f: Fields) -> EpisodesRequest:
        return cls(f.int("after", 0, MAX_VERSION), f.int("limit", 1, MAX_EPISODES))


MAX_RETURN_ROWS = 100_000
"""Weights versions in one Returns reply."""
MAX_BATCH_ITEMS = 100_000
"""Episodes of one EpisodeBatch."""


@dataclass(frozen=True, eq=False)
class ReturnsRequest(Message):
    """Ask for the self-play returns of every weights version >= `since`."""

    TAG: ClassVar[str] = "returns_request"
    LIMITS: ClassVar[Limits] = Limits(4096, max_items=16, max_containers=2)
    since: int = 0

    def fields(self) -> dict[str, Any]:
        return {"since": int(self.since)}

    @classmethod
    def read(cls, f: Fields) -> ReturnsRequest:
        return cls(f.int("since", 0, MAX_VERSION))


@dataclass(frozen=True, eq=False)
class Returns(Message):
    """Per weights version (ascending), the stored episodes played with it: how many, and
    the mean and standard deviation of their returns (seconds survived, search included)."""

    TAG: ClassVar[str] = "returns"
    versions: np.ndarray
    """int64[n], ascending."""
    episodes: np.ndarray
    """int64[n], each at least 1."""
    mean: np.ndarray
    """float64[n]."""
    std: np.ndarray
    """float64[n]."""

    def __len__(self) -> int:
        return len(self.versions)

    def fields(self) -> dict[str, Any]:
        return {"versions": pack_array(self.versions, I64), "episodes": pack_array(self.episodes, I64),
                "mean": pack_array(self.mean, F64), "std": pack_array(self.std, F64)}

    @classmethod
    def read(cls, f: Fields) -> Returns:
        versions = f.array("versions", I64, (None,))
        n = len(versions)
        if n > MAX_RETURN_ROWS:
            raise f.fail("range", "versions", f"{n} rows > {MAX_RETURN_ROWS}")
        if n and (versions.min() < 0 or np.any(np.diff(versions) <= 0)):
            raise f.fail("range", "versions", "versions must be non-negative and ascending")
        episodes = f.array("episodes", I64, (n,))
        if n and episodes.min() < 1:
            raise f.fail("range", "episodes", "every version has at least one episode")
        mean, std = f.array("mean", F64, (n,)), f.array("std", F64, (n,))
        for name, a in (("mean", mean), ("std", std)):
            if not np.all(np.isfinite(a)) or (n and (a.min() < 0 or a.max() > MAX_REWARD * MAX_MOVES)):
                raise f.fail("range", name, "returns must be finite and in [0, the longest episode]")
        return cls(versions, episodes, mean, std)


@dataclass(frozen=True, eq=False)
class Positions(Message):
    """A batch of training positions (s_t, valid_t, p_t, return-to-go, a_t)."""

    TAG: ClassVar[str] = "positions"
    maps: np.ndarray
    gold: np.ndarray
    target: np.ndarray
    valid: np.ndarray
    policies: np.ndarray
    values: np.ndarray
    """float32[n]: return-to-go in seconds (scale with `tat.net.network.value_target`); the
    n-step target once the learner's ValueBootstrap has formed it."""
    actions: np.ndarray
    window: int
    """Positions the sample was drawn from."""
    root_values: np.ndarray | None = None
    """float32[n]: the search's value of s_t (Episode.root_values), NaN where the episode
    has none; None from a replay that does not send them."""
    bootstrap: Bootstrap | None = None
    """The states k moves later, when the request asked for them (SampleRequest.bootstrap)."""

    def __len__(self) -> int:
        return len(self.maps)

    def value_targets(self, mix: float = 0.0) -> np.ndarray:
        """float32[n]: what the value head learns, in seconds: the return z, or with `mix`
        (LearnerConfig.value_mix) (1 - mix) z + mix q, q the search's root value, where known."""
        if not mix or self.root_values is None:
            return self.values
        q = self.root_values
        return np.where(np.isfinite(q), (1.0 - mix) * self.values + mix * q, self.values).astype(np.float32)

    @classmethod
    def from_episodes(cls, episodes: Sequence[Episode]) -> Positions:
        """Every move's pre-move state of `episodes` (s_0..s_{T-1}), in order: what the
        thesis schedule trains on."""
        if not episodes:
            raise ValueError("no episodes to train on")
        at = [training_moves(e) for e in episodes]  # the fast moves of playout-cap randomisation are left out

        def rows(of: Callable[[Episode], np.ndarray]) -> np.ndarray:
            return np.concatenate([of(e)[t] for e, t in zip(episodes, at)])

        maps = rows(lambda e: e.maps)
        return cls(maps, rows(lambda e: e.gold), rows(lambda e: e.target), rows(lambda e: e.valid),
                   rows(lambda e: e.policies), rows(Episode.returns_to_go), rows(lambda e: e.actions), len(maps),
                   rows(root_values_of))

    def take(self, rows: np.ndarray) -> Positions:
        """The positions at `rows` (a shuffle, a batch)."""
        return replace(self, maps=self.maps[rows], gold=self.gold[rows], target=self.target[rows],
                       valid=self.valid[rows], policies=self.policies[rows], values=self.values[rows],
                       actions=self.actions[rows],
                       root_values=None if self.root_values is None else self.root_values[rows],
                       bootstrap=None if self.bootstrap is None else self.bootstrap.take(rows))

    def features(self) -> np.ndarray:
        return encode_states(self.maps, self.gold, self.target)

    def fields(self) -> dict[str, Any]:
        return {**state_fields(self.maps, self.gold, self.target), "valid": pack_array(self.valid, BOOL),
                "policies": pack_array(self.policies, F32), "values": pack_array(self.values, F32),
                "actions": pack_array(self.actions, U8), "window": int(self.window),
                # sent only when some are known: a reader that predates them is not refused for nothing
                **({} if self.root_values is None or not np.isfinite(self.root_values).any()
                   else {"root_values": pack_array(self.root_values, F32)}),
                **({} if self.bootstrap is None else self.bootstrap.fields())}

    @classmethod
    def read(cls, f: Fields) -> Positions:
        maps, gold, target = read_states(f, None)
        n = len(maps)
        values = read_bounded(f, "values", n, 0.0, MAX_REWARD * MAX_MOVES)
        return cls(maps, gold, target, f.array("valid", BOOL, (n, N_ACTIONS)),
                   read_bounded(f, "policies", n, 0.0, 1.0 + POLICY_TOL, N_ACTIONS),
                   values, read_actions(f, "actions", n),
                   f.int("window", 0, MAX_VERSION), _root_values(f, n) if f.has("root_values") else None,
                   Bootstrap.read(f, values) if f.has("bootstrap_moves") else None)


@dataclass(frozen=True, eq=False)
class Bootstrap:
    """For each position s_t of a sample, s_{t+k} and r_t + ... + r_{t+k-1}, so that the
    learner can form the n-step value target rewards + V(s_{t+k}) with its newest weights
    (the value half of MuZero Reanalyse). Where the main building falls within k moves the
    return is already exact: `rewards` is NaN there and the state a placeholder; an episode
    cut at the time limit within k moves gives its last state s_T and the rewards up to it."""

    moves: int
    """k."""
    maps: np.ndarray
    gold: np.ndarray
    target: np.ndarray
    rewards: np.ndarray
    """float32[n]: the rewards of the k moves from s_t, NaN where t + k reaches the end."""

    @property
    def known(self) -> np.ndarray:
        """bool[n]: the rows with a state to bootstrap from."""
        return np.isfinite(self.rewards)

    def take(self, rows: np.ndarray) -> Bootstrap:
        return Bootstrap(self.moves, self.maps[rows], self.gold[rows], self.target[rows], self.rewards[rows])

    def features(self) -> np.ndarray:
        return encode_states(self.maps, self.gold, self.target)

    def fields(self) -> dict[str, Any]:
        return {"bootstrap_moves": int(self.moves), **state_fields(self.maps, self.gold, self.target, "bootstrap_"),
                "bootstrap_rewards": pack_array(self.rewards, F32)}

    @classmethod
    def read(cls, f: Fields, values: np.ndarray) -> Bootstrap:
        n = len(values)
        moves = f.int("bootstrap_moves", 1, MAX_MOVES)
        maps, gold, target = read_states(f, n, "bootstrap_")
        rewards = f.array("bootstrap_rewards", F32, (n,))
        known = rewards[~np.isnan(rewards)]
        if not np.all(np.isfinite(known) & (known >= 0) & (known <= MAX_REWARD * moves)):
            raise f.fail("range", "bootstrap_rewards", f"values outside [0, {MAX_REWARD} x {moves}] or infinite")
        return cls(moves, maps, gold, target, rewards)


def _root_values(f: Fields, n: int) -> np.ndarray:
    """float32[n] of search values: NaN (unknown) or finite within the longest episode's return."""
    a = f.array("root_values", F32, (n,))
    known = a[~np.isnan(a)]
    if not np.all(np.isfinite(known) & (np.abs(known) <= MAX_REWARD * MAX_MOVES)):
        raise f.fail("range", "root_values", "values beyond the longest episode's return or infinite")
    return a


def training_moves(episode: Episode) -> np.ndarray:
    """int64[P]: the moves of `episode` that are training positions (all but fast ones)."""
    if episode.trained is None:
        return np.arange(episode.moves, dtype=np.int64)
    return np.flatnonzero(episode.trained).astype(np.int64)


def root_values_of(episode: Episode) -> np.ndarray:
    """float32[T]: the episode's search values, NaN where it has none (DQN, older actors)."""
    if episode.root_values is None:
        return np.full(episode.moves, np.nan, np.float32)
    return episode.root_values


@dataclass(frozen=True, eq=False)
class Transitions(Message):
    """A batch of DQN transitions (s, a, r, s', done); `next_valid` masks the max over s'."""

    TAG: ClassVar[str] = "transitions"
    maps: np.ndarray
    gold: np.ndarray
    target: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_maps: np.ndarray
    next_gold: np.ndarray
    next_target: np.ndarray
    next_valid: np.ndarray
    done: np.ndarray
    """bool[n]: s' is terminal (main building fell); False also for time-limit cuts."""

    def fields(self) -> dict[str, Any]:
        return {**state_fields(self.maps, self.gold, self.target),
                **state_fields(self.next_maps, self.next_gold, self.next_target, "next_"),
                "actions": pack_array(self.actions, U8), "rewards": pack_array(self.rewards, F32),
                "next_valid": pack_array(self.next_valid, BOOL), "done": pack_array(self.done, BOOL)}

    @classmethod
    def read(cls, f: Fields) -> Transitions:
        maps, gold, target = read_states(f, None)
        n = len(maps)
        next_maps, next_gold, next_target = read_states(f, n, "next_")
        return cls(maps, gold, target, read_actions(f, "actions", n), read_bounded(f, "rewards", n, 0.0, MAX_REWARD),
                   next_maps, next_gold, next_target, f.array("next_valid", BOOL, (n, N_ACTIONS)),
                   f.array("done", BOOL, (n,)))


@dataclass(frozen=True, eq=False)
class EpisodeBatch(Message):
    """Reply to EpisodesRequest: stored episodes with their sequence numbers, ascending."""

    TAG: ClassVar[str] = "episode_batch"
    LIMITS: ClassVar[Limits] = Limits(MAX_PAYLOAD, max_items=MAX_BATCH_ITEMS, max_containers=MAX_BATCH_ITEMS + 2)
    items: tuple[tuple[int, Episode], ...]
    newest: int
    """Highest sequence number in the store (items may stop earlier: limit or size)."""

    @staticmethod
    def encode_raw(items: Sequence[tuple[int, bytes]], newest: int) -> bytes:
        """Encode from stored episode payloads without decoding them again (the replay's path)."""
        return pack(EpisodeBatch.TAG, {"items": [[seq, raw] for seq, raw in items], "newest": newest})

    def fields(self) -> dict[str, Any]:
        return {"items": [[seq, encode(ep)] for seq, ep in self.items], "newest": self.newest}

    @classmethod
    def read(cls, f: Fields) -> EpisodeBatch:
        items = []
        for i, item in enumerate(f.list("items", MAX_BATCH_ITEMS)):
            if not (isinstance(item, list) and len(item) == 2 and isinstance(item[0], int)
                    and not isinstance(item[0], bool) and isinstance(item[1], bytes)):
                raise f.fail("field_type", "items", f"item {i} is not [seq, episode bytes]")
            items.append((item[0], decode(item[1], Episode)))
        seqs = [s for s, _ in items]
        if any(b <= a for a, b in zip(seqs, seqs[1:])) or (seqs and seqs[0] < 1):
            raise f.fail("inconsistent", "items", "sequence numbers not positive and ascending")
        newest = f.int("newest", 0, MAX_VERSION)
        if seqs and seqs[-1] > newest:
            raise f.fail("inconsistent", "newest", f"{newest} < last item {seqs[-1]}")
        return cls(tuple(items), newest)
