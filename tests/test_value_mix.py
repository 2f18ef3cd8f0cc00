"""The search's root value as a second value target ("Q+Z", LearnerConfig.value_mix): from
the game that records it, through the Episode on the wire and the replay's window, to the
value the learner trains on."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from support.bus import make_episode
from support.mdps import GAMBLE
from support.toy import ModelEnvironment, UniformEvaluator
from tat.actor.config import expi
from tat.actor.game import Game
from tat.actor.leaf import evaluate_requests
from tat.bus.schemas import Episode, SchemaError, decode, encode
from tat.learner.config import LearnerConfig
from tat.replay.messages import Positions
from tat.replay.window import MoveWindow


def with_root_values(ep: Episode, values: np.ndarray) -> Episode:
    return dataclasses.replace(ep, root_values=np.asarray(values, dtype=np.float32))


def test_a_game_records_its_roots_value_at_every_move() -> None:
    game = Game(ModelEnvironment(GAMBLE, np.random.default_rng(0)), expi(nodes_per_move=60), np.random.default_rng(0))
    evaluator = UniformEvaluator()
    while (request := game.next_request()) is not None:
        prior, value = evaluate_requests(evaluator, [request])
        game.incorporate(prior[0], value[0])
    trajectory = game.trajectory()
    assert len(trajectory.root_values) == len(trajectory.actions) >= 2
    # the first move's: the mean of the root's backed-up returns, near the gamble's exact 2.9375
    assert 1.0 < trajectory.root_values[0] < 4.0


def test_root_values_travel_in_the_episode_and_older_episodes_have_none() -> None:
    ep = make_episode("a", 1, moves=5)
    assert ep.root_values is None and decode(encode(ep), Episode).root_values is None
    sent = with_root_values(ep, [4.5, 3.5, -1.0, 1.5, 0.5])  # an untrained value may be negative
    got = decode(encode(sent), Episode)
    assert got == sent and got.root_values.tolist() == [4.5, 3.5, -1.0, 1.5, 0.5]
    for bad in ([1.0, 2.0], [np.nan, 1, 1, 1, 1], [1e12, 1, 1, 1, 1]):
        with pytest.raises(SchemaError):
            decode(encode(dataclasses.replace(ep, root_values=np.asarray(bad, np.float32))), Episode)


def test_the_window_samples_root_values_and_nan_where_an_episode_has_none() -> None:
    window = MoveWindow(1000)
    known = with_root_values(make_episode("a", 1, moves=4), [9.0, 8.0, 7.0, 6.0])
    window.add(known)
    window.add(make_episode("a", 2, moves=4))
    batch = window.sample_positions(400, 1000, np.random.default_rng(0))
    from_known = np.isin(batch.root_values, [9.0, 8.0, 7.0, 6.0])
    assert from_known.any() and np.isnan(batch.root_values[~from_known]).all() and (~from_known).any()
    assert decode(encode(batch), Positions).root_values.tobytes() == batch.root_values.tobytes()  # NaN survive
    unknown = MoveWindow(1000)
    unknown.add(make_episode("a", 3, moves=4))
    none_known = unknown.sample_positions(8, 1000, np.random.default_rng(0))
    assert np.isnan(none_known.root_values).all()
    assert decode(encode(none_known), Positions).root_values is None  # not sent: an older learner reads it
    rows = np.flatnonzero(from_known)
    move = (9.0 - batch.root_values[rows]).astype(int)  # 9, 8, 7, 6 are moves 0..3
    np.testing.assert_allclose(batch.values[rows], known.returns_to_go()[move])


def test_the_value_target_mixes_return_and_root_value_where_known() -> None:
    eps = [with_root_values(make_episode("p", 1, moves=3), [10.0, 10.0, 10.0]), make_episode("p", 2, moves=2)]
    batch = Positions.from_episodes(eps)
    np.testing.assert_allclose(batch.value_targets(0.0), [2.5, 1.5, 0.5, 1.5, 0.5])  # the thesis: z
    np.testing.assert_allclose(batch.value_targets(0.5), [6.25, 5.75, 5.25, 1.5, 0.5])  # (z + q) / 2, z alone
    np.testing.assert_allclose(batch.take(np.array([0, 4])).value_targets(1.0), [10.0, 0.5])
    with pytest.raises(ValueError, match="value_mix"):
        LearnerConfig(value_mix=1.5)


@pytest.mark.slow
def test_the_learner_trains_the_value_head_on_the_mixed_target() -> None:
    import keras

    from tat.learner.training import PolicyValueTrainer, make_optimizer
    from tat.net.architecture import preset
    from tat.net.network import build_model

    config = preset("tiny")
    eps = [with_root_values(make_episode("p", i, moves=8), np.full(8, 30.0)) for i in range(4)]
    batch = Positions.from_episodes(eps)
    losses = {}
    for mix in (0.0, 1.0):
        keras.utils.set_random_seed(3)
        trainer = PolicyValueTrainer(build_model(config), config, make_optimizer(), value_mix=mix)
        out = trainer.model(batch.features(), training=False)["value"].numpy().reshape(-1)
        target = batch.value_targets(mix) / config.value_scale
        losses[mix] = (trainer.losses(batch)["losses/value"], float(np.mean((out - target) ** 2)))
    for mix, (reported, expected) in losses.items():
        assert reported == pytest.approx(expected, rel=1e-4), mix
    assert losses[1.0][0] != pytest.approx(losses[0.0][0])
