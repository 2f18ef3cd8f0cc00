"""TatClient against the real tat-server: controls, seeds, pipelining, independence, --once."""
from __future__ import annotations

import random
import socket
from collections.abc import Callable

import numpy as np
import pytest

from tat.sim.client import ConnectionClosedError, TatClient
from tat.sim.launcher import TatServer
from tat.sim.protocol import INPUT_RESET, INPUT_RESTORE, INPUT_SAVE, Action, Building, building_byte, seed_input

INITIAL_VALID = [0, 1, 2, 3, 4, 5, 8]  # 30 gold at an empty [6, 6]: moves, house (10), wall (20)


def connect(server: TatServer, **kw: object) -> TatClient:
    return TatClient(*server.address, **kw)  # type: ignore[arg-type]


def test_initial_state(server: TatServer) -> None:
    with connect(server) as c:
        assert c.header.max_health == (500.0, 100.0, 500.0, 100.0, 500.0)
        o = c.reset()
        assert (o.reward, o.gold, o.target) == (0.0, 30.0, (6, 6))
        assert not (o.terminal or o.truncated or o.rejected) and o.sparse
        assert o.map[6, 11] == building_byte(Building.MAIN)
        assert np.count_nonzero(o.map) == 1
        assert o.valid_actions == INITIAL_VALID


def test_step_and_clock(server: TatServer) -> None:
    with connect(server) as c:
        c.reset()
        o = c.step(Action.IDLE)
        assert o.reward == 1.0 and o.gold == 33.0 and c.time == 1.0
        o = c.step(Action.X_MINUS)
        assert o.target == (5, 6) and c.time == 2.0
        o = c.step(Action.TURRET)  # 36 gold < 40: rejected, world unchanged
        assert o.rejected and o.reward == 0.0 and o.gold == 36.0 and c.time == 2.0
        o = c.step(Action.HOUSE)
        assert not o.rejected and o.map[5, 6] >> 4 == 0x8 | Building.HOUSE and o.gold == 26.0 + 5.0
        with pytest.raises(ValueError):
            c.step(10)


def test_unknown_inputs_are_rejected(server: TatServer) -> None:
    with connect(server) as c:
        first = c.reset()
        for byte in (10, 31, 0xA2, 0xBF, 0xE0, 0xF3):
            c.send([byte])
            (o,) = c.recv(1)
            assert o.rejected and o.reward == 0.0
            assert o.map.tobytes() == first.map.tobytes()


def test_save_restore(server: TatServer) -> None:
    with connect(server) as c:
        c.reset()
        assert c.restore().rejected  # empty slot
        for a in (Action.IDLE, Action.WALL, Action.Y_PLUS, Action.IDLE):
            c.step(a)
        saved = c.save()
        assert saved.reward == 0.0 and not saved.rejected and c.time == 4.0
        for _ in range(8):
            c.step(Action.IDLE)
        assert c.time == 12.0
        restored = c.restore()
        assert restored.raw == saved.raw and c.time == 4.0
        c.step(Action.IDLE)
        again = c.restore()  # the slot survives a restore
        assert again.raw == saved.raw
        assert c.reset().gold == 30.0 and c.time == 0.0


def _script(seed: int, n: int) -> list[int]:
    """A mixed input sequence: moves, builds, idles and controls."""
    rng = random.Random(seed)
    pool = list(range(10)) + [0] * 6 + [INPUT_SAVE, INPUT_RESTORE]
    return [INPUT_RESET] + [rng.choice(pool) for _ in range(n - 1)]


def test_seed_answers_the_unchanged_state_and_nothing_else(server: TatServer) -> None:
    with connect(server) as c:
        c.reset()
        before = c.step(Action.IDLE)
        # a payload of terminate (0x80) and seed (0xc0) bytes is only a payload
        o = c.seed(0x80C0_8080_C0C0_2080)
        assert not o.rejected and o.reward == 0.0 and o.raw[4:] == before.raw[4:]
        assert c.pending == 0 and c.time == 1.0
        with pytest.raises(ValueError, match="9 bytes"):
            c.send(seed_input(5)[:4])  # cut short: refused before anything is sent
        with pytest.raises(ValueError, match="64-bit"):
            c.seed(1 << 64)
        assert c.pending == 0 and c.step(Action.IDLE).reward == 1.0


def test_a_seed_split_over_writes_is_answered_after_its_last_byte(server: TatServer) -> None:
    with socket.create_connection(server.address, timeout=5.0) as s:
        first = b""
        while len(first) < 23:
            first += s.recv(23 - len(first))
        seed = seed_input(0x1234)
        s.sendall(seed[:3])
        s.settimeout(0.3)
        with pytest.raises(socket.timeout):
            s.recv(1)  # nothing before the ninth byte
        s.settimeout(5.0)
        s.sendall(seed[3:] + b"\x20")
        replies = b""
        while len(replies) < 36:  # the seed's reply and the reset's: the initial state twice
            chunk = s.recv(36 - len(replies))
            assert chunk
            replies += chunk
        assert replies[:18] == replies[18:] and replies[12] == 0x02


def _searched_moves(c: TatClient, actions_rng: random.Random, base: int, moves: int) -> tuple[list[int], list[bytes]]:
    """Moves of a valid random policy, each after a search-like burst (save, random steps,
    restores) and then the seed base + t: (the actions, the replies to them)."""
    actions, replies = [], []
    o = c.reset()
    for t in range(moves):
        if o.terminal or o.truncated:
            break
        c.save()
        for _ in range(3):
            r = c.restore()
            for _ in range(4):
                r = c.step(actions_rng.choice(r.valid_actions)) if r.valid_actions else r
        c.restore()
        c.seed(base + t)
        actions.append(actions_rng.choice(o.valid_actions))
        o = c.step(actions[-1])
        replies.append(o.raw)
    return actions, replies


