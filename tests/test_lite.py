"""The second inference engine (`tat.net.lite`): TensorFlow Lite answers as TensorFlow does,
within 1e-5, at every batch size and after every weights version, falls back cleanly, and
plays real moves against a real tat-server."""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import pytest
import zenoh

from support.bus import endpoint, free_port
from tat.actor.config import ActorConfig
from tat.actor.leaf import NetworkEvaluator
from tat.actor.link import open_links
from tat.actor.profile import default_search
from tat.actor.selfplay import BatchedSearch
from tat.actor.service import ActorService
from tat.bus.schemas import Weights as WeightsMessage
from tat.bus.session import make_config
from tat.net import lite
from tat.net.engine_bench import random_inputs, random_network
from tat.net.lite import TOLERANCE, EngineMismatch, LiteInference, make_inference, output_gaps
from tat.net.network import Inference, Weights, get_weights, preset
from tat.net.weights import Networks

BATCHES = (1, 3, 16, 64, 300)  # 300: more than the largest bucket, so split into calls


def _valid(n: int, rng: np.random.Generator) -> np.ndarray:
    valid = rng.random((n, 10)) < 0.6
    valid[::7] = True   # some rows all valid
    valid[5::11] = False  # and some with none: probabilities 0 (Q: -inf) both ways
    return valid


def _assert_equal(config, mine, theirs) -> None:
    gaps = output_gaps(config, mine, theirs)
    assert max(gaps.values()) <= TOLERANCE, gaps
    if config.head == "q":
        assert np.array_equal(np.isinf(mine[0]), np.isinf(theirs[0]))
    else:
        assert np.array_equal(mine[0] == 0, theirs[0] == 0)  # invalid actions exactly 0 in both


@pytest.fixture(scope="module", params=["policy_value", "q"])
def tiny(request):
    config = preset("tiny", request.param)
    model = random_network(config, 4)
    return config, model, Inference(model, config), LiteInference(model, config)


def test_both_engines_agree_at_every_batch_size(tiny) -> None:
    config, _, tf_engine, lite_engine = tiny
    rng = np.random.default_rng(0)
    for n in BATCHES:
        obs, valid = random_inputs(config, n, rng), _valid(n, rng)
        _assert_equal(config, lite_engine(obs, valid), tf_engine(obs, valid))
    if config.head == "q":  # the greedy actions too, where the rows have valid actions
        obs, valid = random_inputs(config, 64, rng), np.ones((64, 10), bool)
        assert np.array_equal(lite_engine(obs, valid)[1], tf_engine(obs, valid)[1])


def test_the_resnet20_agrees_too() -> None:
    config = preset("default")
    model = random_network(config, 2)
    rng = np.random.default_rng(1)
    tf_engine, lite_engine = Inference(model, config), make_inference(model, config, "tflite")
    for n in (1, 16, 64):
        obs, valid = random_inputs(config, n, rng), _valid(n, rng)
        mine, theirs = lite_engine(obs, valid), tf_engine(obs, valid)
        _assert_equal(config, mine, theirs)
        assert np.abs(mine[1] - theirs[1]).max() < 1e-3  # seconds: float32 at tens of seconds


def _version(config, seed: int, version: int) -> tuple[WeightsMessage, Inference]:
    """A weights message of a fresh random network, and TensorFlow's engine holding them."""
    model = random_network(config, seed)
    weights: Weights = get_weights(model, config, version)
    message = WeightsMessage(version=version, fingerprint=weights.fingerprint, arrays=weights.arrays, learner="l")
    return message, Inference(model, config)


def test_each_weights_version_reaches_the_lite_engine() -> None:
    config = preset("tiny")
    networks = Networks(("tiny",), heads=("policy_value",), engine="tflite")
    rng = np.random.default_rng(2)
    served = None
    for version, seed in enumerate((5, 6, 7)):
        message, reference = _version(config, seed, version)
        name, inference = networks.serve(message)
        assert name == "tiny/policy_value" and isinstance(inference, LiteInference)
        assert served is None or inference is served  # the same engine, refreshed in place
        served = inference
        assert networks.load_s < 2.0  # ~40 ms for ResNet-20 (docs/benchmarks.md)
        for n in (1, 16, 64):
            obs, valid = random_inputs(config, n, rng), _valid(n, rng)
            _assert_equal(config, inference(obs, valid), reference(obs, valid))


