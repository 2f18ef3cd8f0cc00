"""The ROLLOUT input (docs/protocol.md) against the real tat-server, through TatClient and raw bytes.

A rollout plays a default policy (0 idle, 1 uniformly random valid) from the current state to
the episode's end on a copy of the world and replies with the current state, unchanged, whose
reward is the return and whose flag O (0x10) is set.
"""
from __future__ import annotations

import statistics
import struct
from collections.abc import Callable

import pytest

from tat.sim.client import TatClient
from tat.sim.launcher import TatServer
from tat.sim.protocol import (
    FLAG_REJECTED,
    FLAG_ROLLOUT,
    INPUT_RESTORE,
    INPUT_SAVE,
    Action,
    Observation,
    RolloutPolicy,
    rollout_input,
)

IDLE_MEAN = 25.72  # docs/benchmarks.md, survival baselines over 1000 episodes
RANDOM_MEAN = 26.27


def connect(server: TatServer, **kw: object) -> TatClient:
    return TatClient(*server.address, **kw)  # type: ignore[arg-type]


def f32(x: float) -> float:
    return struct.unpack(">f", struct.pack(">f", x))[0]


def same_state(reply: Observation, state: Observation) -> bool:
    """The reply's bytes are the state's except the reward and the R/O flags."""
    strip = ~(FLAG_REJECTED | FLAG_ROLLOUT) & 0xFF
    return reply.raw[4:12] == state.raw[4:12] and reply.raw[13:] == state.raw[13:] and (
        reply.raw[12] & strip == state.raw[12] & strip
    )


def test_rollout_reply_is_the_current_state(server: TatServer) -> None:
    with connect(server) as c:
        c.reset()
        for a in (Action.IDLE, Action.WALL, Action.Y_PLUS, Action.HOUSE) + (Action.IDLE,) * 8:
            prev = c.step(a)
        assert not prev.rejected and c.time == 12.0 and prev.map.any()
        for policy in (RolloutPolicy.IDLE, RolloutPolicy.RANDOM, RolloutPolicy.IDLE):
            ret = c.rollout(policy)
            r = c.last
            assert r is not None and r.rollout and not r.rejected and r.reward == ret
            assert r.raw[12] == prev.raw[12] | FLAG_ROLLOUT
            assert same_state(r, prev) and 0 < ret <= 1000 - 12
            assert c.time == 12.0  # the clock does not move
        saved = c.save()  # the save of the state after the rollouts is the state before them
        assert not saved.rollout and same_state(saved, prev) and saved.raw[12] == prev.raw[12]


def test_save_step_rollout_restore(server: TatServer) -> None:
    with connect(server) as c:
        c.reset()
        c.rollout()
        assert c.restore().rejected  # a rollout makes no save
        c.step(Action.IDLE)
        saved = c.save()
        alone = c.step(Action.X_PLUS)  # t < 5: the step needs no randomness, so it is repeatable
        c.step(Action.HOUSE)
        c.rollout(RolloutPolicy.RANDOM)
        assert c.restore().raw == saved.raw and c.time == 1.0
        c.rollout(RolloutPolicy.IDLE)
        c.rollout(RolloutPolicy.RANDOM)
        assert c.step(Action.X_PLUS).raw == alone.raw  # as if no rollout had happened
        assert c.restore().raw == saved.raw


def test_repeated_rollouts_vary_and_average_the_baselines(server: TatServer) -> None:
    with connect(server) as c:
        s0 = c.reset()
        idle = c.rollouts(300, RolloutPolicy.IDLE)
        rand = c.rollouts(300, RolloutPolicy.RANDOM)
        assert c.last is not None and same_state(c.last, s0) and c.time == 0.0
    for returns in (idle, rand):
        assert len(set(returns)) > 100  # the stream runs on: fresh futures each time
        assert all(0 < r < 1000 for r in returns)
    assert statistics.fmean(idle) == pytest.approx(IDLE_MEAN, abs=0.5)
    assert statistics.fmean(rand) == pytest.approx(RANDOM_MEAN, abs=1.0)


def test_unknown_policy_is_rejected(server: TatServer) -> None:
    with connect(server) as c:
        s0 = c.reset()
        for byte in (0xA2, 0xB0, 0xBF):  # policy 31 is 0xBF
            c.send([byte])
            (o,) = c.recv(1)
            assert o.rejected and not o.rollout and o.reward == 0.0
            assert o.raw[4:] == bytes([*s0.raw[4:12], s0.raw[12] | FLAG_REJECTED, *s0.raw[13:]])
        with pytest.raises(ValueError):
            c.rollout(31)
        with pytest.raises(ValueError):
            c.rollouts(3, 2)
        assert c.step(Action.IDLE).reward == 1.0


def test_rollout_of_an_ended_episode_returns_zero(start_server: Callable[..., TatServer]) -> None:
    with connect(start_server(seed=3, max_time=3)) as c:
        c.reset()
        for _ in range(3):
            last = c.step(Action.IDLE)
        assert last.truncated
        for policy in RolloutPolicy:
            assert c.rollout(policy) == 0.0
            assert c.last is not None and c.last.truncated and c.last.rollout and not c.last.rejected
            assert same_state(c.last, last)
    with connect(start_server(seed=3)) as c:  # terminal: the main building fell
        c.reset()
        while not (last := c.step(Action.IDLE)).terminal:
            pass
        assert c.rollout(RolloutPolicy.RANDOM) == 0.0 and c.last is not None and c.last.terminal


def test_idle_rollout_is_the_idle_episode_of_the_same_stream(start_server: Callable[..., TatServer]) -> None:
    """Connection k of a server run has the same stream for the same --seed: a rollout from s0
    on one server returns exactly what stepping idle to the end sums on the other, and the
    stream then runs on from the same point (the next idle episodes are byte-identical)."""

    def idle_episode(c: TatClient) -> list[Observation]:
        out = [c.step(Action.IDLE)]
        while not (out[-1].terminal or out[-1].truncated):
            out.append(c.step(Action.IDLE))
        return out

    for seed in (1, 2, 3):
        with connect(start_server(seed=seed)) as a, connect(start_server(seed=seed)) as b:
            ret = a.rollout(RolloutPolicy.IDLE)
            first = idle_episode(b)
            assert ret == f32(sum(o.reward for o in first)) and first[-1].terminal
            b.reset()
            assert [o.raw for o in idle_episode(a)] == [o.raw for o in idle_episode(b)]


def test_pipelined_rollouts_match_one_by_one(start_server: Callable[..., TatServer]) -> None:
    inputs = [Action.IDLE] * 7 + [rollout_input(1), Action.HOUSE, rollout_input(0), INPUT_SAVE,
                                  rollout_input(1), Action.IDLE, INPUT_RESTORE, rollout_input(0)] * 3
    with connect(start_server(seed=42)) as a, connect(start_server(seed=42)) as b:
        slow = []
        for byte in inputs:
            a.send([byte])
            slow.append(a.recv(1)[0].raw)
        assert [o.raw for o in b.pipeline(inputs)] == slow
        assert a.time == b.time
