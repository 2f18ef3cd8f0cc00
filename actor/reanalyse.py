"""Reanalyse (MuZero Reanalyse, Schrittwieser et al. 2021): stored positions searched again
with the newest weights, their new policy and value targets sent to the replay.

A share of an actor's K game slots (`ActorConfig.reanalyse`) search stored positions
instead of playing: `PositionFeed` keeps a queue of positions filled from the replay
(replay/positions, on its own thread, so a slow or absent replay never stalls the games);
a slot rebuilds one on its own connection from the episode's seed and first t moves
(`rebuild`: one write, and the state reached must be the stored one), then `Reanalysis`
runs one full search from it, its leaves batched with the other slots' like any move's.
The results leave in `Reanalysed` messages (`reanalysed/<actor>`), which the replay puts in
place of the stored targets.

Why a rebuild and not a stored world: the episode's moves were each played after a SEED
input (`Episode.seed`), so its states are a function of the seeds and moves alone
(docs/protocol.md "Seed"); replaying t moves costs the server microseconds each.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from tat.actor.config import SearchConfig
from tat.actor.link import RawOutcome, TatLink
from tat.actor.mcts import Need, Search
from tat.actor.simulator import Environment, Outcome
from tat.bus.schemas import Reanalysed, SchemaError, StoredPositions, StoredPositionsRequest, decode, encode
from tat.bus.session import BusError, Keys, query
from tat.sim.protocol import FLAG_REJECTED, replay_inputs

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Position:
    """Move `move` of stored episode `episode_id`: how to rebuild it and what it must be."""

    episode_id: str
    move: int
    seed: int
    actions: np.ndarray
    """uint8[move]: the episode's moves before this one."""
    map: np.ndarray
    """uint8[13, 13]: the stored state's field bytes, with its gold and target."""
    gold: float
    target: tuple[int, int]


def positions_of(message: StoredPositions) -> list[Position]:
    return [Position(message.episode_ids[i], int(message.moves[i]), message.seeds[i], message.actions_of(i),
                     message.maps[i], float(message.gold[i]), (int(message.target[i][0]), int(message.target[i][1])))
            for i in range(len(message))]


REBUILD_CHUNK = 256
"""Moves replayed per write (~2.6 KB in, ~47 KB out): the server's unread replies stay under
the 64 KiB at which it stops reading, so a long episode cannot jam the connection."""


def rebuild(link: TatLink, position: Position) -> RawOutcome | None:
    """The connection's world set to the position (a reset, then each move after its seed),
    or None when the server rejects a move or reaches another state than the stored one
    (a server of another --dt; another --max-time shows only where it cuts the episode),
    or the position is already over."""
    actions = position.actions.tolist()
    last = b""
    for first in range(0, max(len(actions), 1), REBUILD_CHUNK):
        link.send_call(replay_inputs(position.seed, actions[first : first + REBUILD_CHUNK], first))
        replies = link.recv_all()
        if any(raw[12] & FLAG_REJECTED for raw in replies):
            return None
        last = replies[-1]
    outcome = RawOutcome(last, link.encoder)
    state = outcome.observation
    if (outcome.terminal or not np.array_equal(state.map, position.map) or state.gold != np.float32(position.gold)
            or tuple(state.target) != position.target):
        return None
    return outcome


class Reanalysis:
    """One full search from a rebuilt position, driven like a game (need/feed/incorporate)
    by `tat.actor.selfplay.BatchedSearch`; `result()` once `need()` is None."""

    def __init__(self, link: TatLink, config: SearchConfig, rng: np.random.Generator, position: Position,
                 root: Outcome) -> None:
        # every reanalysis is a training position: a full search (no playout cap)
        self.search = Search(link, replace(config, fast_fraction=0.0), rng)
        self.search.start(root)
        self.position = position
        self.moves = 0

    def need(self) -> Need:
        return self.search.need()

    def feed(self, outcome: Outcome) -> None:
        self.search.feed(outcome)

    def incorporate(self, prior: np.ndarray, value: float) -> None:
        self.search.incorporate(prior, value)

    def result(self) -> tuple[Position, np.ndarray, float]:
        """(the position, its new policy target p_t, the search's value of it)."""
        return self.position, self.search.policy(), self.search.root_value()


class ReanalyseJobs:
    """`BatchedSearch`'s `reanalysis`: slots 0 .. slots-1 search positions from `feed`
    while it has any (others, and those slots when it has none, play episodes)."""

    def __init__(self, feed: PositionFeed, config: SearchConfig, rng: np.random.Generator, slots: int) -> None:
        self.feed, self.config, self.rng, self.slots = feed, config, rng, slots
        self.started = 0
        self.mismatched = 0
        """Positions the server did not rebuild to their stored state (another --dt, --max-time)."""

    def __call__(self, slot: int, env: Environment) -> Reanalysis | None:
        if slot >= self.slots or not isinstance(env, TatLink):
            return None
        while (position := self.feed.take()) is not None:
            root = rebuild(env, position)
            if root is None:
                self.mismatched += 1
                if self.mismatched in (1, 100, 10_000):
                    log.warning("%d stored positions did not rebuild to their stored state (episodes of a server "
                                "with another --dt or --max-time?)", self.mismatched)
                continue
            self.started += 1
            return Reanalysis(env, self.config, np.random.default_rng(self.rng.integers(2**63)), position, root)
        return None


def reanalysed_message(actor: str, weights_version: int,
                       results: list[tuple[Position, np.ndarray, float]]) -> Reanalysed:
    return Reanalysed(actor, int(weights_version), tuple(p.episode_id for p, _, _ in results),
                      np.array([p.move for p, _, _ in results], np.int32),
                      np.stack([policy for _, policy, _ in results]).astype(np.float32),
                      np.array([value for _, _, value in results], np.float32))


class PositionFeed:
    """Positions to search again, fetched from the replay on a thread of their own, `want`
    kept queued. `take()` never waits: None while the replay has none (early in a run, or
    no seeded episodes) or does not answer."""

    def __init__(self, session: zenoh.Session, keys: Keys, want: int, retry_s: float = 2.0,
                 timeout: float = 5.0) -> None:
        self.session, self.keys, self.want = session, keys, want
        self.retry_s, self.timeout = retry_s, timeout
        self._queue: deque[Position] = deque()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="reanalyse-positions", daemon=True)
        self._thread.start()

    def take(self) -> Position | None:
        try:
            position = self._queue.popleft()
        except IndexError:
            return None
        finally:
            if len(self._queue) < self.want:
                self._wake.set()
        return position

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=self.timeout + 1.0)

    def _run(self) -> None:
        told = 0.0
        while not self._stop.is_set():
            missing = self.want - len(self._queue)
            if missing <= 0:
                self._wake.wait(timeout=1.0)
                self._wake.clear()
                continue
            try:
                payload = query(self.session, self.keys.replay_positions, encode(StoredPositionsRequest(missing)),
                                timeout=self.timeout)
                positions = positions_of(decode(payload, StoredPositions))
            except Exception as exc:  # the replay away, a bad reply, zenoh closing: retry, never die
                quiet = isinstance(exc, BusError) and str(exc).startswith("empty:")
                if not quiet and time.monotonic() - told > 60:
                    log.warning("no positions to reanalyse from the replay: %s", exc,
                                exc_info=not isinstance(exc, (BusError, SchemaError)))
                    told = time.monotonic()
                self._stop.wait(self.retry_s)
                continue
            self._queue.extend(positions)
