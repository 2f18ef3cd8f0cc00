"""The most recent moves in memory, for uniform sampling of positions and transitions.

Moves are numbered globally in arrival order: episode k holds the moves
[start_k, start_k + T_k). Sampling "uniform over the last N moves" draws global indices in
[total - N, total) and finds each one's episode with one searchsorted, so an episode that
straddles the window's edge contributes only its newest moves. Whole episodes are kept
while any of their moves lies in the last `capacity` moves. Only training positions are
numbered: the fast moves of playout-cap randomisation (Episode.trained False) are not
positions of the window at all.

Reanalyse: `stored_positions` hands out positions of seeded episodes for an actor to search
again, and `reanalysed` puts the new policy and root value in place of the stored ones
(each entry keeps its own writable copy of both; the episode as stored is never changed).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from tat.bus.schemas import Episode, Reanalysed, StoredPositions, mass_on_invalid
from tat.replay.messages import Bootstrap, Positions, Transitions, root_values_of, training_moves
from tat.sim.protocol import MAP_SIZE, N_ACTIONS

POSITION_BYTES = 256
"""Bytes a stored position takes in a StoredPositions reply beside its moves (id, state, seed)."""


@dataclass(frozen=True)
class _Entry:
    episode: Episode
    start: int
    """Global index of the episode's first move."""
    values: np.ndarray
    """float32[T] returns-to-go, computed once at arrival."""
    root_values: np.ndarray
    """float32[T] the search's values (NaN where the episode has none); reanalyse rewrites them."""
    moves: np.ndarray
    """int64[P]: the episode's training positions (every move, but for fast ones), ascending."""
    policies: np.ndarray
    """float32[T, A]: the policy targets, the episode's until reanalyse rewrites a row."""
    versions: np.ndarray
    """int64[T]: the weights version each row's targets were searched with."""

    @property
    def end(self) -> int:
        return self.start + len(self.moves)


