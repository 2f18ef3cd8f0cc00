"""The learner's device (tat/learner/device.py): the rule on described GPUs (this machine has
none, so the GPU branch is checked on descriptions), the CPU fallback as `tat learner` gets
it, a real tiny learner trained a step in float32 and, forced, in mixed precision with XLA
(the GPU's path, run on the CPU: float32 weights, outputs and checkpoints either way), and a
GPU asked for where there is none: one line, no traceback."""
from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
import zenoh

from support.bus import make_episode
from tat.bus.session import make_config
from tat.learner import bench
from tat.learner.config import LearnerConfig
from tat.learner.device import BATCH_SIZES, DeviceError, Gpu, choose, decide
from tat.learner.service import LearnerService
from tat.learner.training import LossTotals
from tat.net.network import get_weights
from tat.replay.messages import Positions
from tat.replay.window import MoveWindow

pytestmark = pytest.mark.timeout(120)

VOLTA = Gpu("/physical_device:GPU:0", "Tesla V100-SXM2-16GB", (7, 0))
PASCAL = Gpu("/physical_device:GPU:0", "Tesla P100-PCIE-16GB", (6, 0))


# === The rule ==========================================================================

@pytest.mark.parametrize("gpus, accelerator, want", [
    # (visible, --accelerator) -> (kind, mixed precision, XLA, batch) with the rest on auto
    ((), "auto", ("cpu", False, False, 32)),
    ((), "cpu", ("cpu", False, False, 32)),
    ((VOLTA,), "auto", ("gpu", True, True, 512)),
    ((VOLTA,), "gpu", ("gpu", True, True, 512)),
    ((PASCAL,), "auto", ("gpu", False, True, 512)),  # no tensor cores: float32 is as fast
    ((Gpu("/physical_device:GPU:0"),), "auto", ("gpu", False, True, 512)),  # capability unknown: no guess
    ((VOLTA,), "cpu", ("cpu", False, False, 32)),  # asked for the CPU: the GPU is left alone
])
def test_auto_settings_follow_the_device(gpus, accelerator, want) -> None:
    d = decide(accelerator, "auto", "auto", None, gpus)
    assert (d.kind, d.mixed_precision, d.xla, d.batch_size) == want
    assert d.batch_size == BATCH_SIZES[d.kind]
    assert d.dtype_policy == ("mixed_float16" if d.mixed_precision else "float32")


def test_a_setting_given_is_obeyed_whatever_the_device() -> None:
    assert decide("auto", "off", "off", 128, (VOLTA,)).describe() == \
        "GPU 0 (Tesla V100-SXM2-16GB, compute 7.0), float32, no XLA, batch 128"
    cpu = decide("cpu", "on", "on", None, ())  # slower there, but it can be measured
    assert (cpu.mixed_precision, cpu.xla, cpu.xla_batch, cpu.batch_size) == (True, True, 32, 32)
    assert decide("cpu", "off", "off", 8, ()).xla_batch is None


def test_a_gpu_asked_for_and_missing_is_an_error_that_says_what_to_do() -> None:
    with pytest.raises(DeviceError, match="TensorFlow sees no GPU") as caught:
        decide("gpu", "auto", "auto", None, ())
    assert "\n" not in str(caught.value) and "--accelerator auto or cpu" in str(caught.value)


def test_bad_settings_are_refused_by_the_config() -> None:
    for field in ("accelerator", "mixed_precision", "xla"):
        with pytest.raises(ValueError, match=field):
            LearnerConfig(**{field: "yes"})
    with pytest.raises(ValueError, match="batch_size must be > 0"):
        LearnerConfig(batch_size=0)


# === On this machine ===================================================================

def test_this_machine_falls_back_to_the_cpu_in_float32_without_xla() -> None:
    import tensorflow as tf

    if tf.config.list_physical_devices("GPU"):
        pytest.skip("a GPU is visible here: the fallback is the rule's test above")
    d = choose()
    assert (d.kind, d.description, d.dtype_policy, d.xla, d.batch_size) == ("cpu", "CPU", "float32", False, 32)
    assert choose(xla="on").xla  # unless asked