def test_seeded_moves_replay_on_another_server(start_server: Callable[..., TatServer]) -> None:
    """docs/protocol.md "Seed": the replies of an episode whose every move followed a seed
    come back byte for byte from the seeds and the moves alone, on another server (another
    --seed, another connection) that never searched; without the seeds they do not."""
    base = 0xFEED_0000_0000_0000
    with TatClient(*start_server(seed=1).address) as a:
        actions, replies = _searched_moves(a, random.Random(3), base, 40)
    assert len(actions) > 15  # past t = 5: the waves roam, so the stream matters
    with TatClient(*start_server(seed=2).address) as b:
        b.reset()
        calls = b"".join(seed_input(base + t) + bytes((a_t,)) for t, a_t in enumerate(actions))
        replayed = b.pipeline(calls)
        assert [o.raw for o in replayed[1::2]] == replies
        b.reset()
        unseeded = b.pipeline(bytes(actions))
        assert [o.raw for o in unseeded] != replies


def test_pipelining_matches_one_at_a_time(start_server: Callable[..., TatServer]) -> None:
    inputs = _script(5, 64)
    one = start_server(seed=42)
    many = start_server(seed=42)
    with connect(one) as a, connect(many) as b:
        slow = []
        for byte in inputs:
            a.send([byte])
            slow.append(a.recv(1)[0].raw)
        fast = [o.raw for o in b.pipeline(inputs)]
        assert fast == slow
        assert a.time == b.time
        b.send(inputs[:10])
        assert b.pending == 10
        assert len(b.recv(4)) == 4 and len(b.recv(6)) == 6 and b.pending == 0
        with pytest.raises(ValueError):
            b.recv(1)


def test_long_pipeline_is_chunked(server: TatServer) -> None:
    with connect(server) as c:
        out = c.pipeline([INPUT_RESET] + [Action.X_MINUS, Action.X_PLUS] * 1500)
        assert len(out) == 3001 and out[-1].target == (6, 6)
        # 11-byte groups (no time passes): chunks of 1024 bytes would cut seeds in two but for the client
        group = lambda t: seed_input(0xC0C0 + t) + bytes((INPUT_SAVE, INPUT_RESTORE))  # noqa: E731
        seeded = c.pipeline(bytes((INPUT_RESET,)) + b"".join(group(t) for t in range(300)))
        assert len(seeded) == 901 and not any(o.rejected or o.raw != seeded[0].raw for o in seeded)


def test_clients_are_independent(server: TatServer) -> None:
    with connect(server) as a, connect(server) as b:
        a.reset()
        b.reset()
        for act in (Action.HOUSE, Action.IDLE, Action.IDLE, Action.X_PLUS):
            a.step(act)
        ob = b.step(Action.IDLE)
        assert ob.gold == 33.0 and ob.target == (6, 6) and ob.map[6, 6] == 0
        assert a.last is not None and a.last.map[6, 6] != 0 and a.last.target == (7, 6)
        b.save()
        assert a.restore().rejected  # a's slot is its own


def test_owned_server() -> None:
    with TatClient(seed=3, dt=0.5) as c:
        assert c.server is not None and c.server.running
        o = c.step(Action.IDLE)
        assert o.reward == 0.5 and c.time == 0.5
    assert not c.server.running


def test_once_exits_after_disconnect(start_server: Callable[..., TatServer]) -> None:
    server = start_server(once=True)
    with connect(server) as c:
        c.step(Action.IDLE)
    assert server.wait(timeout=5) == 0


def test_server_gone_raises(start_server: Callable[..., TatServer]) -> None:
    server = start_server()
    c = connect(server, timeout=5.0)
    c.reset()
    server.stop()
    with pytest.raises(ConnectionClosedError, match="closed|failed"):
        for _ in range(3):  # the first write may still succeed into the socket buffer
            c.step(Action.IDLE)
    c.close()
    c.close()  # idempotent


def test_missing_binary_says_how_to_build(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    from tat.sim.launcher import ServerNotFoundError, find_binary

    monkeypatch.setenv("TAT_SERVER", str(tmp_path / "nope"))
    with pytest.raises(ServerNotFoundError, match=r"make -C .*sim"):
        find_binary()
    with pytest.raises(ServerNotFoundError):
        TatClient()


def test_env_var_selects_binary(server_binary, monkeypatch: pytest.MonkeyPatch) -> None:
    from tat.sim.launcher import find_binary

    monkeypatch.setenv("TAT_SERVER", str(server_binary))
    assert find_binary() == server_binary


def test_parse_address() -> None:
    from tat.sim.address import parse_address

    assert parse_address("127.0.0.1:7000") == ("127.0.0.1", 7000)
    assert parse_address(":7000") == ("127.0.0.1", 7000) == parse_address("7000")
    for bad in ("host:", "host:x", "host:70000"):
        with pytest.raises(ValueError):
            parse_address(bad)


def test_clock_on_a_cut_step() -> None:
    """--max-time 2 with dt 0.75: the third step stops at 2 s, and so does the clock."""
    with TatClient(dt=0.75, max_time=2, seed=1) as c:
        rewards = [c.step(Action.IDLE).reward for _ in range(3)]
        assert rewards == [0.75, 0.75, 0.5] and c.last is not None and c.last.truncated
        assert c.time == 2.0
        assert c.step(Action.IDLE).rejected and c.time == 2.0