class MoveWindow:
    """Recent episodes covering at least the last `capacity` moves."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._entries: deque[_Entry] = deque()
        self._by_id: dict[str, _Entry] = {}
        self._total = 0
        self._starts: np.ndarray | None = None  # cache for searchsorted, rebuilt after changes

    @property
    def total(self) -> int:
        """Moves ever added (the global index of the next move)."""
        return self._total

    @property
    def held(self) -> int:
        """Moves currently kept (>= min(capacity, total))."""
        return self._total - self._entries[0].start if self._entries else 0

    def add(self, episode: Episode) -> None:
        entry = _Entry(episode, self._total, episode.returns_to_go(), np.array(root_values_of(episode), np.float32),
                       training_moves(episode), np.array(episode.policies, dtype=np.float32),
                       np.full(episode.moves, episode.weights_version, np.int64))
        if not len(entry.moves):
            return  # fast moves only: nothing to train on
        self._entries.append(entry)
        self._by_id[episode.id] = entry
        self._total += len(entry.moves)
        while self._entries and self._entries[0].end <= self._total - self.capacity:
            old = self._entries.popleft()
            if self._by_id.get(old.episode.id) is old:
                del self._by_id[old.episode.id]
        self._starts = None

    def available(self, last: int) -> int:
        """Moves a sample restricted to the last `last` moves draws from."""
        return min(last, self.held)

    def _draw(self, n: int, last: int, rng: np.random.Generator) -> list[tuple[_Entry, np.ndarray, np.ndarray]]:
        """n uniform moves among the last `last`: (entry, output rows, move indices) groups."""
        if self._starts is None:
            self._starts = np.fromiter((e.start for e in self._entries), dtype=np.int64, count=len(self._entries))
        g = rng.integers(self._total - self.available(last), self._total, size=n)
        which = np.searchsorted(self._starts, g, side="right") - 1
        groups = []
        for k in np.unique(which):
            rows = np.flatnonzero(which == k)
            entry = self._entries[int(k)]
            groups.append((entry, rows, entry.moves[g[rows] - entry.start]))
        return groups

    def sample_positions(self, n: int, last: int, rng: np.random.Generator, bootstrap: int = 0) -> Positions:
        """n positions (s_t, valid_t, p_t, return-to-go_t, a_t) uniform over the last `last`
        moves; with `bootstrap` = k > 0 also s_{t+k} and the rewards of moves t..t+k-1
        (Positions.bootstrap). Where t + k reaches the end of an episode the main building's
        fall ended, the return is exact (NaN rewards); one cut at the time limit bootstraps
        from its last state s_T instead, as DQN's transitions do."""
        if self.held == 0:
            raise LookupError("no positions yet")
        out = _empty_positions(n)
        later = {**_states(n), "rewards": np.full(n, np.nan, np.float32)} if bootstrap else {}
        for entry, rows, t in self._draw(n, last, rng):
            ep = entry.episode
            out["maps"][rows], out["gold"][rows], out["target"][rows] = ep.maps[t], ep.gold[t], ep.target[t]
            out["valid"][rows], out["policies"][rows] = ep.valid[t], entry.policies[t]
            out["values"][rows], out["actions"][rows] = entry.values[t], ep.actions[t]
            out["root_values"][rows] = entry.root_values[t]
            if bootstrap:
                inside = (t + bootstrap < ep.moves) | (not ep.terminal)
                rows, t = rows[inside], t[inside]
                u = np.minimum(t + bootstrap, ep.moves)
                later["maps"][rows], later["gold"][rows], later["target"][rows] = ep.maps[u], ep.gold[u], ep.target[u]
                # the rewards of moves t..u-1: the return from t less the return from u (0 at the end)
                later["rewards"][rows] = entry.values[t] - np.where(u < ep.moves,
                                                                    entry.values[np.minimum(u, ep.moves - 1)], 0.0)
        return Positions(**out, window=self.available(last),
                         bootstrap=Bootstrap(bootstrap, **later) if bootstrap else None)

    def stored_positions(self, n: int, last: int, rng: np.random.Generator,
                         max_bytes: int = 1 << 20) -> StoredPositions:
        """Up to n training positions of seeded episodes (`Episode.seed`), uniform over the
        last `last` moves, to search again; fewer when some drawn fall in unseeded episodes
        or the rows would pass `max_bytes` (each carries the moves before it)."""
        rows: list[tuple[Episode, int]] = []
        size = 0
        for entry, _, t in self._draw(n, last, rng) if self.held else ():
            if entry.episode.seed is None:
                continue
            for move in t.tolist():
                size += move + POSITION_BYTES
                if size > max_bytes:
                    break
                rows.append((entry.episode, move))
        if not rows:
            raise LookupError("no positions of seeded episodes yet")
        return StoredPositions(tuple(ep.id for ep, _ in rows), np.array([t for _, t in rows], np.int32),
                               tuple(int(ep.seed) for ep, _ in rows if ep.seed is not None),
                               np.concatenate([ep.actions[:t] for ep, t in rows]).astype(np.uint8),
                               np.stack([ep.maps[t] for ep, t in rows]),
                               np.array([ep.gold[t] for ep, t in rows], np.float32),
                               np.stack([ep.target[t] for ep, t in rows]))

    def reanalysed(self, message: Reanalysed) -> tuple[int, int]:
        """Put the message's targets in place: (rows applied, rows not: their episode has
        left the window, or their targets were searched with weights older than those in
        place). A row must name a move of the episode and put no probability on an action
        invalid there, else ValueError (nothing of the message is applied)."""
        found = [(self._by_id.get(i), int(t), row) for row, (i, t) in enumerate(zip(message.episode_ids,
                                                                                  message.moves.tolist()))]
        for entry, t, row in found:
            if entry is None:
                continue
            if t >= entry.episode.moves:
                raise ValueError(f"episode {entry.episode.id} has {entry.episode.moves} moves, not a move {t}")
            if mass_on_invalid(message.policies[row : row + 1], entry.episode.valid[t : t + 1]):
                raise ValueError(f"probability on an invalid action of move {t} of {entry.episode.id}")
        applied = 0
        for entry, t, row in found:
            if entry is not None and message.weights_version >= entry.versions[t]:
                entry.policies[t] = message.policies[row]
                entry.root_values[t] = message.root_values[row]
                entry.versions[t] = message.weights_version
                applied += 1
        return applied, len(found) - applied

    def sample_transitions(self, n: int, last: int, rng: np.random.Generator) -> Transitions:
        """n transitions (s_t, a_t, r_t, s_t+1, done) uniform over the last `last` moves."""
        if self.held == 0:
            raise LookupError("no transitions yet")
        out = _empty_transitions(n)
        for entry, rows, t in self._draw(n, last, rng):
            ep = entry.episode
            out["maps"][rows], out["gold"][rows], out["target"][rows] = ep.maps[t], ep.gold[t], ep.target[t]
            out["actions"][rows], out["rewards"][rows] = ep.actions[t], ep.rewards[t]
            out["next_maps"][rows], out["next_gold"][rows] = ep.maps[t + 1], ep.gold[t + 1]
            out["next_target"][rows], out["next_valid"][rows] = ep.target[t + 1], ep.valid[t + 1]
            # Only the last move of an episode that ended by destruction is terminal; a cut
            # at the time limit bootstraps from s_T like any other move.
            out["done"][rows] = ep.terminal & (t == ep.moves - 1)
        return Transitions(**out)


def _states(n: int, prefix: str = "") -> dict[str, np.ndarray]:
    return {prefix + "maps": np.zeros((n, MAP_SIZE, MAP_SIZE), np.uint8), prefix + "gold": np.zeros(n, np.float32),
            prefix + "target": np.zeros((n, 2), np.uint8)}


def _empty_positions(n: int) -> dict[str, np.ndarray]:
    return {**_states(n), "valid": np.zeros((n, N_ACTIONS), bool), "policies": np.zeros((n, N_ACTIONS), np.float32),
            "values": np.zeros(n, np.float32), "actions": np.zeros(n, np.uint8),
            "root_values": np.full(n, np.nan, np.float32)}


def _empty_transitions(n: int) -> dict[str, np.ndarray]:
    return {**_states(n), "actions": np.zeros(n, np.uint8), "rewards": np.zeros(n, np.float32),
            **_states(n, "next_"), "next_valid": np.zeros((n, N_ACTIONS), bool), "done": np.zeros(n, bool)}
