"""n-step value targets from the newest published weights (LearnerConfig.value_bootstrap):
the replay's window sends each sampled position's state k moves later and the rewards
between, the message carries them, and the learner's ValueBootstrap turns them into
rewards + V(s_{t+k}) where the episode goes on k moves and keeps the return elsewhere."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from support.bus import make_episode
from tat.bus.schemas import SchemaError, decode, encode
from tat.learner.config import LearnerConfig
from tat.replay.messages import Positions, SampleRequest
from tat.replay.window import MoveWindow


def _rising_rewards(ep, moves: int):  # type: ignore[no-untyped-def]
    """Rewards 1, 2, 3, ... so that every sum of consecutive ones names where it starts."""
    return dataclasses.replace(ep, rewards=np.arange(1, moves + 1, dtype=np.float32))


def test_the_window_sends_the_state_k_moves_later_and_the_rewards_between() -> None:
    moves, k = 6, 2
    ep = _rising_rewards(make_episode("b", 1, moves=moves), moves)
    window = MoveWindow(1000)
    window.add(ep)
    batch = window.sample_positions(300, 1000, np.random.default_rng(0), bootstrap=k)
    assert batch.bootstrap is not None and batch.bootstrap.moves == k
    returns = ep.returns_to_go()
    t = np.array([int(np.flatnonzero(returns == v)[0]) for v in batch.values])  # each row's move
    assert set(t.tolist()) == set(range(moves))  # 300 draws reach every move
    inside = t + k < moves
    np.testing.assert_array_equal(batch.bootstrap.known, inside)
    later = t[inside] + k
    np.testing.assert_array_equal(batch.bootstrap.maps[inside], ep.maps[later])
    np.testing.assert_array_equal(batch.bootstrap.gold[inside], ep.gold[later])
    np.testing.assert_array_equal(batch.bootstrap.target[inside], ep.target[later])
    np.testing.assert_allclose(batch.bootstrap.rewards[inside], (t[inside] + 1) + (t[inside] + 2))  # r_t + r_t+1
    assert window.sample_positions(8, 1000, np.random.default_rng(0)).bootstrap is None  # not asked: not sent


def test_bootstrap_states_survive_the_wire_and_bad_ones_are_refused() -> None:
    window = MoveWindow(1000)
    window.add(make_episode("b", 2, moves=5))
    batch = window.sample_positions(40, 1000, np.random.default_rng(1), bootstrap=3)
    got = decode(encode(batch), Positions)
    assert got.bootstrap is not None and got.bootstrap.moves == 3
    for name in ("maps", "gold", "target", "rewards"):
        assert getattr(got.bootstrap, name).tobytes() == getattr(batch.bootstrap, name).tobytes(), name  # NaN too
    part = got.take(np.arange(5))
    assert part.bootstrap is not None and len(part.bootstrap.rewards) == 5
    assert batch.bootstrap is not None
    for bad in (np.full(40, -1.0), np.full(40, np.inf), np.full(40, 1e9)):
        broken = dataclasses.replace(batch, bootstrap=dataclasses.replace(batch.bootstrap, rewards=bad.astype(np.float32)))
        with pytest.raises(SchemaError, match="bootstrap_rewards"):
            decode(encode(broken), Positions)
    maps = batch.bootstrap.maps.copy()
    maps[0, 0, 0] = 0xFF
    with pytest.raises(SchemaError, match="bootstrap_maps"):
        decode(encode(dataclasses.replace(batch, bootstrap=dataclasses.replace(batch.bootstrap, maps=maps))), Positions)


def test_a_sample_request_asks_for_bootstrap_states_only_when_it_wants_them() -> None:
    assert decode(encode(SampleRequest(8)), SampleRequest).bootstrap == 0
    assert "bootstrap" not in SampleRequest(8).fields()  # an older replay still answers it
    assert decode(encode(SampleRequest(8, 5)), SampleRequest).bootstrap == 5
    with pytest.raises(SchemaError):
        decode(encode(SampleRequest(8, 10 ** 9)), SampleRequest)


def test_bad_settings_fail_with_a_clear_message() -> None:
    with pytest.raises(ValueError, match="value_bootstrap must be >= 0"):
        LearnerConfig(value_bootstrap=-1)
    with pytest.raises(ValueError, match="value_bootstrap needs"):
        LearnerConfig(value_bootstrap=3, agent="dqn")
    with pytest.raises(ValueError, match="value_bootstrap needs"):
        LearnerConfig(value_bootstrap=3, schedule="thesis")
    assert LearnerConfig(value_bootstrap=3).value_bootstrap == 3


@pytest.mark.slow
def test_targets_are_rewards_plus_the_published_weights_value_where_the_episode_goes_on() -> None:
    import keras

    from tat.learner.training import ValueBootstrap
    from tat.net.architecture import preset
    from tat.net.network import Inference, build_model

    config = preset("tiny")
    moves, k = 8, 3
    window = MoveWindow(1000)
    window.add(_rising_rewards(make_episode("b", 3, moves=moves), moves))
    batch = window.sample_positions(64, 1000, np.random.default_rng(2), bootstrap=k)
    assert batch.bootstrap is not None
    keras.utils.set_random_seed(4)
    untrained = build_model(config)  # its value head says initial_value (13 s) everywhere
    bootstrap = ValueBootstrap(build_model(config), config)
    bootstrap.load(untrained.get_weights())
    got = bootstrap.targets(batch)
    assert got.bootstrap is None and got.values.dtype == np.float32
    known = batch.bootstrap.known
    assert known.any() and (~known).any()
    np.testing.assert_allclose(got.values[known], batch.bootstrap.rewards[known] + config.initial_value, rtol=1e-6)
    np.testing.assert_array_equal(got.values[~known], batch.values[~known])  # the return: exact already
    assert bootstrap.rows == 64 and bootstrap.bootstrapped == int(known.sum())
    # Other weights published, other targets: rewards + their value, clipped at 0.
    rng = np.random.default_rng(5)
    trained = build_model(config)
    trained.set_weights([w + rng.normal(0.0, 0.3, w.shape).astype(np.float32) for w in untrained.get_weights()])
    bootstrap.load(trained.get_weights())
    again = bootstrap.targets(batch)
    _, v = Inference(trained, config)(batch.bootstrap.features()[known], np.ones((int(known.sum()), 10), bool))
    assert np.ptp(v) > 0.1  # no longer one constant
    np.testing.assert_allclose(again.values[known], batch.bootstrap.rewards[known] + np.maximum(v, 0.0), rtol=1e-5)
    assert bootstrap.targets(dataclasses.replace(batch, bootstrap=None)).values is batch.values
