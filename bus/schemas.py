"""Every message on the bus, as frozen dataclasses with validating msgpack codecs.

    encode(message) -> bytes                      any message below
    decode(payload, Episode, max_size) -> Episode  raises SchemaError(reason, message), nothing else

The envelope and field checks are `tat.bus.wire`'s; this module says what each message holds.
The learner <-> replay queries and replies are in `tat.replay.messages`. Decoded arrays are
read-only views of the payload (no copies).

An episode of T moves carries T+1 *states* s_0..s_T (map field bytes, gold, target, valid
mask; s_T is the state after the last move) and T *moves* (action, search policy, reward).
The final state is what DQN bootstraps from when the episode was cut at the time limit
(terminal=False), and what the (s, a, r, s', done) of the last move needs. The [13,13,8]
network tensor is derived, not sent, and not made here: the schemas carry data, and
`tat.sim.observation.encode_states(maps, gold, target)` makes the tensor of stored states.
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np

from tat.bus.wire import (
    EPISODE_ID,
    MAX_PAYLOAD,
    NAME,
    Fields,
    Limits,
    SchemaError,
    pack,
    pack_array,
    read_array,
    unpack,
)
from tat.sim.protocol import MAP_SIZE, N_ACTIONS, N_BUILDING_TYPES, SEED_LIMIT

U8, F32, BOOL = "|u1", "<f4", "|b1"
AGENTS = ("expi", "expire", "dqn")
MAX_MOVES = 200_000
"""Moves per episode: 1000 s at dt = 0.005 s, and still under MAX_PAYLOAD."""
MAX_REWARD = 3600.0
"""A step's reward is at most its dt in seconds."""
MAX_FIELD_BYTE = 0x80 + (N_BUILDING_TYPES << 4) - 1
"""0xCF: building type 4 (wall) at full health; higher bytes name no building type."""
MAX_VERSION = 1 << 53
FINGERPRINT = re.compile(r"[A-Za-z0-9_.:-]{1,128}")
WEIGHT_DTYPES = ("<f2", "<f4", "<f8", "|i1", "<i2", "<i4", "<i8", "|u1", "|b1")
POLICY_TOL = 1e-3
MAX_ACK_IDS = 4096
MAX_ARRAYS = 512
"""Arrays of one Weights message (ResNet-20's has 109)."""
MAX_WEIGHTS_BYTES = 16 * 1024 * 1024
"""Wire bytes of one Weights message: 14 times ResNet-20's (1.1 MB; every preset's weights
fit, tests/test_network.py), so a larger message is refused unread."""
MAX_METRICS = 1024
"""Values of one Metrics message."""

M = TypeVar("M", bound="Message")
log = logging.getLogger(__name__)

BYTES_PER_MOVE = 240
"""Wire bytes of one move of an Episode, at most: its state (map 169, gold 4, target 2, valid
mask 10) and move (action 1, policy 40, reward 4, root value 4, trained 1), rounded up."""
EPISODE_OVERHEAD = 16 * 1024
"""Wire bytes of an Episode besides its moves: names, numbers, array headers, the timing map."""


def episode_bytes(moves: int) -> int:
    """The largest wire size of an Episode of `moves` moves (so of moves + 1 states)."""
    return BYTES_PER_MOVE * (moves + 1) + EPISODE_OVERHEAD


class Message:
    """Base of the messages: a type tag, field-wise equality that understands arrays."""

    TAG: ClassVar[str]
    LIMITS: ClassVar[Limits] = Limits()
    """What one message of this kind may hold (`tat.bus.wire.Limits`), checked while decoding."""
    __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]
    """Every message is a dataclass; declared here so that `dataclasses.fields(self)` checks."""
    __hash__ = None  # type: ignore[assignment]  # arrays are mutable-typed; no hashing

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self))

    def fields(self) -> dict[str, Any]:
        raise NotImplementedError

    @classmethod
    def read(cls: type[M], f: Fields) -> M:
        raise NotImplementedError


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype \
            and np.array_equal(a, b)
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def encode(message: Message) -> bytes:
    """The wire bytes of `message` (arrays cast to their schema dtypes)."""
    return pack(message.TAG, message.fields())


