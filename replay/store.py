"""The durable episode store: one SQLite file, WAL journal, synchronous=FULL.

Each episode is one row keyed by its id (UNIQUE, so a resent episode is a no-op) with a
sequence number in arrival order (the learner's cursor) and the validated payload bytes as
they came. `add` inserts a batch in one transaction; when it returns, the commit has been
fsynced, so the caller may acknowledge: a kill -9 afterwards loses nothing. (WAL with
synchronous=FULL syncs the log at every commit; NORMAL would not survive power loss.)

The store belongs to the thread that opened it (sqlite3's default check_same_thread).
"""
from __future__ import annotations

import logging
import sqlite3
import time
from collections.abc import Sequence
from pathlib import Path

from tat.bus.schemas import Episode

log = logging.getLogger(__name__)

CLASH = -1
"""`Store.add`'s answer for an episode whose id is stored with other contents."""

FILENAME = "replay.sqlite3"

SCHEMA = """
CREATE TABLE IF NOT EXISTS episodes (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,  -- arrival order, never reused
    id TEXT NOT NULL UNIQUE,
    actor TEXT NOT NULL,
    agent TEXT NOT NULL,
    weights_version INTEGER NOT NULL,
    moves INTEGER NOT NULL,
    total_return REAL NOT NULL,
    received REAL NOT NULL,                 -- unix time of the commit
    payload BLOB NOT NULL                   -- the Episode message as received
);
"""


def returns_by_version(db: sqlite3.Connection) -> list[tuple[int, int, float, float]]:
    """(weights version, episodes, sum of returns, sum of squared returns) per version, of a
    store's database (the replay's own, or a reader's read-only connection)."""
    return [(int(v), int(n), float(t), float(q)) for v, n, t, q in db.execute(
        "SELECT weights_version, COUNT(*), SUM(total_return), SUM(total_return * total_return) "
        "FROM episodes GROUP BY weights_version")]


class Store:
    """Episodes by id and by sequence number, durable at every `add`."""

    def __init__(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.path = directory / FILENAME
        # isolation_level=None: no implicit transactions; `add` says BEGIN and COMMIT itself.
        self.db = sqlite3.connect(self.path, isolation_level=None)
        mode = self.db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if mode.lower() != "wal":
            raise RuntimeError(f"{self.path}: could not switch to WAL (journal_mode={mode})")
        self.db.execute("PRAGMA synchronous=FULL")
        self.db.executescript(SCHEMA)
        self.episodes, self.moves = self.db.execute(
            "SELECT COUNT(*), COALESCE(SUM(moves), 0) FROM episodes").fetchone()
        self.newest = self.db.execute("SELECT COALESCE(MAX(seq), 0) FROM episodes").fetchone()[0]
        log.info("store %s: %d episodes, %d moves", self.path, self.episodes, self.moves)

    def add(self, batch: Sequence[tuple[Episode, bytes]]) -> list[int | None]:
        """Insert (episode, payload) pairs in one durable transaction.

        Returns the new sequence number of each, None for a copy of an episode already stored
        (also one inside the batch), or CLASH for another episode under a stored id: copies
        are compared byte for byte (a resend is the spooled payload itself), so an id taken
        by someone else's episode is told apart and never acknowledged as stored. On error
        nothing of the batch is stored.
        """
        seqs: list[int | None] = []
        now = time.time()
        self.db.execute("BEGIN IMMEDIATE")
        try:
            for ep, payload in batch:
                # Look first rather than INSERT OR IGNORE, which burns a sequence number per
                # duplicate: without gaps, sequence number k is the k-th episode stored.
                stored = self.db.execute("SELECT payload FROM episodes WHERE id = ?", (ep.id,)).fetchone()
                if stored:
                    seqs.append(None if bytes(stored[0]) == bytes(payload) else CLASH)
                    continue
                cur = self.db.execute(
                    "INSERT INTO episodes (id, actor, agent, weights_version, moves,"
                    " total_return, received, payload) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    (ep.id, ep.actor, ep.agent, ep.weights_version, ep.moves, ep.total_return, now, payload))
                seqs.append(cur.lastrowid)
            self.db.execute("COMMIT")
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        for (ep, _), seq in zip(batch, seqs):
            if seq is not None and seq != CLASH:
                self.episodes += 1
                self.moves += ep.moves
                self.newest = max(self.newest, seq)
        return seqs

    def after(self, seq: int, limit: int, max_bytes: int) -> list[tuple[int, bytes]]:
        """Up to `limit` (seq, payload) with sequence number > `seq`, ascending, whose payloads
        total at most `max_bytes` (but always at least one, so a cursor never gets stuck)."""
        rows = self.db.execute("SELECT seq, payload FROM episodes WHERE seq > ? ORDER BY seq LIMIT ?",
                               (seq, limit))
        out: list[tuple[int, bytes]] = []
        size = 0
        for s, payload in rows:
            size += len(payload)
            if out and size > max_bytes:
                break
            out.append((s, payload))
        return out

    def recent(self, moves: int) -> list[bytes]:
        """Payloads of the newest episodes that together hold >= `moves` moves, oldest first."""
        out: list[bytes] = []
        total = 0
        for n, payload in self.db.execute("SELECT moves, payload FROM episodes ORDER BY seq DESC"):
            if total >= moves:
                break
            out.append(payload)
            total += n
        out.reverse()
        return out

    def returns_by_version(self) -> list[tuple[int, int, float, float]]:
        return returns_by_version(self.db)

    def size_bytes(self) -> float:
        """Bytes on disk: the database and its write-ahead log."""
        total = 0
        for path in (self.path, self.path.with_name(self.path.name + "-wal")):
            try:
                total += path.stat().st_size
            except FileNotFoundError:
                pass
        return float(total)

    def ids(self) -> list[str]:
        """Every stored id in arrival order (for checks and tests)."""
        return [r[0] for r in self.db.execute("SELECT id FROM episodes ORDER BY seq")]

    def close(self) -> None:
        self.db.close()
