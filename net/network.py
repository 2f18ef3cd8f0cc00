"""The networks of thesis §8.1: a CIFAR ResNet-20 body, policy/value or Q heads, weights, inference.

Body (He et al. 2016, §4.2 "CIFAR-10"): a 3x3 conv stem, then `len(filters)` stages of
`blocks_per_stage` basic blocks (two 3x3 convs, batch norm, identity skip), the first block of
every later stage downsampling with stride 2 and a 1x1 projection on its skip. With 13x13 input
and 'same' padding the maps are 13 -> 7 -> 4; global average pooling feeds the heads.
Convolutions carry no bias (the batch norm after each supplies it). The default is 1 + 2*3*3
conv layers + 1 dense = 20 layers and 274,827 parameters with the policy/value heads
(274,762 with the Q head), batch-norm moving statistics included.

Heads:
  * "policy_value" (EXPI/EXPIRE): `policy_logits` [B, A] and `value` [B]. The softmax is taken
    after masking (`masked_softmax`), so invalid actions get probability exactly 0.
  * "q" (DQN): `q` [B, A]; invalid actions are set to -inf before the argmax.

Input scaling: the model takes the thesis's tensor as it is (raw health, counts and gold, so
every encoder and the Gymnasium env keep §8.1's layout) and its first layer divides each
channel by `input_divisors`, bringing all of them to about [0, 1].

Value scaling: the network's `value` and `q` outputs are in units of `value_scale` seconds
(default 10 s), so the value MSE is commensurate with the cross-entropy (§8.1 weighs both
losses equally). Train on `seconds / value_scale` (`value_target`); `Inference` returns seconds.

Initialisation: the policy logits' and the value's dense layers start with zero kernels, so
version 0 has a uniform prior and the constant value `initial_value` everywhere.

Precision: `build_model(config, dtype="mixed_float16")` computes the body in float16 (a GPU
learner, `tat.learner.device`); the input scaling and the heads stay float32, so the losses
and every output are float32, and the variables are float32 under either policy: the same
weights, fingerprint and checkpoints.

Weights travel as `Weights` (version + architecture fingerprint + list of numpy arrays); a
receiver with another architecture raises `WeightsMismatch` instead of loading garbage.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass

import keras
import numpy as np
import tensorflow as tf
from keras import layers

from tat.net.architecture import HEADS, PRESETS, NetworkConfig, preset  # noqa: F401 (re-exported)

# === The model ======================================================================

def _conv_bn(x, filters: int, kernel: int, stride: int, name: str, momentum: float, dtype: str):
    x = layers.Conv2D(filters, kernel, strides=stride, padding="same", use_bias=False,
                      kernel_initializer="he_normal", name=f"{name}_conv", dtype=dtype)(x)
    return layers.BatchNormalization(momentum=momentum, name=f"{name}_bn", dtype=dtype)(x)


def _basic_block(x, filters: int, stride: int, name: str, momentum: float, dtype: str):
    """conv-bn-relu-conv-bn, plus the skip (projected when the shape changes), then relu."""
    shortcut = x
    if stride != 1 or x.shape[-1] != filters:
        shortcut = _conv_bn(x, filters, 1, stride, f"{name}_proj", momentum, dtype)
    y = layers.Activation("relu", name=f"{name}_relu1", dtype=dtype)(
        _conv_bn(x, filters, 3, stride, f"{name}_a", momentum, dtype))
    y = _conv_bn(y, filters, 3, 1, f"{name}_b", momentum, dtype)
    added = layers.Add(name=f"{name}_add", dtype=dtype)([y, shortcut])
    return layers.Activation("relu", name=f"{name}_out", dtype=dtype)(added)


def build_model(config: NetworkConfig, dtype: str = "float32") -> keras.Model:
    """The Keras model: observation [B, board, board, planes] -> dict of head outputs (scaled,
    float32). `dtype` is the Keras dtype policy of the body: float32, or mixed_float16 for
    float16 compute on float32 variables."""
    obs = keras.Input(config.input_shape, name="observation")
    m = config.batch_norm_momentum
    x = layers.Rescaling(1.0 / np.asarray(config.input_divisors, np.float32), name="input_scale")(obs)
    stem = _conv_bn(x, config.filters[0], 3, 1, "stem", m, dtype)
    x = layers.Activation("relu", name="stem_relu", dtype=dtype)(stem)
    for stage, filters in enumerate(config.filters):
        for block in range(config.blocks_per_stage):
            stride = 2 if stage > 0 and block == 0 else 1
            x = _basic_block(x, filters, stride, f"s{stage}b{block}", m, dtype)
    x = layers.GlobalAveragePooling2D(name="pool", dtype=dtype)(x)
    # The heads in float32 under any policy: the losses mask logits with -1e9, beyond float16's
    # range, and outputs that are float32 need no casts anywhere downstream.
    if config.head == "q":
        outputs = {"q": layers.Dense(config.actions, name="q", dtype="float32")(x)}
    else:
        start = keras.initializers.Constant(config.initial_value / config.value_scale)
        value = layers.Dense(1, kernel_initializer="zeros", bias_initializer=start, name="value_dense",
                             dtype="float32")(x)
        outputs = {
            "policy_logits": layers.Dense(config.actions, kernel_initializer="zeros", name="policy_logits",
                                          dtype="float32")(x),
            "value": layers.Reshape((), name="value", dtype="float32")(value),
        }
    return keras.Model(obs, outputs, name=f"resnet{config.depth}_{config.head}")


def masked_logits(logits: tf.Tensor, valid: tf.Tensor) -> tf.Tensor:
    """Logits with invalid actions at -inf (for softmax, log-softmax and argmax alike)."""
    return tf.where(valid, logits, tf.constant(-np.inf, logits.dtype))


def masked_softmax(logits: tf.Tensor, valid: tf.Tensor) -> tf.Tensor:
    """Softmax over the valid actions; invalid ones (and rows with none valid) are exactly 0."""
    probs = tf.nn.softmax(masked_logits(logits, valid), axis=-1)
    return tf.where(valid, probs, tf.zeros_like(probs))  # an all-invalid row is NaN before this


def value_target(seconds: np.ndarray | float, config: NetworkConfig) -> np.ndarray:
    """Regression target of the value/Q head for a return-to-go in seconds."""
    return np.asarray(seconds, dtype=np.float32) / np.float32(config.value_scale)


# === Weights ========================================================================


class WeightsMismatch(ValueError):
    """Weights built for another architecture than the receiving model."""


@dataclass(frozen=True)
class Weights:
    """A snapshot of a model's variables as they travel between learner and actors."""

    version: int
    """Monotone learner step/update counter of the snapshot."""
    fingerprint: str
    """`fingerprint(config, shapes)` of the model the arrays came from."""
    arrays: tuple[np.ndarray, ...]
    """`model.get_weights()` order, batch-norm moving statistics included."""


