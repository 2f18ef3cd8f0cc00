"""A second inference engine for the actors: TensorFlow Lite with XNNPACK, shipped with TensorFlow.

`LiteInference` answers like `tat.net.network.Inference` (same call, buckets, warm-up, outputs
within 1e-5) through `tf.lite.Interpreter`, whose default delegate XNNPACK runs the ResNet's
convolutions faster than TensorFlow's kernels at the actor's small batches on one thread.

Weights: the converter takes ~1.5 s per model, too slow for every version the learner publishes
(one every few seconds). So the model is converted once per architecture, from a *probe* - the
same network with random values in every variable, so that no two constants coincide and the
converter merges none - and each constant buffer of the flatbuffer is matched to the parameter it
holds (`_Layout`): a convolution's kernel with its batch norm folded in (out, h, w, in), the folded
bias, a dense kernel (transposed) or bias. A new version is folded in numpy and written over a copy
of the flatbuffer at those offsets, then the interpreters are rebuilt: ~30 ms, not a conversion.
Every refresh is checked against TensorFlow's graph of the same model on a fixed batch; a version
the engine cannot reproduce within `TOLERANCE` raises `EngineMismatch` rather than play with a
wrong network.

`make_inference` picks the engine by name ("tf" or "tflite") and says clearly when one is missing.
TensorFlow 2.21 still ships `tf.lite.Interpreter` (XNNPACK on by default) but marks it deprecated
for ai-edge-litert's, whose Interpreter has the same API: should a later TensorFlow drop it, this
engine raises `EngineUnavailable` and the actors play on TensorFlow's, saying so.
"""
from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import keras
import numpy as np
import tensorflow as tf

from tat.net.architecture import ENGINES, NetworkConfig
from tat.net.network import DEFAULT_BUCKETS, BucketedEngine, Inference

TOLERANCE = 1e-5
"""Largest gap allowed between two engines' outputs (`output_gaps`)."""
CHECK_ROWS = 8
"""States of the fixed batch every refresh checks the engine on."""

_FLOAT32 = 0  # tflite TensorType.FLOAT32


class EngineUnavailable(RuntimeError):
    """The engine asked for cannot run here (no tf.lite, or the converter failed)."""


class EngineMismatch(RuntimeError):
    """The engine's outputs differ from the Keras model's by more than `TOLERANCE`."""


def make_inference(model: keras.Model, config: NetworkConfig, engine: str = "tf", threads: int = 1,
                   buckets: Sequence[int] = DEFAULT_BUCKETS) -> Engine:
    """The named engine over `model` (whose weights it serves); EngineUnavailable if it cannot run."""
    if engine == "tf":
        return Inference(model, config, buckets)
    if engine == "tflite":
        return LiteInference(model, config, threads=threads, buckets=buckets)
    raise ValueError(f"inference engine must be one of {', '.join(ENGINES)}, not {engine!r}")


# === The flatbuffer's constants and the weights they come from ============================


def _folded(model: keras.Model) -> dict[str, np.ndarray]:
    """Every constant the converter makes of `model`'s weights, by name, in tflite's layouts:
    conv kernels with their batch norm folded in (out, h, w, in), folded biases, dense kernels
    (out, in) and biases. Names follow `tat.net.network`: layer x_conv is normalised by x_bn."""
    out: dict[str, np.ndarray] = {}
    for layer in model.layers:
        if isinstance(layer, keras.layers.Conv2D):
            if not layer.name.endswith("_conv"):
                raise EngineUnavailable(f"conv layer {layer.name} does not follow <name>_conv + <name>_bn")
            bn = model.get_layer(layer.name[: -len("conv")] + "bn")
            gamma, beta, mean, var = (np.asarray(w, np.float64) for w in bn.get_weights())
            scale = gamma / np.sqrt(var + bn.epsilon)
            kernel = np.asarray(layer.get_weights()[0], np.float64) * scale  # (h, w, in, out)
            out[f"{layer.name}/kernel"] = np.ascontiguousarray(kernel.transpose(3, 0, 1, 2), np.float32)
            out[f"{layer.name}/bias"] = (beta - mean * scale).astype(np.float32)
        elif isinstance(layer, keras.layers.Dense):
            kernel, bias = layer.get_weights()
            out[f"{layer.name}/kernel"] = np.ascontiguousarray(np.asarray(kernel, np.float32).T)
            out[f"{layer.name}/bias"] = np.asarray(bias, np.float32)
    return out


def _probe(model: keras.Model, rng: np.random.Generator) -> None:
    """Random values in every variable of `model`, all distinct (variances positive)."""
    for weight in model.weights:
        shape = tuple(weight.shape)
        if weight.path.endswith("moving_variance") or weight.path.endswith("gamma"):
            value = rng.uniform(0.5, 1.5, shape)
        else:
            value = rng.normal(0.0, 0.1, shape)
        weight.assign(value.astype(np.float32))