def decode(payload: bytes | bytearray | memoryview, kind: type[M], max_size: int | None = None) -> M:
    """Validate `payload` as a message of class `kind` within its `LIMITS` (and `max_size`
    bytes), or raise SchemaError with a reason, and never another exception: whatever a peer
    sends, a receiver that catches SchemaError goes on. A decoder's own fault (an exception
    no check foresaw) is refused as reason "decoder_fault" and logged once per kind and
    exception type, with its traceback: the fuzzers (tests/fuzz/) exist to find those."""
    try:
        return decode_strict(payload, kind, max_size)
    except SchemaError:
        raise
    except Exception as exc:
        fault = (kind.TAG, type(exc).__name__)
        if fault not in _FAULTS_TOLD:
            _FAULTS_TOLD.add(fault)
            log.error("decoding a %s raised %s: refused; a check is missing here", kind.TAG, fault[1], exc_info=True)
        raise SchemaError("decoder_fault", f"{kind.TAG}: {type(exc).__name__}: {str(exc)[:200]}") from None


_FAULTS_TOLD: set[tuple[str, str]] = set()


def decode_strict(payload: bytes | bytearray | memoryview, kind: type[M], max_size: int | None = None) -> M:
    """`decode` without its net: raises whatever a decoder's fault raises (what fuzzing runs)."""
    f = unpack(payload, kind.TAG, kind.LIMITS.at_most(max_size))
    message = kind.read(f)
    f.finish()
    return message


# === Field groups ===================================================================

