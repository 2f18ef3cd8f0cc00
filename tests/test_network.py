"""The §8.1 network: shapes, masking, parameter count, weights transport, no retracing."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tat.net.network import (
    Inference,
    NetworkConfig,
    Weights,
    WeightsMismatch,
    build_model,
    get_weights,
    set_weights,
    value_target,
)

TINY = NetworkConfig(filters=(4, 8), blocks_per_stage=1)
TINY_Q = dataclasses.replace(TINY, head="q")


@pytest.fixture(scope="module")
def tiny():
    return build_model(TINY)


def _batch(n: int, config: NetworkConfig = TINY, seed: int = 0):
    rng = np.random.default_rng(seed)
    obs = rng.random((n, *config.input_shape), dtype=np.float32)
    valid = rng.random((n, config.actions)) < 0.5
    valid[:, 0] = True
    return obs, valid


def test_default_is_resnet20_with_thesis_parameter_count():
    config = NetworkConfig()
    assert config.depth == 20
    model = build_model(config)
    assert model.count_params() == 274_827
    assert build_model(dataclasses.replace(config, head="q")).count_params() == 274_762


def test_policy_value_shapes_and_exact_masking(tiny):
    inference = Inference(tiny, TINY, buckets=(8,))
    obs, valid = _batch(5)
    valid[3] = False  # a row with no valid action must give zeros, not NaN
    probs, value = inference(obs, valid)
    assert probs.shape == (5, 10) and value.shape == (5,)
    assert np.all(probs[~valid] == 0.0)
    assert np.all(np.isfinite(probs)) and np.all(np.isfinite(value))
    np.testing.assert_allclose(probs[[0, 1, 2, 4]].sum(axis=1), 1.0, rtol=1e-5)
    assert np.all(probs[valid] > 0)


def test_inference_agrees_with_the_keras_model_despite_padding(tiny):
    inference = Inference(tiny, TINY, buckets=(4, 16))
    obs, valid = _batch(3)
    probs, value = inference(obs, valid)
    out = tiny(obs, training=False)
    logits = np.where(valid, out["policy_logits"].numpy(), -np.inf)
    expected = np.exp(logits - logits.max(1, keepdims=True))
    np.testing.assert_allclose(probs, expected / expected.sum(1, keepdims=True), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(value, out["value"].numpy() * TINY.value_scale, rtol=1e-5)


def test_q_head_masks_before_argmax():
    model = build_model(TINY_Q)
    obs, valid = _batch(6, TINY_Q)
    q, action = Inference(model, TINY_Q, buckets=(8,))(obs, valid)
    assert q.shape == (6, 10) and action.shape == (6,)
    assert np.all(np.isneginf(q[~valid])) and np.all(np.isfinite(q[valid]))
    assert np.all(valid[np.arange(6), action])
    np.testing.assert_array_equal(action, np.argmax(q, axis=1))


def test_no_retracing_within_a_bucket(tiny):
    inference = Inference(tiny, TINY, buckets=(1, 2, 4, 8))
    for n in (5, 6, 7, 8):
        inference(*_batch(n))
    assert inference.trace_count == 1
    for n in (3, 4, 3):
        inference(*_batch(n))
    assert inference.trace_count == 2
    probs, _ = inference(*_batch(20))  # chunks of 8, 8 and 4: graphs already traced
    assert probs.shape == (20, 10) and inference.trace_count == 2


def test_every_presets_weights_message_fits_the_weights_bound_with_room():
    """Weights are refused unread beyond MAX_WEIGHTS_BYTES (`tat.bus.schemas`); every known
    architecture's snapshot must fit within a quarter of it."""
    from tat.bus.schemas import MAX_ARRAYS, MAX_WEIGHTS_BYTES, encode
    from tat.bus.schemas import Weights as WeightsMessage
    from tat.net.architecture import PRESETS, preset

    for name in PRESETS:
        for head in ("policy_value", "q"):
            config = preset(name, head)
            w = get_weights(build_model(config), config, version=1)
            size = len(encode(WeightsMessage(1, w.fingerprint, tuple(w.arrays), learner="l", boot=1)))
            assert size <= MAX_WEIGHTS_BYTES / 4, (name, head, size)
            assert len(w.arrays) <= MAX_ARRAYS / 4, (name, head, len(w.arrays))


