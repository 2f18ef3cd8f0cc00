"""The capacity ramp of `tat bench --only capacity`, run small: the real router, replay and
learner (tiny network) and a real actor recording the pool, then N = 4 and N = 8 synthetic
actors in two worker processes, with short windows."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from tat.bench.capacity import measure
from tat.bench.capacity_config import CapacityConfig
from tat.bench.capacity_render import TITLE, render
from tat.bench.capacity_step import quantile
from tat.bench.capacity_worker import weights_version
from tat.bus.schemas import Weights, encode

SMALL = CapacityConfig(actors=(4, 8), rate=2.0, workers=2, warmup_s=2.0, window_s=5.0, drain_s=15.0, heartbeat_s=1.0,
                       network="tiny", publish_every=5, pool_episodes=4, recorder_nodes=4,
                       max_ack_p99_s=30.0, max_lag_s=30.0)
"""Fast enough for a test (~40 s): more episodes per actor, so that the tiny learner trains and
publishes in every window; bounds wide, since the test machine may be busy."""


def test_a_small_ramp_stores_every_episode_and_renders_its_rows(tmp_path) -> None:
    cfg = replace(SMALL, root=tmp_path)
    result = measure(cfg)
    rows = result["rows"]
    assert result["stopped_by"] is None, result["stopped_by"]
    assert [r["actors"] for r in rows] == [4, 8]
    assert result["pool"]["episodes"] == 4 and result["pool"]["moves"] > 0
    for r in rows:
        assert r["sent"] > 0 and r["lost"] == 0 and r["stored"] == r["sent"], r
        assert r["acks"] > 0 and math.isfinite(r["ack_p99_s"]) and 0 < r["ack_p50_s"] <= r["ack_p99_s"], r
        assert r["stored_per_s"] > 0 and r["positions_per_s"] > r["stored_per_s"], r
        assert r["weights_invalid"] == 0 and r["weights_bytes"] > 0, r
        assert {"router", "replay", "learner", "workers"} <= set(r["cpu"]), r
        assert all(c["rss_mb"] > 0 for c in r["cpu"].values()), r
        assert r["dashboard"]["answered"], r["dashboard"]  # the learner's /api/summary, its bottleneck verdict
    fanned = [r["fanout"] for r in rows if r["fanout"]["versions"] > r["fanout"]["incomplete"]]
    assert fanned and all(math.isfinite(f["max_s"]) and f["max_s"] >= 0 for f in fanned), [r["fanout"] for r in rows]

    text = render(result, cfg)
    assert text.startswith(TITLE + "\n")
    for n in (4, 8):
        assert sum(line.startswith(f"| {n} | ") for line in text.splitlines()) == 2  # both tables
    assert "- What saturated first: " in text and "Busiest single processes then: " in text
    assert "ran to its last step (N = 8)" in text


def test_the_version_is_read_from_the_head_of_a_weights_message() -> None:
    payload = encode(Weights(37, "f" * 16, (np.zeros((300, 300), np.float32),), learner="l1"))
    assert weights_version(payload) == 37


def test_an_unacknowledged_episode_makes_the_quantile_infinite() -> None:
    assert quantile([0.1, 0.2, 0.3, 0.4], 0.5) == 0.2
    assert quantile([0.1] * 99 + [math.inf], 0.99) == 0.1
    assert quantile([0.1] * 98 + [math.inf] * 2, 0.99) == math.inf
    assert math.isnan(quantile([], 0.5))
