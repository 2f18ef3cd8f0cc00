"""The Python side of the TAT wire contract (thesis §6.9, made exact in ../shared/tat-rules.md).

The byte layouts, all multi-byte numbers big-endian::

    first output (23 bytes, once per connection)
      +------+---------+---------+---------------------------------------------+
      | size | actions | btypes  | max health f32 x btypes (main .. wall)      |
      | u8 13| u8 10   | u8 5    | 500, 100, 500, 100, 500                     |
      +------+---------+---------+---------------------------------------------+

    input (1 byte)            bit 7..5 control id (1 reset 2 save 3 restore 4 terminate
      +-----+-------+                  5 rollout)
      | ccc | aaaaa |         bit 4..0 action id 0-9 when the control id is 0,
      +-----+-------+                  rollout policy 0 idle / 1 random when it is 5

    regular output            offset 0   reward f32
      header (13 bytes)              4   gold f32
                                     8   target x u8, 9 target y u8
                                    10   valid mask u16: action a valid <=> bit 9-a set
                                    12   flags u8: bit0 terminal, bit1 sparse,
                                                   bit2 truncated, bit3 rejected,
                                                   bit4 rollout (reward = its return)
      dense map (flags bit1 = 0)    13   169 field bytes, [x, y] at x + 13*y   -> 182 bytes
      sparse map (flags bit1 = 1)   13   count n u16, then n x (field, x, y)   -> 15 + 3n bytes
                                         in increasing x + 13*y, used iff n <= 56

    field byte   1 ttt hhhh   building of type t, health in (h/16, (h+1)/16] of max
                 0 ccccccc    c infected on the field (clipped to 127)

Decoding validates everything the contract pins down, because a single lost or extra byte
desynchronises the stream and everything after it would decode to nonsense: it is far better
to stop at the first wrong byte with a `ProtocolError` that says which rule broke.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

# === Sizes ==========================================================================

MAP_SIZE = 13
"""Edge of the square map; fields are [x, y] with 0 <= x, y < MAP_SIZE."""
N_FIELDS = MAP_SIZE * MAP_SIZE
N_ACTIONS = 10
N_BUILDING_TYPES = 5

FIRST_OUTPUT_LEN = 3 + 4 * N_BUILDING_TYPES  # 23
HEADER_LEN = 13
"""Bytes before the map in every regular output."""
DENSE_LEN = HEADER_LEN + N_FIELDS  # 182
SPARSE_PREFIX_LEN = HEADER_LEN + 2  # 15: header + the u16 count
SPARSE_MAX_FIELDS = N_FIELDS // 3  # 56: sparse iff at most this many non-empty fields
MAX_MESSAGE_LEN = max(DENSE_LEN, SPARSE_PREFIX_LEN + 3 * SPARSE_MAX_FIELDS)  # 183
"""The longest regular output: a sparse map of 56 fields, 183 bytes, one more than dense."""

# === Inputs =========================================================================


class Control(IntEnum):
    """Control ids, the top 3 bits of an input byte (thesis §6.6)."""

    RESET = 1
    SAVE = 2
    RESTORE = 3
    TERMINATE = 4
    ROLLOUT = 5
    """Play a default policy (the low 5 bits) to the episode's end on a copy of the world;
    the reply is the unchanged state whose reward is the return (docs/protocol.md)."""


class RolloutPolicy(IntEnum):
    """The ROLLOUT input's default policies (its low 5 bits); other ids are rejected."""

    IDLE = 0  # action 0, the no-op, every step
    RANDOM = 1  # uniformly among the valid actions, drawn from the connection's stream


class Action(IntEnum):
    """Action ids (thesis Table 6.2); an action id is also its own input byte."""

    IDLE = 0
    X_MINUS = 1  # target x - 1 (left)
    X_PLUS = 2  # target x + 1 (right)
    Y_MINUS = 3  # target y - 1 (up, towards the spawner)
    Y_PLUS = 4  # target y + 1 (down, towards the main building)
    HOUSE = 5
    TURRET = 6
    TESLA = 7
    WALL = 8
    REMOVE = 9


class Building(IntEnum):
    """Building types as encoded in bits 6..4 of a building's field byte."""

    MAIN = 0
    HOUSE = 1
    TURRET = 2
    TESLA = 3
    WALL = 4


CONTROL_SHIFT = 5
ACTION_MASK_BITS = 0x1F
INPUT_RESET = Control.RESET << CONTROL_SHIFT  # 0x20
INPUT_SAVE = Control.SAVE << CONTROL_SHIFT  # 0x40
INPUT_RESTORE = Control.RESTORE << CONTROL_SHIFT  # 0x60
INPUT_TERMINATE = Control.TERMINATE << CONTROL_SHIFT  # 0x80
INPUT_ROLLOUT = Control.ROLLOUT << CONTROL_SHIFT  # 0xA0: ROLLOUT with policy 0 (idle)
N_ROLLOUT_POLICIES = len(RolloutPolicy)

