"""A rogue peer's messages: what an actor's password lets one send to hurt a run.

Each `Attack` is one message on one key that a correct receiver must refuse in one step,
with the reason it counts (`SchemaError.reason`), and go on. They are the attacks of issue
27, kept as data: the replay's test sends every one at a real replay service, and the chaos
suite's rogue peer (`RoguePeer`, `tat chaos --rogue N`) sends a seeded mix of them during a
whole run.

    attacks(keys, rogue="rogue", victim="actor-0", dt=1.0, max_time=1000.0) -> list[Attack]
"""
from __future__ import annotations

import hashlib
import math
import random
import sqlite3
import time
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import msgpack
import numpy as np
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from tat.bus.schemas import MAX_VERSION, Episode, Metrics, Reanalysed, Weights, encode
from tat.bus.session import Keys
from tat.bus.signing import Signer
from tat.bus.wire import SCHEMA_VERSION

if TYPE_CHECKING:
    import zenoh


@dataclass(frozen=True)
class Attack:
    name: str
    key: str
    payload: bytes
    reason: str
    """What the receiver counts it as (`replay/rejected/<reason>`), "" for a receiver-side check."""


def episode(actor: str, seq: int, moves: int = 8, reward: float = 1.0, episode_id: str | None = None) -> Episode:
    """A valid episode of `moves` idle moves with `reward` per move (seeded by `seq`)."""
    rng = np.random.default_rng(seq)
    n = moves + 1
    valid = np.zeros((n, 10), bool)
    valid[:, 0] = True
    policies = np.zeros((moves, 10), np.float32)
    policies[:, 0] = 1.0
    rewards = np.full(moves, reward, np.float32)
    return Episode(id=episode_id or f"{actor}.rogue.{seq}", actor=actor, agent="expire", weights_version=0,
                   maps=rng.integers(0, 0x80, (n, 13, 13), dtype=np.uint8), gold=np.full(n, 30.0, np.float32),
                   target=np.full((n, 2), 6, np.uint8), valid=valid, actions=np.zeros(moves, np.uint8),
                   policies=policies, rewards=rewards, total_return=float(rewards.astype(np.float64).sum()),
                   terminal=True, created=time.time(), wall_time=0.1, timing={})


def _with(payload: bytes, **fields: object) -> bytes:
    doc = msgpack.unpackb(payload, raw=False)
    doc.update(fields)
    return msgpack.packb(doc, use_bin_type=True)


def attacks(keys: Keys, rogue: str = "rogue", victim: str = "actor-0", dt: float = 1.0,
            max_time: float = 1000.0, seq: int = 0) -> list[Attack]:
    """One of each attack, as `rogue` may send them (its own keys, and a victim's)."""
    mine = keys.trajectory(rogue)
    base = encode(episode(rogue, seq))
    huge_dim = _with(base, actions={"dtype": "|u1", "shape": [0, 2**63], "data": b""})
    cut = math.ceil(max_time / dt)
    return [
        Attack("shape-2**63", mine, huge_dim, "shape"),  # killed the replay before (numpy's ValueError)
        Attack("truncated", mine, base[:-7], "not_msgpack"),
        Attack("bin-key-beside-str", mine, msgpack.packb({"schema": SCHEMA_VERSION, "type": "episode", b"k": 1},
                                                         use_bin_type=True), "field_type"),
        Attack("empty-lists", mine, msgpack.packb([[[]] * 60] * 60), "too_complex"),  # 69 MB of lists per MB before
        Attack("deep-nesting", mine, b"\x91" * 100_000 + b"\xc0", "not_msgpack"),
        Attack("oversized", mine, b"\0" * (cut * 240 + 64 * 1024), "oversized"),
        Attack("not-msgpack", mine, b"\xc1garbage", "not_msgpack"),
        Attack("reward-3600-s", mine, encode(episode(rogue, seq + 1, reward=3600.0)), "reward_range"),
        Attack("past-the-cut", mine, encode(episode(rogue, seq + 2, moves=cut + 2)), "too_long"),  # + 1 is a sliver
        Attack("someone-elses-key", keys.trajectory(victim), encode(episode(rogue, seq + 3)), "actor_mismatch"),
        Attack("reanalysed-not-a-map", keys.reanalysed(rogue), msgpack.packb([1, 2, 3]), "not_a_map"),
        Attack("reanalysed-version-2**53", keys.reanalysed(rogue),
               encode(Reanalysed(rogue, MAX_VERSION, (f"{victim}.nothing.0",), np.zeros(1, np.int32),
                                 np.full((1, 10), 0.1, np.float32), np.zeros(1, np.float32))), ""),
        Attack("metrics-as-the-replay", keys.metrics("actor", rogue),
               encode(Metrics("replay", "0", {"replay/episodes": 1e9}, time.time())), ""),
    ]


