"""The shared vectors of tests/vectors/ (format: tests/vectors/README.md), from the Python side.

- field / encode cases: decode the expected bytes and check every decoded field against what
  the case states (board, health, infected, gold, target, reward, flags), and re-encode them
  with the Python encoder to check the dense/sparse choice byte for byte.
- session cases: replay the inputs against the real tat-server, over a raw socket (the
  server's bytes, nothing in between) and through TatClient one by one and pipelined.
"""
from __future__ import annotations

import json
import math
import socket
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tat.sim.board import BUILDING_CHARS
from tat.sim.client import TatClient
from tat.sim.launcher import TatServer
from tat.sim.protocol import (
    FIELD_BUILDING,
    MAX_HEALTH,
    decode_first_output,
    decode_observation,
    encode_observation,
    infected_byte,
)

VECTORS = Path(__file__).parent / "vectors"
KNOWN_KINDS = ("field", "encode", "session")
IO_TIMEOUT = 5.0


def load(kind: str) -> list[dict[str, Any]]:
    """Every case of every file of that kind (each tagged with its file)."""
    cases = []
    for path in sorted(VECTORS.glob("*.json")):
        data = json.loads(path.read_text())
        if data.get("kind") == kind:
            cases += [dict(case, _file=path.name, _top=data) for case in data["cases"]]
    return cases


def ids(cases: list[dict[str, Any]]) -> list[str]:
    return [f"{c['_file']}:{c['name']}" for c in cases]


def hexbytes(text: str) -> bytes:
    """Hex with insignificant spaces; "" is no bytes."""
    return bytes.fromhex("".join(text.split()))


def expected_field(building: str | None, health: float | None, infected: int) -> int:
    """The field byte by the README's rule, computed independently of the library."""
    if building:
        kind = BUILDING_CHARS.index(building)
        h = min(max(math.ceil(16.0 * health / MAX_HEALTH[kind]) - 1, 0), 15)  # type: ignore[operator]
        return 0x80 | kind << 4 | h
    return min(infected, 127)


def f32(x: float) -> float:
    return struct.unpack(">f", struct.pack(">f", x))[0]


# === Files =============================================================================


def test_vector_files_are_well_formed() -> None:
    files = sorted(VECTORS.glob("*.json"))
    if not files:
        pytest.skip("no vectors yet under tests/vectors/")
    for path in files:
        data = json.loads(path.read_text())
        assert data.get("kind") in KNOWN_KINDS, f"{path.name}: unknown kind {data.get('kind')!r}"
        names = [c["name"] for c in data["cases"]]
        assert len(names) == len(set(names)), f"{path.name}: duplicate case names"


# === field.json =======================================================================

FIELD_CASES = load("field")


@pytest.mark.parametrize("case", FIELD_CASES, ids=ids(FIELD_CASES))
def test_field_vector(case: dict[str, Any]) -> None:
    byte = int(case["byte"], 16)
    assert byte == expected_field(case.get("building"), case.get("health"), case.get("infected", 0))
    # The byte decodes back to what the case describes, through a whole message.
    grid = np.zeros((13, 13), np.uint8)
    grid[0, 0] = byte
    obs = decode_observation(encode_observation(0.0, 0.0, (0, 0), 0, grid))
    got = int(obs.map[0, 0])
    if "building" in case:
        kind = BUILDING_CHARS.index(case["building"])
        n = (got & 0xF) + 1
        assert got & FIELD_BUILDING and (got >> 4) & 7 == kind
        assert (n - 1) / 16 < case["health"] / MAX_HEALTH[kind] <= n / 16 or n == 1
    else:
        assert got == infected_byte(case.get("infected", 0))


# === encode.json ======================================================================

ENCODE_CASES = load("encode")


def case_grid(case: dict[str, Any]) -> np.ndarray:
    """Field bytes [x, y] of the state a case describes."""
    board = case["board"]
    assert len(board) == 13 and all(len(row) == 13 for row in board)
    health = {(h["x"], h["y"]): h["health"] for h in case.get("health", [])}
    added = {(i["x"], i["y"]): i["count"] for i in case.get("infected", [])}
    grid = np.zeros((13, 13), np.uint8)
    for y, row in enumerate(board):
        for x, ch in enumerate(row):
            infected = (int(ch) if ch.isdigit() else 0) + added.get((x, y), 0)
            if ch in BUILDING_CHARS:
                full = MAX_HEALTH[BUILDING_CHARS.index(ch)]
                grid[x, y] = expected_field(ch, health.get((x, y), full), infected)
            else:
                assert ch == "." or ch.isdigit(), f"unknown board character {ch!r}"
                grid[x, y] = expected_field(None, None, infected)
    return grid