def _positions(n: int) -> Positions:
    return Positions.from_episodes([make_episode("d", i, moves=n // 4) for i in range(4)])


def _train_one_step(device, tmp_path: Path | None = None) -> LearnerService:
    config = LearnerConfig(network="tiny", seed=3, checkpoint_dir=tmp_path, batch_size=device.batch_size)
    with zenoh.open(make_config([], [], "peer")) as session:
        service = LearnerService(config, session, device)
        before = [w.copy() for w in service.model.get_weights()]
        losses = service.trainer.trainer.train_batch(_positions(device.batch_size))
        assert all(np.isfinite(v) for v in losses.values()), losses
        after = service.model.get_weights()
        assert any(not np.array_equal(a, b) for a, b in zip(before, after)), "the step changed nothing"
    return service


def test_a_tiny_learner_on_the_cpu_trains_a_step_in_float32() -> None:
    service = _train_one_step(choose(batch_size=8))
    assert service.config.batch_size == 8 and service.device.kind == "cpu"
    assert service.model.get_layer("stem_conv").compute_dtype == "float32"
    assert service.trainer.trainer._train.compiled is None  # no XLA unless asked
    assert int(service.optimizer.iterations) == 1


def test_mixed_precision_and_xla_keep_weights_outputs_and_checkpoints_float32(tmp_path: Path) -> None:
    """The GPU's path, forced on the CPU: the body computes in float16, the heads and the
    losses in float32; the weights the actors get are float32, and a checkpoint moves
    between a float32 learner and this one both ways."""
    service = _train_one_step(decide("cpu", "on", "on", 8, ()), tmp_path)
    model, step = service.model, service.trainer.trainer._train
    assert model.get_layer("stem_conv").compute_dtype == "float16"
    assert model.get_layer("policy_logits").compute_dtype == "float32"
    out = model(_positions(8).features()[:2], training=False)
    assert {k: v.dtype.name for k, v in out.items()} == {"policy_logits": "float32", "value": "float32"}
    assert {a.dtype for a in get_weights(model, service.net, 1).arrays} == {np.dtype(np.float32)}
    assert int(service.optimizer.iterations) == 1  # the scaled loss's step was finite: not skipped
    assert step.compiled.experimental_get_tracing_count() == 1 and step.plain.experimental_get_tracing_count() == 0
    service.trainer.trainer.train_batch(_positions(8).take(np.arange(5)))  # a short batch: no new compilation
    assert step.compiled.experimental_get_tracing_count() == 1 and step.plain.experimental_get_tracing_count() == 1
    service._checkpoint()

    with zenoh.open(make_config([], [], "peer")) as session:
        plain = LearnerService(LearnerConfig(network="tiny", checkpoint_dir=tmp_path), session,
                               decide("cpu", "off", "off", None, ()))
        assert all(np.array_equal(a, b) for a, b in zip(plain.model.get_weights(), model.get_weights()))
        assert int(plain.optimizer.iterations) == 2 and plain.fingerprint == service.fingerprint
        plain.trainer.trainer.train_batch(_positions(32))
        plain._checkpoint()
        again = LearnerService(LearnerConfig(network="tiny", checkpoint_dir=tmp_path), session,
                               decide("cpu", "on", "on", 8, ()))
        assert int(again.optimizer.iterations) == 3


def test_a_dqn_learner_steps_under_mixed_precision_and_xla() -> None:
    config = LearnerConfig(agent="dqn", network="tiny", seed=2, batch_size=8)
    window = MoveWindow(5000)
    window.add(make_episode("q", 1, moves=12, agent="dqn"))
    t = window.sample_transitions(8, 5000, np.random.default_rng(0))
    with zenoh.open(make_config([], [], "peer")) as session:
        service = LearnerService(config, session, decide("cpu", "on", "on", 8, ()))
        totals = LossTotals.empty()
        assert service.trainer.trainer.step(t, 2, totals) == 2 and int(service.optimizer.iterations) == 2
        assert np.isfinite(totals.means()["losses/q"])
        assert service.target is not None and service.target.get_layer("stem_conv").compute_dtype == "float16"
        assert {w.dtype for w in service.model.get_weights()} == {np.dtype(np.float32)}


# === The command line ==================================================================

@pytest.mark.slow
def test_tat_learner_asked_for_a_gpu_without_one_says_so_in_one_line() -> None:
    import tensorflow as tf

    if tf.config.list_physical_devices("GPU"):
        pytest.skip("a GPU is visible here")
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("TAT_")}, "TAT_ACCELERATOR": "gpu"}
    proc = subprocess.run([sys.executable, "-m", "tat.cli", "learner", "--network", "tiny", "--dashboard", "off"],
                          capture_output=True, text=True, timeout=90, env=env)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("tat learner: --accelerator gpu, but TensorFlow sees no GPU")


def test_the_bench_reports_its_device_and_takes_the_learners_settings() -> None:
    out = io.StringIO()
    with redirect_stdout(out):
        assert bench.main(["--network", "tiny", "--batch", "8", "--seconds", "0.2", "--accelerator", "cpu",
                           "--xla", "on"]) == 0
    doc = json.loads(out.getvalue())
    assert doc["device"] == {"kind": "cpu", "description": "CPU", "dtype_policy": "float32", "xla": True}
    (row,) = doc["rows"]
    assert row["batch"] == 8 and row["samples_per_s"] > 0