def read_states(f: Fields, n: int | None, prefix: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """maps uint8[n,13,13] (known field bytes), gold float32[n] >= 0, target uint8[n,2] < 13."""
    maps = f.array(prefix + "maps", U8, (n, MAP_SIZE, MAP_SIZE))
    n = len(maps)
    gold = f.array(prefix + "gold", F32, (n,))
    target = f.array(prefix + "target", U8, (n, 2))
    if maps.size and maps.max() > MAX_FIELD_BYTE:
        raise f.fail("range", prefix + "maps", f"field byte {maps.max():#x} names no building type")
    if not np.all(np.isfinite(gold) & (gold >= 0)):
        raise f.fail("range", prefix + "gold", "negative or non-finite gold")
    if target.size and target.max() >= MAP_SIZE:
        raise f.fail("range", prefix + "target", f"coordinate {target.max()} >= {MAP_SIZE}")
    return maps, gold, target


def read_actions(f: Fields, name: str, n: int) -> np.ndarray:
    a = f.array(name, U8, (n,))
    if a.size and a.max() >= N_ACTIONS:
        raise f.fail("range", name, f"action {a.max()} >= {N_ACTIONS}")
    return a


def read_ids(f: Fields, name: str, max_items: int) -> tuple[str, ...]:
    """A list of at most `max_items` episode ids."""
    ids = f.list(name, max_items)
    for i in ids:
        if not isinstance(i, str) or not EPISODE_ID.fullmatch(i):
            raise f.fail("range", name, f"bad episode id {str(i)[:80]!r}")
    return tuple(ids)


def read_bounded(f: Fields, name: str, n: int, lo: float, hi: float, cols: int | None = None) -> np.ndarray:
    """float32 [n] or [n, cols] with every value finite and in [lo, hi]."""
    a = f.array(name, F32, (n,) if cols is None else (n, cols))
    if not np.all(np.isfinite(a) & (a >= lo) & (a <= hi)):
        raise f.fail("range", name, f"values outside [{lo}, {hi}] or non-finite")
    return a


def state_fields(maps: np.ndarray, gold: np.ndarray, target: np.ndarray, prefix: str = "") -> dict[str, Any]:
    return {prefix + "maps": pack_array(maps, U8), prefix + "gold": pack_array(gold, F32),
            prefix + "target": pack_array(target, U8)}


# === Episodes =======================================================================

@dataclass(frozen=True, eq=False)
class Episode(Message):
    """One finished self-play episode of T moves, as an actor sends it to the replay."""

    TAG: ClassVar[str] = "episode"
    LIMITS: ClassVar[Limits] = Limits(episode_bytes(MAX_MOVES), max_items=64, max_containers=64)
    id: str
    """Unique over the run (e.g. `<actor>.<boot>.<seq>`); the replay deduplicates on it."""
    actor: str
    agent: str
    """One of AGENTS: expi, expire, dqn."""
    weights_version: int
    """Version of the weights that played it."""
    maps: np.ndarray
    """uint8[T+1, 13, 13]: field bytes of s_0..s_T, indexed [x, y] as on the wire."""
    gold: np.ndarray
    """float32[T+1]"""
    target: np.ndarray
    """uint8[T+1, 2]: target location (x, y)."""
    valid: np.ndarray
    """bool[T+1, 10]: valid actions of each state."""
    actions: np.ndarray
    """uint8[T]: a_t, valid in s_t."""
    policies: np.ndarray
    """float32[T, 10]: search policy at s_t, 0 on invalid actions; all zeros allowed for dqn."""
    rewards: np.ndarray
    """float32[T]: reward of move t (seconds the main building stood)."""
    total_return: float
    """Sum of the rewards = survival time in seconds."""
    terminal: bool
    """True if the main building fell in s_T; False if the episode was cut (time limit)."""
    created: float
    """Unix time the episode ended."""
    wall_time: float
    """Seconds the actor spent playing it."""
    timing: Mapping[str, float] = field(default_factory=dict)
    """Optional breakdown of wall_time, e.g. {"search_s": .., "network_s": .., "env_s": ..}."""
    root_values: np.ndarray | None = None
    """float32[T]: the search's value of s_t (the root's mean backed-up return, seconds), a
    second value target beside the return (LearnerConfig.value_mix); None for DQN and for
    actors from before it was sent."""
    trained: np.ndarray | None = None
    """bool[T]: the moves that are training positions: full searches, not the fast ones of
    playout-cap randomisation (SearchConfig.fast_fraction); None: every move."""
    seed: int | None = None
    """u64: move t was played right after a SEED input of `move_seed(seed, t)`, so a reset
    and then, move by move, that seed and a_t (`tat.sim.protocol.replay_inputs`) replay
    s_0..s_T byte for byte on any TAT server of the same --dt and --max-time, whatever the
    search drew between the moves (docs/protocol.md "Seed"). None: not replayable (DQN,
    actors from before it was sent)."""

    @property
    def moves(self) -> int:
        return len(self.actions)

    def returns_to_go(self) -> np.ndarray:
        """float32[T]: sum of the rewards from move t to the end (the value target, gamma = 1)."""
        return np.cumsum(self.rewards[::-1].astype(np.float64))[::-1].astype(np.float32)

    def fields(self) -> dict[str, Any]:
        return {
            "id": self.id, "actor": self.actor, "agent": self.agent,
            "weights_version": int(self.weights_version),
            **state_fields(self.maps, self.gold, self.target),
            "valid": pack_array(self.valid, BOOL), "actions": pack_array(self.actions, U8),
            "policies": pack_array(self.policies, F32), "rewards": pack_array(self.rewards, F32),
            "total_return": float(self.total_return), "terminal": bool(self.terminal),
            "created": float(self.created), "wall_time": float(self.wall_time),
            "timing": {k: float(v) for k, v in self.timing.items()},
            **({} if self.root_values is None else {"root_values": pack_array(self.root_values, F32)}),
            **({} if self.trained is None else {"trained": pack_array(self.trained, BOOL)}),
            **({} if self.seed is None else {"seed": int(self.seed)}),
        }

    @classmethod
    def read(cls, f: Fields) -> Episode:
        head: dict[str, Any] = dict(id=f.str("id", EPISODE_ID), actor=f.str("actor", NAME),
                                    agent=f.str("agent", NAME),
                                    weights_version=f.int("weights_version", 0, MAX_VERSION))
        if head["agent"] not in AGENTS:
            raise f.fail("range", "agent", f"{head['agent']!r} not in {AGENTS}")
        actions = f.array("actions", U8, (None,))
        moves = len(actions)
        if not 1 <= moves <= MAX_MOVES:
            raise f.fail("range", "actions", f"{moves} moves not in [1, {MAX_MOVES}]")
        maps, gold, target = read_states(f, moves + 1)
        valid = f.array("valid", BOOL, (moves + 1, N_ACTIONS))
        actions = read_actions(f, "actions", moves)
        rewards = read_bounded(f, "rewards", moves, 0.0, MAX_REWARD)
        policies = read_bounded(f, "policies", moves, 0.0, 1.0 + POLICY_TOL, N_ACTIONS)
        ep = cls(**head, maps=maps, gold=gold, target=target, valid=valid, actions=actions,
                 policies=policies, rewards=rewards, total_return=f.float("total_return", 0.0),
                 terminal=f.bool("terminal"), created=f.float("created", 0.0),
                 wall_time=f.float("wall_time", 0.0), timing=f.floats("timing", 32),
                 root_values=read_bounded(f, "root_values", moves, -MAX_REWARD * MAX_MOVES, MAX_REWARD * MAX_MOVES)
                 if f.has("root_values") else None,  # added later: optional
                 trained=f.array("trained", BOOL, (moves,)) if f.has("trained") else None,
                 seed=f.int("seed", 0, SEED_LIMIT - 1) if f.has("seed") else None)
        _check_episode(ep, f)
        return ep


def mass_on_invalid(policies: np.ndarray, valid: np.ndarray) -> bool:
    """Whether some row of `policies` puts probability on an action `valid` marks invalid."""
    return bool(np.any(policies[~valid] > 1e-6))


def _check_episode(ep: Episode, f: Fields) -> None:
    """Cross-field rules: actions valid, policies on valid actions summing to 1, the return."""
    moves = np.arange(ep.moves)
    if not ep.valid[moves, ep.actions].all():
        t = int(np.flatnonzero(~ep.valid[moves, ep.actions])[0])
        raise f.fail("inconsistent", "actions", f"move {t}: action {ep.actions[t]} is not valid")
    if mass_on_invalid(ep.policies, ep.valid[:-1]):
        raise f.fail("inconsistent", "policies", "probability on an invalid action")
    sums = ep.policies.astype(np.float64).sum(axis=1)
    normal = np.abs(sums - 1.0) <= POLICY_TOL
    if not np.all(normal | ((sums == 0.0) & (ep.agent == "dqn"))):
        raise f.fail("inconsistent", "policies", "a row does not sum to 1")
    total = float(ep.rewards.astype(np.float64).sum())
    if abs(total - ep.total_return) > 1e-4 * max(1.0, total) + 1e-6 * ep.moves:
        raise f.fail("inconsistent", "total_return", f"{ep.total_return} != sum of rewards {total}")


# === Reanalyse: stored positions searched again ======================================

I32 = "<i4"
MAX_REANALYSE = 1024
"""Positions of one StoredPositionsRequest (and of one Reanalysed)."""


def _read_moves(f: Fields, n: int) -> np.ndarray:
    moves = f.array("moves", I32, (n,))
    if moves.size and not (moves.min() >= 0 and moves.max() < MAX_MOVES):
        raise f.fail("range", "moves", f"a move index outside [0, {MAX_MOVES})")
    return moves


@dataclass(frozen=True, eq=False)
class StoredPositionsRequest(Message):
    """An actor asks the replay for `n` stored training positions of seeded episodes, to
    search them again with its newest weights (MuZero Reanalyse)."""

    TAG: ClassVar[str] = "stored_positions_request"
    LIMITS: ClassVar[Limits] = Limits(1024, max_items=16, max_containers=2)
    n: int

    def fields(self) -> dict[str, Any]:
        return {"n": int(self.n)}

    @classmethod
    def read(cls, f: Fields) -> StoredPositionsRequest:
        return cls(f.int("n", 1, MAX_REANALYSE))


@dataclass(frozen=True, eq=False)
class StoredPositions(Message):
    """Positions to search again. Row i is move t = moves[i] of episode episode_ids[i], whose
    seed is seeds[i] (`Episode.seed`): a reset and then the episode's first t moves, each
    after its seed (`tat.sim.protocol.replay_inputs`), rebuild its state s_t, which must
    equal maps/gold/target[i] (a server of another --dt or --max-time would not)."""

    TAG: ClassVar[str] = "stored_positions"
    LIMITS: ClassVar[Limits] = Limits(MAX_PAYLOAD, max_items=MAX_REANALYSE, max_containers=32)
    episode_ids: tuple[str, ...]
    moves: np.ndarray
    """int32[n]: t of each row."""
    seeds: tuple[int, ...]
    """The episodes' seeds, unsigned 64-bit."""
    actions: np.ndarray
    """uint8[sum of moves]: a_0 .. a_{t-1} of row 0, then of row 1, ..."""
    maps: np.ndarray
    """uint8[n, 13, 13]: s_t of each row, with gold and target."""
    gold: np.ndarray
    target: np.ndarray

    def __len__(self) -> int:
        return len(self.episode_ids)

    def actions_of(self, row: int) -> np.ndarray:
        """a_0 .. a_{t-1} of row `row`."""
        start = int(self.moves[:row].sum(dtype=np.int64))
        return self.actions[start : start + int(self.moves[row])]

    def fields(self) -> dict[str, Any]:
        return {"episode_ids": list(self.episode_ids), "moves": pack_array(self.moves, I32),
                "seeds": [int(s) for s in self.seeds], "actions": pack_array(self.actions, U8),
                **state_fields(self.maps, self.gold, self.target)}

    @classmethod
    def read(cls, f: Fields) -> StoredPositions:
        ids = read_ids(f, "episode_ids", MAX_REANALYSE)
        n = len(ids)
        moves = _read_moves(f, n)
        seeds = f.list("seeds", MAX_REANALYSE)
        if len(seeds) != n or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < SEED_LIMIT
                                      for s in seeds):
            raise f.fail("range", "seeds", f"expected {n} unsigned 64-bit seeds")
        actions = read_actions(f, "actions", int(moves.sum(dtype=np.int64)))
        maps, gold, target = read_states(f, n)
        return cls(ids, moves, tuple(seeds), actions, maps, gold, target)


