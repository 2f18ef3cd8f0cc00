"""The inference engines (`tat.net.lite`) compared on one model, for `tat.actor.profile` and the
tests: a random network of a trained one's scale, the bare speed per batch, the largest gaps
between the engines' outputs, and how long a new weights version takes to reach each."""
from __future__ import annotations

import time
from dataclasses import replace

import keras
import numpy as np
import tensorflow as tf

from tat.net.architecture import NetworkConfig
from tat.net.lite import LiteInference, output_gaps
from tat.net.network import build_model, get_weights, set_weights


def random_network(config: NetworkConfig, seed: int) -> keras.Model:
    """A Keras model of `config` whose outputs look like a trained one's: He-initialised
    convolutions, random batch-norm scales and shifts with moving statistics taken from a batch
    of random inputs (so every layer is normalised, as training leaves it), random heads with the
    value around `initial_value`. An untrained model's heads are zero: a uniform prior and a
    constant value would make the engines agree trivially and leave the search unsteered."""
    keras.utils.set_random_seed(seed)
    model = build_model(config)
    rng = np.random.default_rng(seed)
    for weight in model.weights:
        path, shape = weight.path, tuple(weight.shape)
        if path.endswith("gamma"):
            weight.assign(rng.uniform(0.5, 1.5, shape).astype(np.float32))
        elif path.endswith("beta"):
            weight.assign(rng.normal(0.0, 0.2, shape).astype(np.float32))
        elif path.startswith(("policy_logits", "value_dense")) and path.endswith("kernel"):
            weight.assign(rng.normal(0.0, 0.1, shape).astype(np.float32))
    batch_norms = [layer for layer in model.layers if isinstance(layer, keras.layers.BatchNormalization)]
    for layer in batch_norms:
        layer.momentum = 0.0  # one training-mode call sets the moving statistics to the batch's
    model(tf.constant(random_inputs(config, 256, rng)), training=True)
    for layer in batch_norms:
        layer.momentum = config.batch_norm_momentum
    return model


def random_inputs(config: NetworkConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """n network inputs of the thesis's scale: each channel uniform in [0, 2 x its divisor)."""
    shape = (n, *config.input_shape)
    return (rng.uniform(0.0, 2.0, shape) * np.asarray(config.input_divisors)).astype(np.float32)


def bare_network(inferences: dict, config: NetworkConfig, batches=(1, 16, 64), rounds: int = 9) -> list[dict]:
    """µs per row of one call per engine and batch, the engines alternated call by call."""
    rng = np.random.default_rng(0)
    rows = []
    for b in batches:
        obs, valid = random_inputs(config, b, rng), np.ones((b, config.actions), bool)
        times: dict[str, list[float]] = {name: [] for name in inferences}
        calls = max(1, 256 // b)
        for _ in range(rounds):
            for name, inference in inferences.items():
                began = time.perf_counter()
                for _ in range(calls):
                    inference(obs, valid)
                times[name].append((time.perf_counter() - began) / calls)
        rows.append({"batch": b, **{name: 1e6 * float(np.median(t)) / b for name, t in times.items()}})
    return rows


def differences(inferences: dict, config: NetworkConfig, leaves: list, batches=(1, 7, 16, 64)) -> dict:
    """The largest gaps between the first engine's outputs and the others' (`output_gaps`; and
    in seconds) on the leaves of a real search and on random inputs at several batch sizes."""
    rng = np.random.default_rng(2)
    batches_in = list(leaves) + [(random_inputs(config, b, rng), rng.random((b, config.actions)) < 0.7)
                                 for b in batches]
    reference, *others = inferences.values()
    gaps = {"policy": 0.0, "value": 0.0, "value_s": 0.0}
    for obs, valid in batches_in:
        theirs = reference(obs, valid)
        for other in others:
            mine = other(obs, valid)
            for name, gap in output_gaps(config, mine, theirs).items():
                gaps[name] = max(gaps[name], gap)
            gaps["value_s"] = max(gaps["value_s"], float(np.abs(mine[1] - theirs[1]).max()))
    return {**gaps, "rows": sum(len(obs) for obs, _ in batches_in),
            "batch_sizes": sorted({len(obs) for obs, _ in batches_in})}


def weights_update(model: keras.Model, config: NetworkConfig, lite: LiteInference, versions: int = 5) -> dict:
    """Seconds for a new version to reach each engine: `set_weights` on the Keras model (all the
    TF engine needs), then the TFLite engine's refresh (fold, write, rebuild, check)."""
    keep = get_weights(model, config, 0)
    rng = np.random.default_rng(3)
    tf_s, lite_s = [], []
    for version in range(1, versions + 1):
        arrays = [a + rng.normal(0.0, 1e-3, a.shape).astype(a.dtype) for a in keep.arrays]
        began = time.perf_counter()
        set_weights(model, config, replace(keep, version=version, arrays=tuple(arrays)))
        tf_s.append(time.perf_counter() - began)
        lite.refresh()
        lite_s.append(lite.refresh_s)
    set_weights(model, config, keep)
    lite.refresh()
    return {"set_weights_s": float(np.median(tf_s)), "tflite_refresh_s": float(np.median(lite_s)),
            "tflite_refresh_max_s": float(max(lite_s)), "tflite_layout_s": lite.layout_s, "versions": versions}
