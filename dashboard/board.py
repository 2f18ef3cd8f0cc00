"""The dashboard's board view: the newest finished episode, one state at a time.

`EpisodeSource` asks the replay for its newest stored episode (two small queries, only when
the replay's newest sequence number moved); `EpisodeShelf` keeps the last few so that a
page stepping through one keeps it while newer ones arrive, and turns state t into JSON:

    {"t": 12, "time_s": 12.0, "gold": 41.0, "target": [6, 6], "valid": [true, ...],
     "action": 6, "action_name": "turret", "reward": 1.0, "policy": [0.1, ...],
     "buildings": [{"x": 6, "y": 11, "type": "main", "health16": 16}, ...],
     "infected": [{"x": 6, "y": 0, "count": 5}, ...], "infected_total": 5,
     "board": ["......", ...]}

State t is s_t with the move made in it (action a_t, search policy p_t, reward r_t); the
last state s_T has no move (action, reward and policy null). Maps are [x, y]; `board` is
`tat.sim.board`'s 13 ASCII rows, y = 0 (the spawner's row) first.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from typing import TYPE_CHECKING

import numpy as np

from tat.bus.schemas import MAX_VERSION, Episode
from tat.dashboard.series import finite
from tat.sim.board import board_lines, buildings
from tat.sim.protocol import FIELD_BUILDING, Action, Building

if TYPE_CHECKING:
    from tat.replay.client import ReplayClient

log = logging.getLogger(__name__)

ACTION_NAMES = tuple(a.name.lower() for a in Action)
BUILDING_NAMES = tuple(b.name.lower() for b in Building)


class NoSuchEpisode(LookupError):
    """The episode id asked for is not (or no longer) kept."""


class EpisodeSource:
    """The newest finished episode in the replay (None while it has none or is away)."""

    def __init__(self, client: ReplayClient) -> None:
        self.client = client

    def newest(self, known: int, hint: int | None = None) -> tuple[int, Episode] | None:
        """(seq, episode) of the replay's newest episode if its seq is above `known`.

        `hint` is the replay's newest sequence number from its metrics; without one, an
        empty query (after = the largest seq) asks for it.
        """
        newest = hint if hint is not None else self.client.episodes(after=MAX_VERSION, limit=1).newest
        if newest <= known:
            return None
        page = self.client.episodes(after=newest - 1, limit=1)
        return page.items[-1] if page.items else None


class EpisodeShelf:
    """The last `keep` episodes fetched, newest last (thread-safe)."""

    def __init__(self, keep: int = 8) -> None:
        self.keep = keep
        self._lock = threading.Lock()
        self._episodes: OrderedDict[str, tuple[int, Episode, float]] = OrderedDict()
        self.seq = 0
        """Sequence number of the newest episode on the shelf (0: none)."""

    def put(self, seq: int, episode: Episode) -> None:
        with self._lock:
            self._episodes[episode.id] = (seq, episode, time.time())
            self._episodes.move_to_end(episode.id)
            while len(self._episodes) > self.keep:
                self._episodes.popitem(last=False)
            self.seq = max(self.seq, seq)

    def refresh(self, source: EpisodeSource, hint: int | None) -> bool:
        """Fetch the replay's newest episode if it is newer than ours; True if one came."""
        if hint is not None and hint < self.seq:  # a replay with a new store counts from 1 again
            self.seq = 0
        found = source.newest(self.seq, hint)
        if found is None:
            return False
        self.put(*found)
        return True

    def get(self, episode_id: str | None) -> tuple[int, Episode, float] | None:
        """The episode `episode_id` (NoSuchEpisode if not kept), or the newest (None if none)."""
        with self._lock:
            if episode_id is None:
                return next(reversed(self._episodes.values()), None)
            if episode_id not in self._episodes:
                newest = next(reversed(self._episodes), None)
                raise NoSuchEpisode(f"episode {episode_id!r} is not kept any more; the newest is {newest!r}")
            return self._episodes[episode_id]

    def ids(self) -> list[str]:
        with self._lock:
            return list(self._episodes)

    def document(self, episode_id: str | None, step: int | None) -> dict:
        """The /api/episode document: {"episode": header or None, "step": state or None}."""
        found = self.get(episode_id)
        if found is None:
            return {"episode": None, "step": None, "kept": []}
        seq, ep, received = found
        if step is not None and not 0 <= step <= ep.moves:
            raise ValueError(f"step {step} is not in [0, {ep.moves}] for episode {ep.id!r}")
        return {"episode": header(seq, ep, received), "kept": self.ids(),
                "step": None if step is None else state(ep, step)}


def header(seq: int, ep: Episode, received: float) -> dict:
    """What the episode is, without its states."""
    return {"id": ep.id, "seq": seq, "actor": ep.actor, "agent": ep.agent, "weights_version": ep.weights_version,
            "moves": ep.moves, "states": ep.moves + 1, "total_return": finite(ep.total_return),
            "terminal": ep.terminal, "created": ep.created, "received": received, "wall_time_s": finite(ep.wall_time),
            "timing": {k: finite(v) for k, v in ep.timing.items()},
            "actions": ep.actions.tolist()}


def state(ep: Episode, t: int) -> dict:
    """State t of the episode as JSON (see the module doc)."""
    grid = np.asarray(ep.maps[t], dtype=np.uint8)
    move = t < ep.moves
    ys, xs = np.nonzero(((grid & FIELD_BUILDING) == 0).T & (grid > 0).T)  # row-major: y, then x
    infected = [{"x": int(x), "y": int(y), "count": int(grid[x, y])} for x, y in zip(xs, ys)]
    action = int(ep.actions[t]) if move else None
    policy = ep.policies[t] if move else None
    return {
        "t": t, "time_s": finite(float(ep.rewards[:t].astype(np.float64).sum())), "gold": finite(ep.gold[t]),
        "target": [int(v) for v in ep.target[t]], "valid": [bool(v) for v in ep.valid[t]],
        "action": action, "action_name": None if action is None else ACTION_NAMES[action],
        "reward": finite(ep.rewards[t]) if move else None,
        "policy": None if policy is None or not policy.any() else [finite(p, 4) for p in policy],
        "buildings": [{"x": x, "y": y, "type": BUILDING_NAMES[kind], "health16": h}
                      for kind, x, y, h in buildings(grid)],
        "infected": infected, "infected_total": sum(i["count"] for i in infected),
        "board": board_lines(grid),
    }