@dataclass(frozen=True, eq=False)
class Reanalysed(Message):
    """New targets of stored positions: the search's policy target (p_t: the visit counts, or the
    Gumbel root's completed-q policy) and root value from
    a search again with weights `weights_version`; the replay puts them in place of the
    targets the episode was stored with (kept in memory: a restart trains on the stored ones
    until positions are searched again)."""

    TAG: ClassVar[str] = "reanalysed"
    LIMITS: ClassVar[Limits] = Limits(256 * 1024, max_items=MAX_REANALYSE, max_containers=16)
    actor: str
    weights_version: int
    episode_ids: tuple[str, ...]
    moves: np.ndarray
    """int32[n]: t of each row."""
    policies: np.ndarray
    """float32[n, 10]: each row sums to 1."""
    root_values: np.ndarray
    """float32[n]: the search's value of s_t, seconds."""

    def __len__(self) -> int:
        return len(self.episode_ids)

    def fields(self) -> dict[str, Any]:
        return {"actor": self.actor, "weights_version": int(self.weights_version),
                "episode_ids": list(self.episode_ids), "moves": pack_array(self.moves, I32),
                "policies": pack_array(self.policies, F32), "root_values": pack_array(self.root_values, F32)}

    @classmethod
    def read(cls, f: Fields) -> Reanalysed:
        actor, version = f.str("actor", NAME), f.int("weights_version", 0, MAX_VERSION)
        ids = read_ids(f, "episode_ids", MAX_REANALYSE)
        n = len(ids)
        moves = _read_moves(f, n)
        policies = read_bounded(f, "policies", n, 0.0, 1.0 + POLICY_TOL, N_ACTIONS)
        if n and not np.all(np.abs(policies.astype(np.float64).sum(axis=1) - 1.0) <= POLICY_TOL):
            raise f.fail("inconsistent", "policies", "a row does not sum to 1")
        values = read_bounded(f, "root_values", n, -MAX_REWARD * MAX_MOVES, MAX_REWARD * MAX_MOVES)
        return cls(actor, version, ids, moves, policies, values)