def fingerprint(config: NetworkConfig, shapes: Sequence[Sequence[int]]) -> str:
    """Short hash of the architecture: the config's fields and every variable's shape."""
    doc = {"config": dataclasses.asdict(config), "shapes": [list(map(int, s)) for s in shapes]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def model_fingerprint(model: keras.Model, config: NetworkConfig) -> str:
    return fingerprint(config, [w.shape for w in model.weights])


def get_weights(model: keras.Model, config: NetworkConfig, version: int) -> Weights:
    """Snapshot of `model`'s variables (copies, so later training does not alter it)."""
    arrays = tuple(np.array(a, copy=True) for a in model.get_weights())
    return Weights(version, fingerprint(config, [a.shape for a in arrays]), arrays)


def set_weights(model: keras.Model, config: NetworkConfig, weights: Weights) -> None:
    """Load `weights` into `model`, or raise `WeightsMismatch` saying what differs."""
    mine = model_fingerprint(model, config)
    shapes = [tuple(w.shape) for w in model.weights]
    theirs = [tuple(a.shape) for a in weights.arrays]
    if weights.fingerprint != mine or shapes != theirs:
        raise WeightsMismatch(
            f"weights v{weights.version} have fingerprint {weights.fingerprint} "
            f"({len(theirs)} arrays), this model has {mine} ({len(shapes)} arrays, {config}); "
            f"{_first_difference(shapes, theirs)}")
    model.set_weights(list(weights.arrays))


def _first_difference(mine: list[tuple], theirs: list[tuple]) -> str:
    for i, (a, b) in enumerate(zip(mine, theirs)):
        if a != b:
            return f"first differing array #{i}: model {a} vs weights {b}"
    if len(mine) != len(theirs):
        return f"array counts differ: model {len(mine)} vs weights {len(theirs)}"
    return "shapes agree, so the configs differ (e.g. head or value_scale)"


# === Compiled inference =============================================================

DEFAULT_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256)