# === Flags and field bytes ==========================================================

FLAG_TERMINAL = 1 << 0
FLAG_SPARSE = 1 << 1
FLAG_TRUNCATED = 1 << 2
FLAG_REJECTED = 1 << 3
FLAG_ROLLOUT = 1 << 4
"""The reply to an accepted ROLLOUT: the current state, its reward the rollout's return."""
FLAGS_KNOWN = FLAG_TERMINAL | FLAG_SPARSE | FLAG_TRUNCATED | FLAG_REJECTED | FLAG_ROLLOUT

FIELD_BUILDING = 0x80
FIELD_TYPE_SHIFT = 4
FIELD_TYPE_BITS = 0x7
FIELD_HEALTH_BITS = 0x0F
FIELD_INFECTED_BITS = 0x7F
MAX_INFECTED = 127

VALID_MASK_BITS = (1 << N_ACTIONS) - 1  # bits 9..0; bits 15..10 must be zero
MAX_HEALTH = (500.0, 100.0, 500.0, 100.0, 500.0)
"""Maximum health per building type (main, house, turret, tesla, wall), rules §Wire format."""

_HEADER = struct.Struct(">ffBBHB")
_COUNT = struct.Struct(">H")
_SHIFTS = np.arange(N_ACTIONS - 1, -1, -1, dtype=np.uint16)  # action a -> bit 9 - a


class ProtocolError(ValueError):
    """Bytes that break the wire contract; the message names the broken rule."""


# === Encoding =======================================================================


def encode_input(action: int | None = None, control: int | None = None) -> bytes:
    """One input byte: exactly one of `action` (0-9) or `control` (1-4)."""
    if (action is None) == (control is None):
        raise ValueError("encode_input needs exactly one of action= or control=")
    if control is not None:
        if not 1 <= int(control) <= 4:
            raise ValueError(f"control id must be 1-4 (reset, save, restore, terminate), got {control}")
        return bytes((int(control) << CONTROL_SHIFT,))
    assert action is not None
    if not 0 <= int(action) < N_ACTIONS:
        raise ValueError(f"action id must be 0-{N_ACTIONS - 1}, got {action}")
    return bytes((int(action),))


def rollout_input(policy: int = RolloutPolicy.IDLE) -> int:
    """The ROLLOUT input byte of a default policy: 0xA0 idle, 0xA1 uniformly random valid."""
    if not 0 <= int(policy) < N_ROLLOUT_POLICIES:
        raise ValueError(f"rollout policy must be 0-{N_ROLLOUT_POLICIES - 1} (idle, random), got {policy}")
    return INPUT_ROLLOUT | int(policy)


# === First output ===================================================================


@dataclass(frozen=True)
class Header:
    """The constants a connection announces once, before any regular output."""

    map_size: int
    n_actions: int
    n_building_types: int
    max_health: tuple[float, ...]
    """Maximum health per building type, index = `Building` id."""


def first_output_length(n_building_types: int) -> int:
    """Length of the first output given its third byte (23 for the 5 building types)."""
    return 3 + 4 * n_building_types


def decode_first_output(data: bytes | bytearray | memoryview) -> Header:
    """Decode the first output and check it describes the world this package understands."""
    data = bytes(data)
    if len(data) < 3:
        raise ProtocolError(f"first output too short: {len(data)} bytes, need at least 3")
    size, actions, btypes = data[0], data[1], data[2]
    want = first_output_length(btypes)
    if len(data) != want:
        raise ProtocolError(f"first output is {len(data)} bytes, {btypes} building types need {want}")
    if (size, actions, btypes) != (MAP_SIZE, N_ACTIONS, N_BUILDING_TYPES):
        raise ProtocolError(
            f"first output announces map {size}, {actions} actions, {btypes} building types; "
            f"this client speaks {MAP_SIZE}, {N_ACTIONS}, {N_BUILDING_TYPES}"
        )
    health = struct.unpack(f">{btypes}f", data[3:])
    if not all(math.isfinite(h) and h > 0 for h in health):
        raise ProtocolError(f"first output has non-positive or non-finite max health {health}")
    return Header(size, actions, btypes, tuple(health))


# === Regular output =================================================================