def test_weights_round_trip_with_version():
    tiny, other = build_model(TINY), build_model(TINY)
    obs, valid = _batch(4)
    weights = get_weights(tiny, TINY, version=7)
    assert isinstance(weights, Weights) and weights.version == 7
    assert all(isinstance(a, np.ndarray) for a in weights.arrays)
    set_weights(other, TINY, weights)
    for name, out in tiny(obs, training=False).items():
        np.testing.assert_array_equal(out.numpy(), other(obs, training=False)[name].numpy())
    # The snapshot is a copy: changing the model afterwards leaves it alone.
    before = weights.arrays[0].copy()
    tiny.weights[0].assign(tiny.weights[0] + 1.0)
    np.testing.assert_array_equal(weights.arrays[0], before)


@pytest.mark.parametrize("config", [
    NetworkConfig(filters=(4, 16), blocks_per_stage=1),  # other shapes
    TINY_Q,                                               # other head
    dataclasses.replace(TINY, value_scale=1.0),           # same shapes, other meaning
    dataclasses.replace(TINY, input_divisors=(1.0,) * 8), # same shapes, other input scaling
])
def test_fingerprint_mismatch_is_refused(tiny, config):
    weights = get_weights(build_model(config), config, version=1)
    with pytest.raises(WeightsMismatch, match="fingerprint"):
        set_weights(tiny, TINY, weights)


def test_value_target_scaling():
    np.testing.assert_allclose(value_target([0.0, 37.0], NetworkConfig()), [0.0, 3.7])


def test_version_0_has_a_uniform_prior_and_a_constant_value():
    """On real encoded states (raw health and gold, as the wire gives them), the untrained
    network must not steer the first search: prior uniform over the valid actions, one value."""
    from tat.sim.observation import to_batch
    from tat.sim.protocol import Building, building_byte, decode_observation, encode_observation
    rng = np.random.default_rng(3)
    observations = []
    for i in range(16):
        grid = np.zeros((13, 13), np.uint8)
        for x, y in rng.integers(0, 13, (8, 2)):
            grid[x, y] = building_byte(Building(int(rng.integers(0, 5))), int(rng.integers(1, 17)))
        grid[6, 0] = int(rng.integers(0, 128))
        valid = list(rng.random(10) < 0.6)
        valid[0] = True
        observations.append(decode_observation(encode_observation(1.0, float(rng.uniform(0, 400)),
                                                                  (i % 13, 5), valid, grid)))
    obs = to_batch(observations)
    valid = np.stack([o.valid for o in observations])
    for config in (TINY, NetworkConfig()):
        probs, value = Inference(build_model(config), config, buckets=(16,))(obs, valid)
        np.testing.assert_allclose(probs, valid / valid.sum(1, keepdims=True), rtol=1e-6)
        np.testing.assert_allclose(value, config.initial_value, rtol=1e-6)


def test_the_first_layer_divides_each_channel():
    model = build_model(TINY)
    obs = np.full((1, *TINY.input_shape), 100.0, np.float32)
    scaled = model.get_layer("input_scale")(obs).numpy()
    np.testing.assert_allclose(scaled[0, 0, 0], 100.0 / np.asarray(TINY.input_divisors), rtol=1e-6)


@pytest.mark.parametrize("bad", [dict(input_divisors=(1.0,) * 7), dict(input_divisors=(0.0,) * 8),
                                 dict(batch_norm_momentum=1.0)])
def test_bad_architecture_fields_are_refused(bad):
    with pytest.raises(ValueError):
        NetworkConfig(**bad)