def test_an_engine_that_cannot_convert_gives_way_to_tensorflow(monkeypatch, caplog) -> None:
    def refuse(*args, **kwargs):
        raise lite.EngineUnavailable("no converter here")

    monkeypatch.setattr(lite._Layout, "of", classmethod(refuse))
    message, _ = _version(preset("tiny"), 8, 1)
    with caplog.at_level(logging.ERROR):
        _, inference = Networks(("tiny",), heads=("policy_value",), engine="tflite").serve(message)
    assert isinstance(inference, Inference)
    assert "no converter here" in caplog.text and "TensorFlow's serves it" in caplog.text


def test_a_version_the_engine_gets_wrong_is_refused(monkeypatch) -> None:
    config = preset("tiny")
    model = random_network(config, 9)
    engine = LiteInference(model, config)
    write = lite._Layout.write

    def corrupt(self, model):  # a layout that puts the weights in the wrong places
        content = bytearray(write(self, model))
        _, start, length = self.places[0]
        content[start: start + length] = bytes(length)
        return bytes(content)

    monkeypatch.setattr(lite._Layout, "write", corrupt)
    with pytest.raises(EngineMismatch, match="differ"):
        engine.refresh()


def test_unknown_engines_are_refused() -> None:
    with pytest.raises(ValueError, match="--inference"):
        ActorConfig(inference="onnx", actor_id="a")
    with pytest.raises(ValueError, match="inference engine"):
        Networks(engine="onnx")
    assert ActorConfig(actor_id="a").inference == "tflite"


def test_the_actor_plays_real_moves_with_the_lite_engine(server) -> None:
    """EXPIRE with the Gumbel root and rollouts (the actor's defaults, smaller) on a real
    tat-server, every leaf answered by TensorFlow Lite; TensorFlow agrees on every leaf."""
    config = preset("tiny")
    model = random_network(config, 3)
    tf_engine, lite_engine = Inference(model, config), LiteInference(model, config)
    seen: list[tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]] = []

    class Recording(NetworkEvaluator):
        def evaluate(self, features, valid):
            out = super().evaluate(features, valid)
            seen.append((features, valid, out))
            return out

    search = replace(default_search(), nodes_per_move=8)
    assert search.redundancy and search.root_selection == "gumbel" and search.rollout_weight == 0.5
    links = open_links(server.address, 3)
    try:
        driver = BatchedSearch(links, Recording(lite_engine), search, np.random.default_rng(1))
        driver.start(3)
        while driver.running and driver.moves < 9:
            driver.round()
    finally:
        for link in links:
            link.close()
    assert driver.moves >= 9 and driver.simulations > 50 and len(seen) > 20
    for features, valid, out in seen:
        _assert_equal(config, out, tf_engine(features, valid))
    for game in driver.games:
        assert game is not None and game.search.root.N > 0


def test_the_actor_swaps_each_new_version_into_the_lite_engine(tmp_path) -> None:
    """The actor service's own path: a version offered on its feed, taken between rounds by
    `swap_weights`, served by TensorFlow Lite with the version's weights; then the next one."""
    config = preset("tiny")
    with zenoh.open(make_config([], [endpoint(free_port())], "peer")) as session:
        service = ActorService(ActorConfig(actor_id="a", spool_dir=tmp_path), session)
        try:
            rng = np.random.default_rng(3)
            for version, seed in ((1, 11), (2, 12)):
                message, reference = _version(config, seed, version)
                service.feed.offer(message)
                assert service.swap_weights() and service.stats.weights_version == version
                assert isinstance(service.inference, LiteInference)
                assert 0 < service.stats.weights_load_s < 2.0
                obs, valid = random_inputs(config, 16, rng), _valid(16, rng)
                _assert_equal(config, service.inference(obs, valid), reference(obs, valid))
        finally:
            service.close()
