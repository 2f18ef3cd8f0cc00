"""The search wired to the real tat-server through `TatEnvironment` (skipped if not built)."""
from __future__ import annotations

import numpy as np
import pytest

from tat.actor.config import expire
from tat.actor.leaf import NetworkEvaluator
from tat.actor.selfplay import BatchedSearch
from tat.actor.simulator import Environment, TatEnvironment


@pytest.fixture
def client():
    from tat.sim.client import TatClient
    from tat.sim.launcher import ServerNotFoundError, find_binary

    try:
        find_binary()
    except ServerNotFoundError:
        pytest.skip("tat-server is not built")
    with TatClient(seed=1, max_time=8) as c:
        yield c


def test_expire_self_play_episode_on_the_server(client):
    from tat.net.network import Inference, NetworkConfig, build_model

    config = NetworkConfig(filters=(4,), blocks_per_stage=1)  # real 13x13x8 input, tiny body
    env = TatEnvironment(client)
    assert isinstance(env, Environment)
    evaluator = NetworkEvaluator(Inference(build_model(config), config, buckets=(1,)))
    driver = BatchedSearch([env], evaluator, expire(nodes_per_move=20), np.random.default_rng(0))
    (trajectory,) = driver.play(episodes=1)
    # max_time 8 s at dt 1 s: at most 8 moves, one second of survival each.
    assert 1 <= len(trajectory.samples) <= 8
    assert trajectory.total_return == pytest.approx(len(trajectory.samples), abs=1.0)
    assert trajectory.samples[0].features.shape == (13, 13, 8)
    assert driver.simulations > 0 and driver.stats.rounds > 0