@dataclass(frozen=True, eq=False)
class Observation:
    """One decoded regular output. Arrays are read-only; `raw` is the exact message.

    Equality and hashing use `raw`: equal bytes are equal states (the sparse order is fixed
    so that this holds), which is what search trees key their chance outcomes on.
    """

    reward: float
    """Simulated seconds the main building stood during the step (0 for controls/rejects);
    for a rollout reply the rollout's return: the seconds it stood from now to the end."""
    gold: float
    target: tuple[int, int]
    """Target location (x, y)."""
    valid: np.ndarray = field(repr=False)
    """bool[10], index = action id."""
    terminal: bool
    sparse: bool
    truncated: bool
    rejected: bool
    map: np.ndarray = field(repr=False)
    """uint8[13, 13] field bytes indexed [x, y]."""
    raw: bytes = field(repr=False)
    rollout: bool = False
    """The reply to a ROLLOUT: the state is the current one, unchanged; `reward` is the return."""

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Observation) and self.raw == other.raw

    def __hash__(self) -> int:
        return hash(self.raw)

    @property
    def valid_actions(self) -> list[int]:
        """Ids of the valid actions, ascending."""
        return np.flatnonzero(self.valid).tolist()


def message_length(buf: bytes | bytearray | memoryview, offset: int = 0) -> int | None:
    """Length of the regular output starting at `offset`, or None if too few bytes to tell.

    Dense messages are known from the flags byte (offset 12), sparse ones need the count too.
    """
    have = len(buf) - offset
    if have < HEADER_LEN:
        return None
    flags = buf[offset + 12]
    if flags & ~FLAGS_KNOWN:
        raise ProtocolError(f"flags byte 0x{flags:02x} sets unknown bits (known: 0x{FLAGS_KNOWN:02x})")
    if not flags & FLAG_SPARSE:
        return DENSE_LEN
    if have < SPARSE_PREFIX_LEN:
        return None
    (count,) = _COUNT.unpack_from(buf, offset + HEADER_LEN)
    if count > SPARSE_MAX_FIELDS:
        raise ProtocolError(f"sparse count {count} > {SPARSE_MAX_FIELDS}: such a map must be dense")
    return SPARSE_PREFIX_LEN + 3 * count


def _field_ok_table() -> np.ndarray:
    """bool[256]: bytes a field may carry (buildings of types 0-4, any infected count)."""
    byte = np.arange(256)
    kind = (byte >> FIELD_TYPE_SHIFT) & FIELD_TYPE_BITS
    return ~((byte & FIELD_BUILDING).astype(bool) & (kind >= N_BUILDING_TYPES))


def _coord_index_table() -> np.ndarray:
    """int16[65536]: field index x + 13y of the little-endian u16 (x | y << 8), -1 off the map.

    Read as little-endian, a triplet's (x, y) bytes become y * 256 + x, so one gather both
    bounds-checks the coordinates and yields the index whose order the sparse rule fixes.
    """
    key = np.arange(1 << 16)
    x, y = key & 0xFF, key >> 8
    return np.where((x < MAP_SIZE) & (y < MAP_SIZE), x + MAP_SIZE * y, -1).astype(np.int16)


_VALID = ((np.arange(VALID_MASK_BITS + 1)[:, None] >> _SHIFTS) & 1).astype(bool)
"""bool[1024, 10]: the valid-action row of every mask, index = action id."""
_VALID.flags.writeable = False
_FIELD_OK = _field_ok_table()
_FIELD_OK_NONEMPTY = _FIELD_OK & (np.arange(256) != 0)
_COORD_INDEX = _coord_index_table()
_TRIPLET = np.dtype([("field", "u1"), ("xy", "<u2")])


def _bad_field(values: np.ndarray, where: str) -> ProtocolError:
    """The error for the first unacceptable field byte in `values`."""
    i = int(np.flatnonzero(~_FIELD_OK_NONEMPTY[values])[0])
    b = int(values[i])
    why = "an empty field (byte 0)" if b == 0 else f"unused building type {(b >> FIELD_TYPE_SHIFT) & FIELD_TYPE_BITS}"
    return ProtocolError(f"{where}: field byte 0x{b:02x} is {why}")


def _decode_sparse(raw: bytes, count: int) -> np.ndarray:
    """Scatter the sparse triplets into a flat 169-byte map, validating order and bounds."""
    flat = np.zeros(N_FIELDS, dtype=np.uint8)
    if count == 0:
        return flat
    trip = np.frombuffer(raw, dtype=_TRIPLET, count=count, offset=SPARSE_PREFIX_LEN)
    values = trip["field"]
    index = _COORD_INDEX[trip["xy"]]
    if index.min() < 0:
        raise ProtocolError(f"sparse map has a coordinate outside 0-{MAP_SIZE - 1}")
    if count > 1 and not (index[1:] > index[:-1]).all():
        raise ProtocolError("sparse triplets are not in strictly increasing field index x + 13*y")
    if not _FIELD_OK_NONEMPTY[values].all():
        raise _bad_field(values, "sparse map")
    flat[index] = values
    return flat