# === Acknowledgements, weights, metrics, evaluation =================================

@dataclass(frozen=True, eq=False)
class Ack(Message):
    """The replay has durably stored (or already had) these episodes: the actor may forget them."""

    TAG: ClassVar[str] = "ack"
    LIMITS: ClassVar[Limits] = Limits(1 << 20, max_items=MAX_ACK_IDS, max_containers=4)
    actor: str
    episode_ids: tuple[str, ...]
    replay: str
    """Id of the acknowledging replay service."""

    def fields(self) -> dict[str, Any]:
        return {"actor": self.actor, "episode_ids": list(self.episode_ids), "replay": self.replay}

    @classmethod
    def read(cls, f: Fields) -> Ack:
        actor = f.str("actor", NAME)
        return cls(actor, read_ids(f, "episode_ids", MAX_ACK_IDS), f.str("replay", NAME))


@dataclass(frozen=True, eq=False)
class Weights(Message):
    """A snapshot of the network: `tat.net.network.Weights`' fields (convert field-wise) plus
    the learner's progress at the snapshot, who published it, and a checksum of the arrays
    that every decode verifies (a corrupted snapshot is refused, never loaded), signed by the
    learner's key (`tat.bus.signing`: consumers given its public key refuse anything else)."""

    TAG: ClassVar[str] = "weights"
    LIMITS: ClassVar[Limits] = Limits(MAX_WEIGHTS_BYTES, max_items=MAX_ARRAYS, max_containers=2 * MAX_ARRAYS + 4)
    version: int
    fingerprint: str
    """Architecture hash (`tat.net.network.fingerprint`); receivers check it before loading."""
    arrays: tuple[np.ndarray, ...]
    episodes: int = 0
    """Episodes the learner had counted when it took the snapshot (DQN's epsilon of §8.2.1
    is a function of this global episode number)."""
    train_time: float = 0.0
    """The learner's training wall time at the snapshot, in seconds (summed over restarts)."""
    learner: str = "unknown"
    """The learner's identity: one per run, kept in its checkpoint directory, so a restart
    that resumes continues it. Versions are numbered within an identity; receivers follow
    the first identity they see and refuse another's (`tat.net.weights.WeightsFeed`)."""
    boot: int = 0
    """How many times that learner has started (1 at the first start)."""
    signature: bytes | None = None
    """64 bytes: the learner's Ed25519 signature of `checksum()` (`tat.bus.signing`); None:
    unsigned (a learner from before signing). Added later: optional, read only if present."""

    def fields(self) -> dict[str, Any]:
        return {"version": int(self.version), "fingerprint": self.fingerprint,
                "arrays": [pack_array(a) for a in self.arrays], "episodes": int(self.episodes),
                "train_time": float(self.train_time), "learner": self.learner, "boot": int(self.boot),
                "checksum": self.checksum(),
                **({} if self.signature is None else {"signature": bytes(self.signature)})}

    def checksum(self) -> str:
        """BLAKE2b-128 of every field: the numbers and names, then the arrays."""
        head = f"{int(self.version)}|{self.fingerprint}|{int(self.episodes)}|{float(self.train_time)!r}|" \
               f"{self.learner}|{int(self.boot)}"
        return arrays_checksum(self.arrays, head)

    @classmethod
    def read(cls, f: Fields) -> Weights:
        version = f.int("version", 0, MAX_VERSION)
        fingerprint = f.str("fingerprint", FINGERPRINT)
        arrays = []
        for i, v in enumerate(f.list("arrays", MAX_ARRAYS)):
            a = read_array(v, f"weights.arrays[{i}]", WEIGHT_DTYPES)
            if a.dtype.kind == "f" and not np.isfinite(a).all():
                raise f.fail("range", "arrays", f"array {i} has NaN or infinite values")
            arrays.append(a)
        weights = cls(version, fingerprint, tuple(arrays), f.int("episodes", 0, MAX_VERSION),
                      f.float("train_time", 0.0), f.str("learner", NAME), f.int("boot", 0, MAX_VERSION),
                      _read_signature(f) if f.has("signature") else None)  # added later: optional
        if f.str("checksum", CHECKSUM) != weights.checksum():
            raise f.fail("checksum", "checksum",
                         "the fields do not match the checksum (corrupted in transit or on disk)")
        return weights


