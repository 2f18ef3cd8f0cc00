"""Kept weights (the best evaluated version and every N-th) and `tat export`: models that load
in plain Keras and TensorFlow and compute what the project's own inference computes."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import keras
import numpy as np
import pytest

from tat.bus.schemas import Weights, encode
from tat.evaluator.kept import KeptWeights
from tat.learner.config import network_config
from tat.net.network import Inference, build_model, get_weights

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def _weights(version: int, seed: int) -> Weights:
    keras.utils.set_random_seed(seed)
    config = network_config("tiny", "expire")
    model = build_model(config)
    for layer in model.layers:  # heads start at zero: make the outputs depend on the input
        if layer.name in ("policy_logits", "value_dense"):
            layer.kernel.assign(np.random.default_rng(seed).normal(size=layer.kernel.shape).astype(np.float32))
    w = get_weights(model, config, version)
    return Weights(w.version, w.fingerprint, w.arrays, episodes=3, train_time=60.0 * version)


def test_the_best_and_every_nth_version_are_kept(tmp_path: Path) -> None:
    kept = KeptWeights(tmp_path, keep_every=10)
    assert kept.consider(_weights(0, 0), 25.0) == [kept.path(0)]  # a tenth, and the best so far
    assert kept.path("best") == kept.path(0)
    assert kept.consider(_weights(3, 1), 31.0) == [kept.path(3)]
    assert kept.consider(_weights(7, 2), 28.0) == []  # worse, not a tenth
    assert kept.consider(_weights(10, 3), 30.0) == [kept.path(10)]
    assert kept.consider(_weights(12, 4), 33.0) == [kept.path(12)]  # the new best: v3's file goes, v0 stays
    assert kept.best()["version"] == 12 and kept.load("best").version == 12 and kept.load(10).version == 10
    assert sorted(p.name for p in kept.folder.iterdir()) == ["best.json", "v000000000.weights",
                                                             "v000000010.weights", "v000000012.weights"]
    assert not list(kept.folder.glob("*.tmp"))
    with pytest.raises(FileNotFoundError, match="kept: v000000000, v000000010, v000000012"):
        kept.load(7)


def test_the_best_record_always_names_a_whole_file_of_its_version(tmp_path: Path) -> None:
    """A crash between the best's two writes (its file, then best.json) leaves the previous
    best whole and named; best.json is never ahead of, or behind, the file it names."""
    kept = KeptWeights(tmp_path, keep_every=100)
    kept.consider(_weights(1, 0), 30.0)
    kept.path(2).write_bytes(encode(_weights(2, 1)))  # as if v2's file was written, then the process died
    assert kept.best()["version"] == 1 and kept.load("best").version == 1
    kept.consider(_weights(2, 1), 35.0)  # the next run keeps v2 properly
    assert kept.load("best").version == 2 and not kept.path(1).exists()


def test_an_exported_model_loads_without_the_project(tmp_path: Path) -> None:
    store, out = tmp_path / "eval", tmp_path / "exported"
    weights = _weights(4, 5)
    KeptWeights(store).consider(weights, 33.0)
    done = subprocess.run([sys.executable, "-m", "tat.cli", "export", "--store", str(store), "--out", str(out)],
                          capture_output=True, text=True, timeout=150)
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "model.json").read_text())["version"] == 4
    rng = np.random.default_rng(0)
    obs = (rng.uniform(0, 1, (3, 13, 13, 8)) * [500, 100, 500, 100, 500, 30, 1, 80]).astype(np.float32)
    np.save(tmp_path / "obs.npy", obs)
    # A fresh interpreter that imports Keras and TensorFlow only, never tat.
    script = (
        "import sys, numpy as np, keras, tensorflow as tf\n"
        f"obs = np.load({str(tmp_path / 'obs.npy')!r})\n"
        f"m = keras.saving.load_model({str(out / 'model.keras')!r})\n"
        "k = m(obs, training=False)\n"
        f"loaded = tf.saved_model.load({str(out / 'saved_model')!r})\n"  # kept: serve needs it alive
        "s = loaded.serve(tf.constant(obs))\n"
        "np.savez(sys.argv[1], k_logits=k['policy_logits'], k_value=k['value'], s_logits=s['policy_logits'], "
        "s_value=s['value'])\n"
        "assert 'tat' not in sys.modules\n")
    result = tmp_path / "out.npz"
    plain = subprocess.run([sys.executable, "-c", script, str(result)], capture_output=True, text=True, timeout=150,
                           cwd=tmp_path)
    assert plain.returncode == 0, plain.stderr[-3000:]
    got = np.load(result)
    config = network_config("tiny", "expire")
    model = build_model(config)
    model.set_weights(list(weights.arrays))
    ours = model(obs, training=False)
    for prefix in ("k", "s"):
        np.testing.assert_allclose(got[f"{prefix}_logits"], ours["policy_logits"].numpy(), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(got[f"{prefix}_value"], ours["value"].numpy(), rtol=1e-4, atol=1e-5)
    probs, seconds = Inference(model, config)(obs, np.ones((3, 10), bool))
    np.testing.assert_allclose(seconds, got["k_value"] * config.value_scale, rtol=1e-4)


def test_export_of_a_version_not_kept_is_one_line(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "tat.cli", "export", "--store", str(tmp_path), "--version", "3",
                           "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and done.stderr.startswith("tat export: no kept weights v000000003.weights")


def test_eval_plays_a_kept_version_once(tmp_path: Path) -> None:
    store = tmp_path / "eval"
    KeptWeights(store).consider(_weights(2, 7), 30.0)
    cli = [sys.executable, "-m", "tat.cli", "eval", "--store", str(store), "--episodes", "4", "--max-time", "30",
           "--seed", "3", "--weights"]
    done = subprocess.run([*cli, "best"], capture_output=True, text=True, timeout=150)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("version 2 (tiny/policy_value, 2 training minutes): mean return")
    assert "over 4 network-only episodes" in done.stdout
    missing = subprocess.run([*cli, "9"], capture_output=True, text=True, timeout=60)
    assert missing.returncode == 1 and missing.stderr.startswith("tat eval --weights: no kept weights")


def test_eval_with_search_plays_both_agents_on_the_same_seeds(tmp_path: Path) -> None:
    """`tat eval --weights best --with-search`: the network alone and with the actor's search,
    each on a fresh server with one seed. Its network-alone half is exactly the thesis's metric
    on that seed (`tat eval --weights best --seed 3`), and the whole is reproducible."""
    store = tmp_path / "eval"
    KeptWeights(store).consider(_weights(2, 7), 30.0)
    base = [sys.executable, "-m", "tat.cli", "eval", "--store", str(store), "--episodes", "3", "--max-time", "120",
            "--weights", "best", "--json"]
    search = ["--with-search", "--nodes", "6", "--rollout-weight", "0.5"]

    def run(*extra: str) -> dict:
        done = subprocess.run([*base, *extra], capture_output=True, text=True, timeout=150)
        assert done.returncode == 0, done.stderr[-3000:]
        return json.loads(done.stdout)

    alone = run("--seed", "3")
    both = run("--seed", "3", *search)
    assert both["seed"] == 3 and both["nodes"] == 6 and both["agent"] == "expire" and both["version"] == 2
    assert both["network"] == alone["network"]  # the same worlds as the thesis's metric
    searched = both["searched"]
    assert searched["episodes"] == 3 and 0 < searched["mean"] < 120.0 and searched["moves"] >= 3  # the base fell
    assert searched["std"] > 0 and both["network"]["std"] > 0  # three different worlds, each played out
    assert run("--seed", "3", *search) == both  # one seed, the same games
    refused = subprocess.run([*base[:-3], "--with-search"], capture_output=True, text=True, timeout=60)
    assert refused.returncode != 0 and "--with-search only with --weights" in refused.stderr