def squat(keys: Keys, stored: Episode, seq: int = 0) -> Attack:
    """Another episode under the id of one already stored: refused, the stored one kept."""
    fake = replace(episode(stored.actor, seq + 1000, moves=3), id=stored.id)
    return Attack("squat-stored-id", keys.trajectory(stored.actor), encode(fake), "id_clash")


def forged_weights(keys: Keys, learner: str, fingerprint: str, version: int = MAX_VERSION) -> Attack:
    """Weights with a valid checksum, the real learner's identity and architecture and a far
    version, signed with a key of the rogue's own: on a secure bus the router drops them (an
    actor may not publish weights); a consumer they reach refuses them by their signature."""
    forged = Weights(version, fingerprint, (np.zeros(4, np.float32),), learner=learner, boot=1)
    return Attack("forged-weights-v2**53", keys.weights, encode(Signer(Ed25519PrivateKey.generate()).signed(forged)),
                  "signature")


def stored_sample(store: Path) -> tuple[str, str, bytes] | None:
    """(id, actor, payload) of a random stored episode, read from the replay's SQLite store."""
    try:
        with sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5) as db:
            row = db.execute("SELECT id, actor, payload FROM episodes ORDER BY random() LIMIT 1").fetchone()
    except sqlite3.Error:
        return None
    return None if row is None else (row[0], row[1], bytes(row[2]))


class RoguePeer:
    """The chaos suite's rogue: a session with an actor's password that sends, at seeded
    random moments over `duration_s`, bursts of `burst` attacks drawn from `attacks`, a
    forged weights message, and another episode under the id of one already stored. It
    keeps what it sent (by attack) and the ids it squatted with their stored payload's hash,
    which the books check are unchanged at the end."""

    def __init__(self, session: zenoh.Session, keys: Keys, store: Path, bursts: int, duration_s: float,
                 seed: int, rogue: str = "rogue", victim: str = "actor-0", dt: float = 1.0, max_time: float = 1000.0,
                 burst: int = 8) -> None:
        self.session, self.keys, self.store = session, keys, store
        self.rng = random.Random(seed)
        self.moments = sorted(self.rng.uniform(0, duration_s) for _ in range(bursts))
        self.items = attacks(keys, rogue=rogue, victim=victim, dt=dt, max_time=max_time, seq=seed)
        self.burst = burst
        self.sent: Counter[str] = Counter()
        self.squatted: dict[str, str] = {}
        """Stored episode id -> SHA-256 of its stored payload when it was squatted."""
        self.learner, self.fingerprint = "unknown", "unknown"
        """The learner identity and architecture to forge (`tat chaos` tells it those it sees)."""

    def due(self, elapsed_s: float) -> bool:
        """Whether a burst is due `elapsed_s` after the start (then it is taken off the list)."""
        if self.moments and elapsed_s >= self.moments[0]:
            self.moments.pop(0)
            return True
        return False

    def send_burst(self) -> None:
        batch = [self.rng.choice(self.items) for _ in range(self.burst)]
        batch.append(forged_weights(self.keys, self.learner, self.fingerprint))
        stored = stored_sample(self.store)
        if stored is not None:
            episode_id, actor, payload = stored
            self.squatted.setdefault(episode_id, hashlib.sha256(payload).hexdigest())
            fake = replace(episode(actor, self.rng.randrange(1 << 30), moves=3), id=episode_id)
            batch.append(Attack("squat-stored-id", self.keys.trajectory(actor), encode(fake), "id_clash"))
        for attack in batch:
            try:
                self.session.put(attack.key, attack.payload)
            except Exception:  # the router refuses or is down (a fault of the run): the attack is not sent
                continue
            self.sent[attack.name] += 1

    def altered(self) -> list[str]:
        """Squatted ids whose stored payload is no longer the one they had (must be none)."""
        out = []
        with sqlite3.connect(f"file:{self.store}?mode=ro", uri=True, timeout=5) as db:
            for episode_id, digest in self.squatted.items():
                row = db.execute("SELECT payload FROM episodes WHERE id = ?", (episode_id,)).fetchone()
                if row is None or hashlib.sha256(bytes(row[0])).hexdigest() != digest:
                    out.append(episode_id)
        return out