def decode_observation(data: bytes | bytearray | memoryview) -> Observation:
    """Decode exactly one regular output (its length must match what it announces)."""
    raw = bytes(data)
    want = message_length(raw)
    if want is None:
        raise ProtocolError(f"regular output too short: {len(raw)} bytes")
    if len(raw) != want:
        raise ProtocolError(f"regular output is {len(raw)} bytes but announces {want}")
    reward, gold, tx, ty, mask, flags = _HEADER.unpack_from(raw)
    if not (math.isfinite(reward) and math.isfinite(gold)) or reward < 0 or gold < 0:
        raise ProtocolError(f"reward {reward} / gold {gold} must be finite and non-negative")
    if tx >= MAP_SIZE or ty >= MAP_SIZE:
        raise ProtocolError(f"target ({tx}, {ty}) outside the {MAP_SIZE}x{MAP_SIZE} map")
    if mask & ~VALID_MASK_BITS:
        raise ProtocolError(f"valid mask 0x{mask:04x} sets bits above bit {N_ACTIONS - 1}")
    sparse = bool(flags & FLAG_SPARSE)
    if sparse:
        flat = _decode_sparse(raw, (len(raw) - SPARSE_PREFIX_LEN) // 3)
    else:
        flat = np.frombuffer(raw, dtype=np.uint8, count=N_FIELDS, offset=HEADER_LEN)
        if not _FIELD_OK[flat].all():
            raise _bad_field(flat[flat != 0], "dense map")
        if np.count_nonzero(flat) <= SPARSE_MAX_FIELDS:
            raise ProtocolError(f"dense map with <= {SPARSE_MAX_FIELDS} non-empty fields must be sparse")
    grid = flat.reshape(MAP_SIZE, MAP_SIZE).T  # flat[x + 13y] -> grid[x, y]
    grid.flags.writeable = False
    valid = _VALID[mask]  # a read-only row, shared by equal masks
    return Observation(
        reward=reward,
        gold=gold,
        target=(tx, ty),
        valid=valid,
        terminal=bool(flags & FLAG_TERMINAL),
        sparse=sparse,
        truncated=bool(flags & FLAG_TRUNCATED),
        rejected=bool(flags & FLAG_REJECTED),
        map=grid,
        raw=raw,
        rollout=bool(flags & FLAG_ROLLOUT),
    )


# === Building a message (tests, vectors, tools) =====================================


def encode_observation(
    reward: float,
    gold: float,
    target: tuple[int, int],
    valid: np.ndarray | list[bool] | int,
    grid: np.ndarray,
    *,
    terminal: bool = False,
    truncated: bool = False,
    rejected: bool = False,
    rollout: bool = False,
) -> bytes:
    """Build a regular output the way the server must (dense/sparse choice included).

    The server is C; this exists so Python tests and tools can make canonical messages from
    a readable description (e.g. an ASCII board) instead of hand-counting bytes.
    """
    if isinstance(valid, int):
        mask = valid
    else:
        bits = np.asarray(valid, dtype=bool)
        mask = int(np.sum(bits.astype(np.uint16) << _SHIFTS))
    grid = np.asarray(grid, dtype=np.uint8)
    flat = grid.T.reshape(-1)  # grid[x, y] -> flat[x + 13y]
    index = np.flatnonzero(flat)
    flags = (terminal and FLAG_TERMINAL) | (truncated and FLAG_TRUNCATED) | (rejected and FLAG_REJECTED)
    flags |= rollout and FLAG_ROLLOUT
    sparse = len(index) <= SPARSE_MAX_FIELDS
    flags |= FLAG_SPARSE if sparse else 0
    head = _HEADER.pack(reward, gold, target[0], target[1], mask, flags)
    if not sparse:
        return head + flat.tobytes()
    trip = np.stack([flat[index], index % MAP_SIZE, index // MAP_SIZE], axis=1).astype(np.uint8)
    return head + _COUNT.pack(len(index)) + trip.tobytes()


def building_byte(kind: int, sixteenths: int = 16) -> int:
    """Field byte of a building of type `kind` with `sixteenths` (1-16) of its max health."""
    if not 0 <= kind < N_BUILDING_TYPES or not 1 <= sixteenths <= 16:
        raise ValueError(f"building type {kind} / sixteenths {sixteenths} out of range")
    return FIELD_BUILDING | kind << FIELD_TYPE_SHIFT | (sixteenths - 1)


def infected_byte(count: int) -> int:
    """Field byte of `count` infected (clipped to 127 as the server does)."""
    return min(max(int(count), 0), MAX_INFECTED)