def _convert(model: keras.Model, config: NetworkConfig) -> bytes:
    """The flatbuffer of `model` (weights frozen as constants, any batch size)."""
    spec = tf.TensorSpec((None, *config.input_shape), tf.float32)
    names = ("q",) if config.head == "q" else ("policy_logits", "value")

    def forward(obs: tf.Tensor) -> dict[str, tf.Tensor]:
        out = model(obs, training=False)
        return {name: out[name] for name in names}

    function = tf.function(forward, input_signature=[spec], autograph=False).get_concrete_function()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # Without a trackable object the converter freezes the variables into constants (and
        # folds the batch norms into the convolutions), which XNNPACK needs.
        converter = tf.lite.TFLiteConverter.from_concrete_functions([function])
        return converter.convert()


@dataclass(frozen=True)
class _Layout:
    """Where each folded parameter sits in the probe's flatbuffer."""

    template: bytes
    places: tuple[tuple[str, int, int], ...]
    """(parameter name, byte offset, byte length) of each weight-derived buffer."""

    @classmethod
    def of(cls, model: keras.Model, config: NetworkConfig, seed: int = 0) -> _Layout:
        """Convert a probe copy of `model`'s architecture and find its parameters' buffers."""
        from tensorflow.lite.python import schema_py_generated as schema

        probe = keras.models.clone_model(model)
        _probe(probe, np.random.default_rng(seed))
        try:
            template = _convert(probe, config)
        except Exception as exc:  # the converter's errors have no common type
            raise EngineUnavailable(f"TensorFlow Lite cannot convert {model.name}: {exc}") from exc
        wanted = _folded(probe)
        flat = schema.Model.GetRootAs(template, 0)
        graph = flat.Subgraphs(0)
        shapes: dict[int, tuple[int, ...]] = {}
        for i in range(graph.TensorsLength()):
            tensor = graph.Tensors(i)
            if tensor.Type() == _FLOAT32:
                shapes.setdefault(tensor.Buffer(), tuple(int(d) for d in tensor.ShapeAsNumpy()))
        places, found = [], set()
        for index, shape in shapes.items():
            buffer = flat.Buffers(index)
            if buffer.DataIsNone() or buffer.DataLength() == 0:
                continue
            tab = buffer._tab
            start = tab.Vector(tab.Offset(4))
            data = np.frombuffer(template, np.float32, buffer.DataLength() // 4, start).reshape(shape)
            for name, value in wanted.items():
                if name not in found and value.shape == shape and np.allclose(data, value, rtol=1e-4, atol=1e-6):
                    places.append((name, start, value.nbytes))
                    found.add(name)
                    break
        missing = sorted(set(wanted) - found)
        if missing:
            raise EngineUnavailable(f"the TensorFlow Lite model of {model.name} has no buffer for "
                                    f"{', '.join(missing)}: the converter folded them some other way")
        return cls(template, tuple(places))

    def write(self, model: keras.Model) -> bytes:
        """The flatbuffer holding `model`'s current weights."""
        folded = _folded(model)
        content = bytearray(self.template)
        view = np.frombuffer(content, np.uint8)
        for name, start, length in self.places:
            view[start: start + length] = folded[name].view(np.uint8).ravel()
        return bytes(content)


# === The engine ==================================================================


class LiteInference(BucketedEngine):
    """`Inference`'s interface through TensorFlow Lite: one interpreter per batch bucket.

    The Keras `model` stays the source of the weights: after `set_weights` on it, `refresh()`
    writes them into the interpreters (`tat.net.weights.Networks.load` does both).
    `refresh_s` is how long the last refresh took (fold, write, rebuild, check)."""

    def __init__(self, model: keras.Model, config: NetworkConfig, threads: int = 1,
                 buckets: Sequence[int] = DEFAULT_BUCKETS, check: bool = True) -> None:
        if not buckets or list(buckets) != sorted(set(buckets)) or buckets[0] < 1:
            raise ValueError(f"buckets must be increasing positive sizes, not {buckets}")
        if getattr(getattr(tf, "lite", None), "Interpreter", None) is None:
            raise EngineUnavailable(f"TensorFlow {tf.__version__} has no tf.lite.Interpreter: use --inference tf")
        self.model = model
        self.config = config
        self.buckets = tuple(int(b) for b in buckets)
        self.threads = threads if threads > 0 else None  # None: TFLite's default, one per core
        self.check = check
        began = time.perf_counter()
        self.layout = _Layout.of(model, config)
        self.layout_s = time.perf_counter() - began
        """Seconds the one conversion (of the probe) took."""
        self.refresh_s = 0.0
        self._content = b""
        self._interpreters: dict[int, tuple[tf.lite.Interpreter, int, dict[str, int]]] = {}
        rng = np.random.default_rng(1)
        self._check_batch = (rng.uniform(0.0, 2.0, (CHECK_ROWS, *config.input_shape)).astype(np.float32)
                             * np.asarray(config.input_divisors, np.float32),
                             rng.random((CHECK_ROWS, config.actions)) < 0.7)
        self._reference = Inference(model, config, buckets=(CHECK_ROWS,))
        """TensorFlow's graph of the same model, which `check` compares with (5 ms a call, where
        the eager model takes 55)."""
        self.refresh()

    def refresh(self) -> None:
        """Serve the model's current weights (after `set_weights`); EngineMismatch if this
        engine's outputs then differ from the Keras model's by more than `TOLERANCE`."""
        began = time.perf_counter()
        self._content = self.layout.write(self.model)
        built = sorted(self._interpreters)
        self._interpreters = {}
        for bucket in built:
            self._interpreter(bucket)
        if self.check:
            self._check()
        self.refresh_s = time.perf_counter() - began

    def _check(self) -> None:
        obs, valid = self._check_batch
        gaps = output_gaps(self.config, self(obs, valid), self._reference(obs, valid))
        if max(gaps.values()) > TOLERANCE:
            raise EngineMismatch(f"TensorFlow Lite's outputs differ from the Keras model's by "
                                 f"{', '.join(f'{k} {v:.1e}' for k, v in gaps.items())} (> {TOLERANCE:g})")

    def _interpreter(self, bucket: int) -> tuple[tf.lite.Interpreter, int, dict[str, int]]:
        """The interpreter of a bucket: (it, its input's index, its outputs' indices by head name)."""
        found = self._interpreters.get(bucket)
        if found is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # tf.lite.Interpreter's deprecation notice
                interpreter = tf.lite.Interpreter(model_content=self._content, num_threads=self.threads)
            source = interpreter.get_input_details()[0]["index"]
            interpreter.resize_tensor_input(source, [bucket, *self.config.input_shape], strict=True)
            interpreter.allocate_tensors()
            by_shape = {tuple(d["shape"][1:]): d["index"] for d in interpreter.get_output_details()}
            if self.config.head == "q":
                outputs = {"q": by_shape[(self.config.actions,)]}
            else:
                outputs = {"policy_logits": by_shape[(self.config.actions,)], "value": by_shape[()]}
            found = self._interpreters[bucket] = (interpreter, source, outputs)
        return found

    def _run(self, obs: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = obs.shape[0]
        b = self.bucket(n)
        if b != n:
            obs = np.concatenate([obs, np.zeros((b - n, *obs.shape[1:]), np.float32)])
        interpreter, source, outputs = self._interpreter(b)
        interpreter.set_tensor(source, obs)
        interpreter.invoke()
        return _outputs(self.config, {name: interpreter.get_tensor(i)[:n] for name, i in outputs.items()}, valid)


Engine = Inference | LiteInference
"""What serves the network's forward passes: TensorFlow's engine or TensorFlow Lite's."""


def _outputs(config: NetworkConfig, raw: dict[str, np.ndarray], valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What `Inference` returns, from the heads' raw outputs, in numpy: the masked softmax and
    the value in seconds, or the masked Q (seconds) and its argmax."""
    scale = np.float32(config.value_scale)
    if config.head == "q":
        q = np.where(valid, raw["q"] * scale, np.float32(-np.inf)).astype(np.float32)
        return q, np.argmax(q, axis=-1).astype(np.int32)
    logits = np.where(valid, raw["policy_logits"], np.float32(-np.inf))
    top = np.max(logits, axis=-1, keepdims=True)
    z = np.where(valid, np.exp(logits - np.where(np.isfinite(top), top, 0.0)), 0.0)
    total = z.sum(axis=-1, keepdims=True)
    probs = np.divide(z, total, out=np.zeros_like(z), where=total > 0).astype(np.float32)
    return probs, (raw["value"] * scale).astype(np.float32)


def output_gaps(config: NetworkConfig, mine: tuple[np.ndarray, np.ndarray],
                theirs: tuple[np.ndarray, np.ndarray]) -> dict[str, float]:
    """How far two engines' answers for one batch are apart, each to be within `TOLERANCE`:
    the probabilities (or the Q values, in value_scale units) absolutely, the values in the
    network's own units (seconds / value_scale), relatively beyond 1. Compared in seconds, two
    float32 engines cannot agree within 1e-5 on values of tens of seconds: TensorFlow's own
    answers for one state differ by ~1e-5 s between batch sizes."""
    scale = config.value_scale
    if config.head == "q":
        q0, q1 = theirs[0], mine[0]
        if not np.array_equal(np.isfinite(q0), np.isfinite(q1)):
            return {"q": np.inf}
        finite = np.isfinite(q0)
        return {"q": float(np.max(np.abs(q0[finite] - q1[finite]) / np.maximum(scale, np.abs(q0[finite])),
                                  initial=0.0))}
    return {"policy": float(np.max(np.abs(mine[0] - theirs[0]), initial=0.0)),
            "value": float(np.max(np.abs(mine[1] - theirs[1]) / np.maximum(scale, np.abs(theirs[1])), initial=0.0))}
