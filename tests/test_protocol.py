"""The Python decoder on hand-made bytes: good messages decode, malformed ones raise ProtocolError."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from support.decoder import Decoder
from support.reference import reference_map
from tat.sim import protocol as p
from tat.sim.observation import encode_raw, to_batch
from tat.sim.protocol import ProtocolError, decode_first_output, decode_observation, encode_input

FIRST = bytes([13, 10, 5]) + struct.pack(">5f", 500, 100, 500, 100, 500)


def header(reward=1.0, gold=30.0, tx=6, ty=6, mask=0b1111111000, flags=0) -> bytes:
    """13 header bytes, packed by hand (not by the code under test)."""
    return struct.pack(">ffBBHB", reward, gold, tx, ty, mask, flags)


def sparse(triplets: list[tuple[int, int, int]], **kw) -> bytes:
    kw["flags"] = kw.get("flags", 0) | 2
    body = b"".join(bytes(t) for t in triplets)
    return header(**kw) + struct.pack(">H", len(triplets)) + body


# --- inputs ---------------------------------------------------------------------------


def test_encode_input() -> None:
    assert [encode_input(action=a) for a in range(10)] == [bytes([a]) for a in range(10)]
    assert encode_input(control=p.Control.RESET) == b"\x20"
    assert encode_input(control=2) == b"\x40"
    assert encode_input(control=3) == b"\x60"
    assert encode_input(control=4) == b"\x80"
    for bad in ({}, {"action": 1, "control": 1}, {"action": 10}, {"action": -1}, {"control": 0}, {"control": 5}):
        with pytest.raises(ValueError):
            encode_input(**bad)


def test_rollout_input() -> None:
    assert p.INPUT_ROLLOUT == 0xA0 and p.Control.ROLLOUT == 5
    assert p.rollout_input() == 0xA0 and p.rollout_input(p.RolloutPolicy.RANDOM) == 0xA1
    for bad in (-1, 2, 31):
        with pytest.raises(ValueError):
            p.rollout_input(bad)


def test_seed_input() -> None:
    assert p.INPUT_SEED == 0xC0 and p.Control.SEED == 6
    assert p.seed_input(0x0102030405060708) == bytes.fromhex("c0 0102030405060708")
    assert p.seed_input(2**64 - 1) == b"\xc0" + b"\xff" * 8
    for bad in (-1, 2**64):
        with pytest.raises(ValueError, match="64-bit"):
            p.seed_input(bad)


def test_input_openings_count_a_seed_as_one_input() -> None:
    assert p.input_openings(b"\x20\x40\x03") == b"\x20\x40\x03"
    # a seed's payload is not read as inputs: 0x80 terminate, 0xc0 another seed
    data = b"\x60" + p.seed_input(0x80C0_0000_0000_C080) + b"\x03" + b"\xdf" + b"\xc0" * 8
    assert p.input_openings(data) == b"\x60\xc0\x03\xdf"
    with pytest.raises(ValueError, match="9 bytes, 3 given"):
        p.input_openings(b"\x00\xc0\x01\x02")


def test_replay_inputs_seed_each_move() -> None:
    assert p.move_seed(5, 3) == 8 and p.move_seed(2**64 - 1, 2) == 1
    inputs = p.replay_inputs(2**64 - 1, [4, 0])
    assert inputs == b"\x20" + p.seed_input(2**64 - 1) + b"\x04" + p.seed_input(0) + b"\x00"
    assert p.input_openings(inputs) == b"\x20\xc0\x04\xc0\x00"


# --- first output ---------------------------------------------------------------------


def test_first_output() -> None:
    h = decode_first_output(FIRST)
    assert (h.map_size, h.n_actions, h.n_building_types) == (13, 10, 5)
    assert h.max_health == (500.0, 100.0, 500.0, 100.0, 500.0)


@pytest.mark.parametrize(
    "data",
    [b"", FIRST[:22], FIRST + b"\0", bytes([12]) + FIRST[1:], bytes([13, 10, 4]) + FIRST[3:19],
     FIRST[:3] + struct.pack(">f", -1) + FIRST[7:], FIRST[:3] + struct.pack(">f", math.nan) + FIRST[7:]],
)
def test_first_output_malformed(data: bytes) -> None:
    with pytest.raises(ProtocolError):
        decode_first_output(data)


# --- regular output -------------------------------------------------------------------


def test_sparse_initial_like_state() -> None:
    """Main building at [6, 11] (0x8F = main, 16/16), 3 infected on [6, 0]."""
    raw = sparse([(3, 6, 0), (0x8F, 6, 11)], reward=0.0, mask=0b1111100000)
    assert len(raw) == 15 + 6
    o = decode_observation(raw)
    assert o.raw == raw and o.sparse and not (o.terminal or o.truncated or o.rejected)
    assert (o.reward, o.gold, o.target) == (0.0, 30.0, (6, 6))
    assert o.valid.dtype == bool and o.valid.shape == (10,)
    assert o.valid_actions == [0, 1, 2, 3, 4]  # bits 9..5 set = actions 0..4
    assert o.map.shape == (13, 13) and o.map.dtype == np.uint8
    assert o.map[6, 11] == 0x8F and o.map[6, 0] == 3
    assert np.count_nonzero(o.map) == 2
    assert not o.map.flags.writeable and not o.valid.flags.writeable


def test_mask_bit_order() -> None:
    """Action a is valid iff bit 9 - a is set: bit 9 = idle, bit 0 = remove."""
    for a in range(10):
        o = decode_observation(sparse([], mask=1 << (9 - a)))
        assert o.valid_actions == [a]


def test_flags() -> None:
    names = ("terminal", "truncated", "rejected", "rollout")
    for bit, name in [(1, "terminal"), (4, "truncated"), (8, "rejected"), (16, "rollout")]:
        o = decode_observation(sparse([], flags=bit))
        assert getattr(o, name)
        assert [k for k in names if getattr(o, k)] == [name]


def test_rollout_flag_round_trip() -> None:
    grid = np.zeros((13, 13), np.uint8)
    grid[6, 11] = p.building_byte(p.Building.MAIN)
    raw = p.encode_observation(25.5, 30.0, (6, 6), 0x3F2, grid, rollout=True)
    assert raw == sparse([(0x8F, 6, 11)], reward=25.5, mask=0x3F2, flags=0x10)
    o = decode_observation(raw)
    assert o.rollout and o.reward == 25.5 and not o.rejected
    assert not decode_observation(p.encode_observation(0, 30.0, (6, 6), 0x3F2, grid)).rollout


def test_dense_indexing() -> None:
    """Field [x, y] is byte x + 13y; 60 non-empty fields force dense."""
    flat = bytearray(169)
    for i in range(60):
        flat[i] = 1 + i % 100  # infected counts
    flat[6 + 13 * 11] = 0xC7  # turret ([6, 11]), 8/16
    flat[12 + 13 * 12] = 127
    raw = header(flags=0) + bytes(flat)
    assert len(raw) == 182
    o = decode_observation(raw)
    assert not o.sparse
    assert o.map[6, 11] == 0xC7 and o.map[12, 12] == 127
    assert o.map[1, 0] == 2 and o.map[0, 1] == flat[13]
    assert np.array_equal(o.map.T.reshape(-1), np.frombuffer(bytes(flat), np.uint8))


def test_equality_is_bytes() -> None:
    a = decode_observation(sparse([(1, 0, 0)]))
    b = decode_observation(sparse([(1, 0, 0)]))
    c = decode_observation(sparse([(2, 0, 0)]))
    assert a == b and hash(a) == hash(b) and a != c
    assert len({a, b, c}) == 2


def test_encode_observation_round_trip() -> None:
    grid = np.zeros((13, 13), np.uint8)
    grid[6, 11] = p.building_byte(p.Building.MAIN)
    grid[3, 4] = p.infected_byte(200)
    raw = p.encode_observation(1.0, 42.5, (2, 3), [True] * 5 + [False] * 5, grid, rejected=True)
    assert raw == sparse([(127, 3, 4), (0x8F, 6, 11)], gold=42.5, tx=2, ty=3, mask=0b1111100000, flags=8)
    o = decode_observation(raw)
    assert o.rejected and o.gold == 42.5 and np.array_equal(o.map, grid)
    full = np.full((13, 13), 5, np.uint8)
    assert len(p.encode_observation(0, 0, (0, 0), 0, full)) == 182


# --- malformed regular output ---------------------------------------------------------

MALFORMED = {
    "too short": header()[:12],
    "dense truncated": header() + bytes(168),
    "dense too long": header() + bytes([1] * 169) + b"\0",
    "unknown flag bit": header(flags=0x20) + bytes([1] * 169),
    "unknown flag bit 7": sparse([], flags=0x80),
    "dense but few fields": header() + bytes(169),
    "sparse count too big": header(flags=2) + struct.pack(">H", 57) + bytes(3 * 57),
    "sparse missing triplet": header(flags=2) + struct.pack(">H", 2) + bytes([1, 0, 0]),
    "sparse x out of range": sparse([(1, 13, 0)]),
    "sparse y out of range": sparse([(1, 0, 13)]),
    "sparse empty field": sparse([(0, 1, 1)]),
    "sparse unordered": sparse([(1, 2, 0), (1, 1, 0)]),
    "sparse duplicate": sparse([(1, 2, 0), (1, 2, 0)]),
    "building type 5": sparse([(0xD0, 0, 0)]),
    "dense building type 7": header() + bytes([0xF0] * 169),
    "target out of map": sparse([], tx=13),
    "mask high bits": sparse([], mask=0x0400),
    "nan reward": sparse([], reward=math.nan),
    "negative gold": sparse([], gold=-1.0),
    "infinite reward": sparse([], reward=math.inf),
    "13 bytes": header(flags=2),
    "14 bytes": header(flags=2) + b"\0",
}


@pytest.mark.parametrize("name", MALFORMED)
def test_malformed(name: str) -> None:
    with pytest.raises(ProtocolError):
        decode_observation(MALFORMED[name])


WELL_FORMED = [sparse([]), sparse([(3, 6, 0), (0x8F, 6, 11)]), header(gold=7.5, tx=0, ty=12) + bytes([1] * 169),
               sparse([(1, 12, 12)], flags=1), sparse([(1, 0, 0), (0xC7, 1, 0)], mask=0x3FF),
               sparse([], reward=-0.0)]
"""Consecutive sparse replies whose indices go down from one reply to the next (12 + 13*12,
then 0): each is in order, so the batch is too; and a reward of -0.0, which is not negative."""


@pytest.mark.parametrize("name", MALFORMED)
def test_malformed_in_a_batch_names_the_reply(name: str) -> None:
    """The batched decode (the search's leaves, `encode_raw`) rejects all that the one-reply
    decode rejects and says which reply of the batch broke the rule."""
    batch = WELL_FORMED + [MALFORMED[name]] + WELL_FORMED
    with pytest.raises(ProtocolError, match=f"^reply {len(WELL_FORMED)} of {len(batch)}: "):
        p.decode_replies(batch)
    with pytest.raises(ProtocolError):
        encode_raw(batch)
    with pytest.raises(ProtocolError) as one:
        p.decode_replies([MALFORMED[name]])
    assert not str(one.value).startswith("reply ")  # a single reply is not numbered


@settings(max_examples=400, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(WELL_FORMED + list(MALFORMED.values())), st.integers(0, 190),
                          st.integers(0, 255), st.sampled_from(["overwrite", "cut", "append"])),
                min_size=1, max_size=6))
def test_the_batch_decode_agrees_with_a_plain_reading_of_the_contract(
        picks: list[tuple[bytes, int, int, str]]) -> None:
    """Replies with one byte overwritten, cut at a position or one byte longer: the batch
    decodes iff the byte-by-byte reference (tests/support/reference.py) accepts every reply,
    to the same maps; else it names a reply the reference rejects."""
    batch = []
    for base, position, byte, how in picks:
        changed = bytearray(base)
        if how == "overwrite" and position < len(changed):
            changed[position] = byte
        elif how == "cut":
            del changed[position:]
        elif how == "append":
            changed.append(byte)
        batch.append(bytes(changed))
    expected = [reference_map(raw) for raw in batch]
    if all(m is not None for m in expected):
        maps = p.decode_replies(batch).maps
        assert maps.tolist() == expected
        return
    with pytest.raises(ProtocolError) as error:
        p.decode_replies(batch)
    named = 0 if len(batch) == 1 else int(str(error.value).split()[1])
    assert expected[named] is None


def test_a_batch_wider_than_int16_rows() -> None:
    """Row offsets of 194 x 169 and more: each map lands in its own row, order still checked."""
    batch = [sparse([])] * 300 + [sparse([(7, 12, 12)]), sparse([(5, 0, 0), (6, 1, 0)])]
    maps = p.decode_replies(batch).maps
    assert maps[300, 12 + 13 * 12] == 7 and maps[301, :2].tolist() == [5, 6] and np.count_nonzero(maps) == 3
    with pytest.raises(ProtocolError, match="^reply 301 of 302: sparse triplets are not in strictly"):
        p.decode_replies(batch[:301] + [sparse([(5, 1, 0), (6, 0, 0)])])


def test_batch_decodes_as_one_by_one() -> None:
    replies = p.decode_replies(WELL_FORMED)
    assert replies.maps.shape == (len(WELL_FORMED), 169) and replies.grids.shape == (len(WELL_FORMED), 13, 13)
    for raw, grid, head in zip(WELL_FORMED, replies.grids, replies.heads):
        o = decode_observation(raw)
        assert np.array_equal(grid, o.map)
        assert ((float(head["reward"]), float(head["gold"]), tuple(head["target"].tolist()))
                == (o.reward, o.gold, o.target))
        assert o.valid_actions == [a for a in range(10) if int(head["valid"]) >> (9 - a) & 1]
        assert bool(head["flags"] & 2) == o.sparse
    np.testing.assert_array_equal(encode_raw(WELL_FORMED), to_batch([decode_observation(r) for r in WELL_FORMED]))
    assert p.decode_replies([]).maps.shape == (0, 169) and p.decode_replies([]).heads.shape == (0,)


# --- incremental decoding -------------------------------------------------------------


def test_message_length_needs_flags_then_count() -> None:
    dense = header() + bytes([1] * 169)
    sp = sparse([(1, 0, 0), (2, 1, 0)])
    for n in range(13):
        assert p.message_length(dense[:n]) is None
    assert p.message_length(dense[:13]) == 182
    assert p.message_length(sp[:13]) is None and p.message_length(sp[:14]) is None
    assert p.message_length(sp[:15]) == 21
    assert p.message_length(b"xx" + sp, offset=2) == 21


def test_decoder_byte_by_byte() -> None:
    """A stream of mixed messages fed one byte at a time decodes to the same messages."""
    msgs = [header() + bytes([1] * 169), sparse([]), sparse([(5, 12, 12)], flags=1), header(gold=7) + bytes([2] * 169)]
    stream = b"".join(msgs)
    dec = Decoder()
    out = []
    for i in range(len(stream)):
        dec.feed(stream[i : i + 1])
        out.extend(dec)
    assert [o.raw for o in out] == msgs and dec.buffered == 0
    dec.feed(stream)
    assert [o.raw for o in dec] == msgs
