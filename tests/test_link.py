"""TatLink, the search's raw-reply connection: same worlds as TatClient, the batch encoder
equal to to_tensor, and the failures (rejection, closed server, silent server) reported."""
from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from tat.actor.link import RawOutcome, TatLink, open_links
from tat.actor.simulator import RESTORE, SAVE, ActionRejected, TatEnvironment
from tat.sim.client import TatClient
from tat.sim.observation import encode_raw, to_batch, to_tensor
from tat.sim.protocol import Building, building_byte, decode_observation, encode_observation, infected_byte


def play(env, steps: int = 40) -> list:
    """Idle through an episode with a save/restore in the middle, resetting at the end."""
    outcomes = [env.reset()]
    for t in range(steps):
        if t == 12:
            outcomes.append(env.save())
        if t == 20:
            outcomes.append(env.restore())
        outcome = env.step(0 if t % 3 else 1 + (t // 3) % 2)  # idle, and left/right moves
        outcomes.append(outcome)
        if outcome.terminal:
            outcomes.append(env.reset())
    return outcomes


def test_link_sees_the_same_world_as_the_client(start_server):
    with TatLink(start_server(seed=9).address) as link:
        mine = play(link)
    client = TatClient(*start_server(seed=9).address)
    try:
        theirs = play(TatEnvironment(client))
    finally:
        client.close()
    assert len(mine) == len(theirs) > 40
    for a, b in zip(mine, theirs):
        assert (a.key, a.reward, a.terminal) == (b.key, b.reward, b.terminal)
        np.testing.assert_array_equal(a.valid, b.valid)
        np.testing.assert_array_equal(a.features(), b.features())


def test_pipelined_calls_answer_with_their_last_reply(server):
    with TatLink(server.address) as link:
        link.reset()
        link.send_call(bytes((SAVE, 0)))
        link.send_call(bytes((RESTORE, 0)))
        first, again = link.recv_call(), link.recv_call()
        assert first.key == again.key  # the restore undid the first idle step's world
        assert first.reward == again.reward == 1.0


def random_grid(rng: np.random.Generator, fields: int) -> np.ndarray:
    grid = np.zeros((13, 13), np.uint8)
    flat = rng.choice(169, size=fields, replace=False)
    for i in flat:
        if rng.random() < 0.3:
            value = building_byte(int(rng.integers(5)), int(rng.integers(1, 17)))
        else:
            value = infected_byte(int(rng.integers(1, 130)))
        grid[i % 13, i // 13] = value
    grid[6, 11] = building_byte(Building.MAIN)
    return grid


def test_batch_encoder_equals_to_tensor_on_sparse_and_dense_maps(server):
    rng = np.random.default_rng(0)
    raws = [encode_observation(1.0, float(rng.integers(0, 300)) + 0.75, tuple(rng.integers(13, size=2)),
                               0x03F2, random_grid(rng, int(n)))
            for n in rng.integers(0, 169, size=60)]
    assert {decode_observation(r).sparse for r in raws} == {True, False}
    with TatLink(server.address) as link:
        raws += [o.raw for o in play(link)]
    expected = to_batch([decode_observation(r) for r in raws])
    np.testing.assert_array_equal(encode_raw(raws), expected)
    outcomes = [RawOutcome(r, to_tensor) for r in raws]
    np.testing.assert_array_equal(RawOutcome.batch_features(outcomes), expected)
    np.testing.assert_array_equal(outcomes[7].features(), expected[7])


def test_rejected_input_raises(server):
    with TatLink(server.address) as link:
        link.reset()
        with pytest.raises(ActionRejected):
            link.step(9)  # nothing to remove at the target


def test_closed_and_silent_servers_are_reported(server):
    link = TatLink(server.address)
    link.reset()
    link.close()
    with pytest.raises(ConnectionError):
        link.step(0)
    with socket.create_server(("127.0.0.1", 0)) as silent:  # answers the header, then nothing
        def greet() -> None:
            peer, _ = silent.accept()
            peer.sendall(bytes((13, 10, 5)) + np.array([500, 100, 500, 100, 500], ">f4").tobytes())
            threading.Event().wait(2.0)
            peer.close()
        threading.Thread(target=greet, daemon=True).start()
        (mute,) = open_links(silent.getsockname(), 1, timeout=0.3)
        with pytest.raises(TimeoutError):
            mute.step(0)
        mute.close()
