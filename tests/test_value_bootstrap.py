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


def _moves_of(batch: Positions, ep) -> np.ndarray:  # type: ignore[no-untyped-def]
    returns = ep.returns_to_go()
    return np.array([int(np.flatnonzero(returns == v)[0]) for v in batch.values])


def test_an_episode_cut_at_the_time_limit_bootstraps_from_its_last_state() -> None:
    moves, k = 5, 3
    ep = _rising_rewards(make_episode("b", 4, moves=moves, terminal=False), moves)
    window = MoveWindow(1000)
    window.add(ep)
    batch = window.sample_positions(200, 1000, np.random.default_rng(3), bootstrap=k)
    assert batch.bootstrap is not None and batch.bootstrap.known.all()  # no fall: nothing is exact
    t = _moves_of(batch, ep)
    later = np.minimum(t + k, moves)
    assert (t + k > moves).any() and (t + k < moves).any()
    np.testing.assert_array_equal(batch.bootstrap.maps, ep.maps[later])
    cumulative = np.concatenate([[0.0], np.cumsum(ep.rewards)])
    np.testing.assert_allclose(batch.bootstrap.rewards, cumulative[later] - cumulative[t])


def test_fast_moves_are_never_sampled_but_count_as_moves_to_the_later_state() -> None:
    moves, k = 8, 2
    trained = np.array([True, False, True, False, True, False, True, False])
    ep = dataclasses.replace(_rising_rewards(make_episode("b", 5, moves=moves), moves), trained=trained)
    window = MoveWindow(1000)
    window.add(ep)
    batch = window.sample_positions(200, 1000, np.random.default_rng(4), bootstrap=k)
    assert batch.bootstrap is not None
    t = _moves_of(batch, ep)
    assert set(t.tolist()) == {0, 2, 4, 6}  # the trained moves only
    known = batch.bootstrap.known
    np.testing.assert_array_equal(known, t + k < moves)
    np.testing.assert_array_equal(batch.bootstrap.maps[known], ep.maps[t[known] + k])  # a fast move in between
    np.testing.assert_allclose(batch.bootstrap.rewards[known], 2 * t[known] + 3)  # r_t + r_t+1 = (t+1) + (t+2)


def test_bootstrap_states_survive_the_wire_and_bad_ones_are_refused() -> None:
    window = MoveWindow(1000)
    window.add(make_episode("b", 2, moves=5))
    batch = window.sample_positions(40, 1000, np.random.default_rng(1), bootstrap=3)
    assert batch.bootstrap is not None and batch.bootstrap.known.any() and not batch.bootstrap.known.all()
    got = decode(encode(batch), Positions)
    assert got.bootstrap is not None and got.bootstrap.moves == 3
    for name in ("maps", "gold", "target", "rewards"):
        assert getattr(got.bootstrap, name).tobytes() == getattr(batch.bootstrap, name).tobytes(), name  # NaN too
    part = got.take(np.arange(5))
    assert part.bootstrap is not None and len(part.bootstrap.rewards) == 5
    assert batch.bootstrap is not None
    for bad in (np.full(40, -1.0), np.full(40, np.inf), np.full(40, 1e9)):
        broken = dataclasses.replace(batch,
                                     bootstrap=dataclasses.replace(batch.bootstrap, rewards=bad.astype(np.float32)))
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
    for bad in (-1, 10 ** 6):
        with pytest.raises(ValueError, match="value_bootstrap must be in"):
            LearnerConfig(value_bootstrap=bad)
    with pytest.raises(ValueError, match="value_bootstrap needs the continuous schedule"):
        LearnerConfig(value_bootstrap=3, schedule="thesis")
    assert LearnerConfig(value_bootstrap=3).value_bootstrap == 3
    LearnerConfig(value_bootstrap=3, agent="dqn")  # ignored, as value_mix is: one comparison sets it for all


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
    start = np.float32(config.initial_value / config.value_scale)  # the value head's bias
    bias = next(i for i, w in enumerate(untrained.get_weights()) if w.shape == (1,) and w[0] == start)
    weights = [w + rng.normal(0.0, 0.3, w.shape).astype(np.float32) for w in untrained.get_weights()]
    trained.set_weights(weights)
    features, valid = batch.bootstrap.features()[known], np.ones((int(known.sum()), 10), bool)
    weights[bias] -= np.float32(np.median(Inference(trained, config)(features, valid)[1]) / config.value_scale)
    trained.set_weights(weights)  # the value head's output centred: some states valued below 0
    bootstrap.load(trained.get_weights())
    again = bootstrap.targets(batch)
    _, v = Inference(trained, config)(features, valid)
    assert (v < 0).any() and (v > 0).any()  # no longer one constant, and some clipped
    np.testing.assert_allclose(again.values[known], batch.bootstrap.rewards[known] + np.maximum(v, 0.0), rtol=1e-5)
    assert bootstrap.targets(dataclasses.replace(batch, bootstrap=None)).values is batch.values