@pytest.mark.parametrize("case", ENCODE_CASES, ids=ids(ENCODE_CASES))
def test_encode_vector(case: dict[str, Any]) -> None:
    raw = hexbytes(case["expect"])
    obs = decode_observation(raw)
    assert obs.raw == raw
    assert obs.gold == f32(case["gold"]) and obs.reward == f32(case["reward"])
    assert obs.target == tuple(case["target"])
    flags = case["flags"]
    assert raw[12] == flags
    assert (obs.terminal, obs.sparse, obs.truncated, obs.rejected) == tuple(bool(flags & b) for b in (1, 2, 4, 8))
    grid = case_grid(case)
    assert np.array_equal(obs.map, grid), f"decoded map differs at {np.argwhere(obs.map != grid).tolist()}"
    # Same state through the Python encoder -> the same bytes (dense/sparse choice, order).
    again = encode_observation(
        obs.reward, obs.gold, obs.target, obs.valid, grid,
        terminal=obs.terminal, truncated=obs.truncated, rejected=obs.rejected,
    )
    assert again == raw


# === session.json =====================================================================

SESSION_CASES = load("session")


def test_first_output_vector(server: TatServer) -> None:
    tops = {json.dumps(c["_top"]["first_output"]) for c in SESSION_CASES}
    if not tops:
        pytest.skip("no session vectors yet")
    for top in tops:
        first = hexbytes(json.loads(top))
        h = decode_first_output(first)
        assert h.max_health == MAX_HEALTH and (h.map_size, h.n_actions, h.n_building_types) == (13, 10, 5)
        with socket.create_connection(server.address, timeout=IO_TIMEOUT) as s:
            assert recv_exact(s, len(first)) == first


def recv_exact(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        assert chunk, f"server closed after {len(data)} of {n} bytes"
        data += chunk
    return data


def replay_raw(server: TatServer, case: dict[str, Any], pipelined: bool) -> None:
    """Send the case's inputs over a plain socket and compare every reply byte for byte."""
    steps = case["steps"]
    first = hexbytes(case["_top"]["first_output"])
    with socket.create_connection(server.address, timeout=IO_TIMEOUT) as s:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        assert recv_exact(s, len(first)) == first
        if pipelined:
            s.sendall(b"".join(hexbytes(st["in"]) for st in steps))
        for i, st in enumerate(steps):
            if not pipelined:
                s.sendall(hexbytes(st["in"]))
            want = hexbytes(st["out"])
            if st.get("close"):
                assert i == len(steps) - 1 and want == b""
                assert s.recv(1) == b"", "server replied to terminate / did not close"
                return
            assert recv_exact(s, len(want)) == want, f"step {i} (input {st['in']})"
        s.setblocking(False)
        with pytest.raises(BlockingIOError):
            s.recv(1)  # nothing beyond the replies


@pytest.mark.parametrize("pipelined", [False, True], ids=["one_by_one", "pipelined"])
@pytest.mark.parametrize("case", SESSION_CASES, ids=ids(SESSION_CASES))
def test_session_vector_raw(case: dict[str, Any], pipelined: bool, start_server: Callable[..., TatServer]) -> None:
    server = start_server(dt=case["dt"], max_time=case["max_time"], seed=7)
    replay_raw(server, case, pipelined)


@pytest.mark.parametrize("case", SESSION_CASES, ids=ids(SESSION_CASES))
def test_session_vector_client(case: dict[str, Any], start_server: Callable[..., TatServer]) -> None:
    """Through TatClient: decoded replies keep the exact bytes, one by one and pipelined."""
    server = start_server(dt=case["dt"], max_time=case["max_time"], seed=8)
    steps = [st for st in case["steps"] if not st.get("close")]
    inputs = b"".join(hexbytes(st["in"]) for st in steps)
    wants = [hexbytes(st["out"]) for st in steps]
    with TatClient(*server.address, dt=case["dt"], timeout=IO_TIMEOUT) as a:
        one_by_one = []
        for st in steps:
            a.send(hexbytes(st["in"]))
            one_by_one.append(a.recv(1)[0].raw)
        assert one_by_one == wants
    with TatClient(*server.address, dt=case["dt"], timeout=IO_TIMEOUT) as b:
        assert [o.raw for o in b.pipeline(inputs)] == wants
