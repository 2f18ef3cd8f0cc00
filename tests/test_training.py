"""The value head learns what actors and the evaluator will use: trained on real tat-server
episodes, judged in inference mode (batch-norm moving statistics) on held-out episodes.

With Keras's default batch-norm momentum, raw inputs and value_scale 100 s, one thesis update
(one pass over 50 episodes) left a network whose held-out value RMSE in inference mode was
~23 s against ~9 s for a constant: these tests would have caught that."""
from __future__ import annotations

import keras
import numpy as np
import pytest

from support.learn import play_uniform
from tat.learner.training import LossTotals, PolicyValueTrainer, WeightAverage, make_optimizer
from tat.net.architecture import preset
from tat.net.network import Inference, build_model
from tat.replay.messages import Positions
from tat.sim.launcher import TatServer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


@pytest.fixture(scope="module")
def episodes(server_binary):
    """70 uniformly random episodes on a real tat-server: 50 to train on, 20 held out."""
    rng = np.random.default_rng(0)
    with TatServer(binary=server_binary, seed=11) as server:
        eps = [play_uniform(("127.0.0.1", server.port), "t", i, 10_000, rng) for i in range(70)]
    assert all(e.terminal for e in eps)
    return Positions.from_episodes(eps[:50]), Positions.from_episodes(eps[50:])


def _trainer():
    config = preset("tiny")
    keras.utils.set_random_seed(1)
    model = build_model(config)
    return PolicyValueTrainer(model, config, make_optimizer()), Inference(model, config), config


def _held_out_rmse(inference: Inference, held: Positions) -> float:
    _, value = inference(held.features(), held.valid)
    return float(np.sqrt(np.mean((value - held.values) ** 2)))


def test_after_one_update_inference_mode_agrees_with_training_mode(episodes) -> None:
    train, held = episodes
    trainer, inference, _ = _trainer()
    totals = LossTotals.empty()
    trainer.train_pass(train, 32, np.random.default_rng(2), totals)  # one thesis update: ~40 steps
    during = totals.means()["losses/value"]
    after = trainer.losses(train)["losses/value"]  # inference mode, moving statistics
    assert after <= 1.5 * during, (after, during)
    constant = float(np.sqrt(np.mean((held.values - train.values.mean()) ** 2)))
    assert _held_out_rmse(inference, held) <= 1.1 * constant


def test_the_value_head_beats_the_constant_predictor_on_held_out_episodes(episodes) -> None:
    train, held = episodes
    trainer, inference, _ = _trainer()
    rng = np.random.default_rng(2)
    for _ in range(10):
        trainer.train_pass(train, 32, rng, LossTotals.empty())
    constant = float(np.sqrt(np.mean((held.values - train.values.mean()) ** 2)))
    rmse = _held_out_rmse(inference, held)
    assert constant > 5.0  # returns-to-go of 0-35 s do spread
    assert rmse < 0.75 * constant, (rmse, constant)


def test_the_weight_average_follows_the_model_at_its_decay() -> None:
    model = build_model(preset("tiny"))
    start = [w.copy() for w in model.get_weights()]
    average = WeightAverage(model, decay=0.9)
    model.set_weights([w + 1.0 for w in start])
    average.update(model, steps=1)  # 0.9 start + 0.1 (start + 1)
    for a, s in zip(average.arrays, start):
        np.testing.assert_allclose(a, s + 0.1, rtol=1e-5, atol=1e-5)
    average.update(model, steps=2)  # 0.81 of the above + 0.19 (start + 1)
    for a, s in zip(average.arrays, start):
        np.testing.assert_allclose(a, s + 0.81 * 0.1 + 0.19, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError):
        WeightAverage(model, decay=1.0)