class BucketedEngine:
    """What every inference engine of the actors shares: a batch of n rows is zero-padded to the
    smallest bucket >= n (larger batches are split into chunks of the largest bucket) and run
    by the engine's `_run`; `warm_up` runs every bucket twice. Outputs are numpy, values in
    seconds. Subclasses set `config` and `buckets` and implement `_run`."""

    config: NetworkConfig
    buckets: tuple[int, ...]

    def warm_up(self, up_to: int | None = None) -> None:
        """Run every bucket up to `up_to` rows (all by default) twice through `__call__`, so
        that no later call pays for a trace, an interpreter or a first-run setup (the first
        run of a graph on numpy input costs ~10x a steady one)."""
        for b in self.buckets:
            if up_to is None or b <= self.bucket(up_to):
                obs = np.zeros((b, *self.config.input_shape), np.float32)
                valid = np.ones((b, self.config.actions), bool)
                for _ in range(2):
                    self(obs, valid)

    def bucket(self, n: int) -> int:
        """The padded batch size used for n rows (n <= the largest bucket)."""
        for b in self.buckets:
            if b >= n:
                return b
        return self.buckets[-1]

    def __call__(self, obs: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(probs [n, A], value seconds [n]) or, for the Q head, (masked Q [n, A], argmax [n])."""
        obs = np.asarray(obs, dtype=np.float32)
        valid = np.asarray(valid, dtype=bool)
        n = obs.shape[0]
        if obs.shape[1:] != self.config.input_shape or valid.shape != (n, self.config.actions):
            raise ValueError(f"expected obs [n, {self.config.input_shape}] and valid [n, "
                             f"{self.config.actions}], got {obs.shape} and {valid.shape}")
        step = self.buckets[-1]
        parts = [self._run(obs[i:i + step], valid[i:i + step]) for i in range(0, max(n, 1), step)]
        return (np.concatenate([p[0] for p in parts])[:n], np.concatenate([p[1] for p in parts])[:n])

    def _run(self, obs: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class Inference(BucketedEngine):
    """Forward passes through one concrete graph per batch bucket, so nothing retraces.

    A batch of n rows is zero-padded to the smallest bucket >= n (larger batches are split
    into chunks of the largest bucket); each bucket's graph is traced once, on first use.
    `trace_count` counts traces, for the tests. Outputs are numpy, values in seconds.
    """

    def __init__(self, model: keras.Model, config: NetworkConfig,
                 buckets: Sequence[int] = DEFAULT_BUCKETS) -> None:
        if not buckets or list(buckets) != sorted(set(buckets)) or buckets[0] < 1:
            raise ValueError(f"buckets must be increasing positive sizes, not {buckets}")
        self.model = model
        self.config = config
        self.buckets = tuple(int(b) for b in buckets)
        self.trace_count = 0
        self._function = tf.function(self._forward, autograph=False)
        self._graphs: dict[int, object] = {}

    def _forward(self, obs: tf.Tensor, valid: tf.Tensor) -> tuple[tf.Tensor, tf.Tensor]:
        self.trace_count += 1  # Python side effect: runs only while tracing
        out = self.model(obs, training=False)
        scale = tf.constant(self.config.value_scale, tf.float32)
        if self.config.head == "q":
            q = masked_logits(out["q"] * scale, valid)
            return q, tf.argmax(q, axis=-1, output_type=tf.int32)
        return masked_softmax(out["policy_logits"], valid), out["value"] * scale

    def _graph(self, bucket: int):
        graph = self._graphs.get(bucket)
        if graph is None:
            graph = self._function.get_concrete_function(
                tf.TensorSpec((bucket, *self.config.input_shape), tf.float32),
                tf.TensorSpec((bucket, self.config.actions), tf.bool))
            self._graphs[bucket] = graph
        return graph

    @property
    def traces(self) -> int:
        """Traces tf.function itself counts (a cross-check of `trace_count`)."""
        return self._function.experimental_get_tracing_count()

    def _run(self, obs: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = obs.shape[0]
        b = self.bucket(n)
        if b != n:
            obs = np.concatenate([obs, np.zeros((b - n, *obs.shape[1:]), np.float32)])
            valid = np.concatenate([valid, np.zeros((b - n, valid.shape[1]), bool)])
        first, second = self._graph(b)(tf.constant(obs), tf.constant(valid))
        return first.numpy()[:n], second.numpy()[:n]