CHECKSUM = re.compile(r"[0-9a-f]{32}")
SIGNATURE_BYTES = 64
"""An Ed25519 signature."""


def _read_signature(f: Fields) -> bytes:
    v = f.take("signature")
    if not isinstance(v, bytes):
        raise f.fail("field_type", "signature", f"expected bin, got {type(v).__name__}")
    if len(v) != SIGNATURE_BYTES:
        raise f.fail("range", "signature", f"{len(v)} bytes, expected {SIGNATURE_BYTES}")
    return v


def arrays_checksum(arrays: tuple[np.ndarray, ...] | list[np.ndarray], head: str = "") -> str:
    """BLAKE2b-128 over `head`, then every array's dtype, shape and little-endian bytes, in order."""
    h = hashlib.blake2b(digest_size=16)
    h.update(head.encode() + b";")
    for a in arrays:
        a = np.ascontiguousarray(a)
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        h.update(f"{a.dtype.str}{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class Metrics(Message):
    """A component's current measurements; names are slash-namespaced (`replay/episodes`)."""

    TAG: ClassVar[str] = "metrics"
    LIMITS: ClassVar[Limits] = Limits(160 * 1024, max_items=MAX_METRICS, max_containers=4)
    component: str
    id: str
    values: Mapping[str, float]
    """NaN and infinities are allowed: a diverged loss is worth reporting."""
    timestamp: float
    """Unix time of the measurement."""

    def fields(self) -> dict[str, Any]:
        return {"component": self.component, "id": self.id,
                "values": {k: float(v) for k, v in self.values.items()}, "timestamp": float(self.timestamp)}

    @classmethod
    def read(cls, f: Fields) -> Metrics:
        return cls(f.str("component", NAME), f.str("id", NAME), f.floats("values", MAX_METRICS, finite=False),
                   f.float("timestamp", 0.0))


@dataclass(frozen=True, eq=False)
class EvalResult(Message):
    """Greedy evaluation of one weights version."""

    TAG: ClassVar[str] = "eval"
    LIMITS: ClassVar[Limits] = Limits(1024, max_items=16, max_containers=2)
    version: int
    mean_return: float
    """Mean survival time in seconds."""
    episodes: int
    wall_time: float
    """Seconds the evaluation took."""
    train_time: float = 0.0
    """The learner's training wall time when it published this version (Weights.train_time)."""
    std_return: float | None = None
    """Standard deviation of the episodes' returns (for the mean's confidence interval); None
    from an evaluator that did not send it."""

    def fields(self) -> dict[str, Any]:
        return {"version": int(self.version), "mean_return": float(self.mean_return),
                "episodes": int(self.episodes), "wall_time": float(self.wall_time),
                "train_time": float(self.train_time),
                **({} if self.std_return is None else {"std_return": float(self.std_return)})}

    @classmethod
    def read(cls, f: Fields) -> EvalResult:
        return cls(f.int("version", 0, MAX_VERSION), f.float("mean_return", 0.0),
                   f.int("episodes", 1, 10_000_000), f.float("wall_time", 0.0), f.float("train_time", 0.0),
                   f.float("std_return", 0.0) if f.has("std_return") else None)  # added later: optional


__all__ = [
    "AGENTS", "Ack", "Episode", "EvalResult", "MAX_PAYLOAD", "Message", "Metrics", "SchemaError",
    "Weights", "decode", "encode",
]
