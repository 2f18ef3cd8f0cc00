"""An actor's episode replays from its seed and actions (docs/protocol.md "Seed"): the
search's draws between the moves change nothing, so every stored state can be rebuilt on
another server - what searching a stored position again needs."""
from __future__ import annotations

import numpy as np
import pytest
from test_selfplay_pipelined import RowEvaluator

from tat.actor.config import expire
from tat.actor.episodes import state_arrays, to_episode
from tat.actor.link import open_links
from tat.actor.selfplay import BatchedSearch
from tat.bus.schemas import Episode, decode, encode
from tat.sim.client import TatClient
from tat.sim.protocol import replay_inputs


@pytest.mark.timeout(120)
def test_an_actors_episodes_replay_from_their_seeds_on_another_server(start_server) -> None:
    played_on = start_server(seed=5, max_time=40)
    links = open_links(played_on.address, 2)
    try:
        driver = BatchedSearch(links, RowEvaluator(), expire(nodes_per_move=25), np.random.default_rng(3),
                               pipeline=True)
        trajectories = driver.play(2)
    finally:
        for link in links:
            link.close()
    episodes = [decode(encode(to_episode(t, episode_id=f"a.0.{i}", actor="a", agent="expire", weights_version=0,
                                         wall_time=t.wall_time)), Episode) for i, t in enumerate(trajectories)]
    assert len({ep.seed for ep in episodes}) == 2 and all(ep.seed is not None for ep in episodes)
    assert all(ep.moves > 10 for ep in episodes)  # past t = 5: the waves roam, the stream matters
    with TatClient(*start_server(seed=9, max_time=40).address) as other:
        for ep in episodes:
            assert ep.seed is not None
            replies = other.pipeline(replay_inputs(ep.seed, ep.actions))
            states = [replies[0]] + replies[2::2]  # the reset, then each move's (after its seed's)
            maps, gold, target, valid = state_arrays(states)
            assert np.array_equal(maps, ep.maps) and np.array_equal(gold, ep.gold)
            assert np.array_equal(target, ep.target) and np.array_equal(valid, ep.valid)
            assert [o.reward for o in replies[2::2]] == ep.rewards.tolist()
            assert not any(o.rejected for o in replies)
            # unseeded, the same actions meet other futures
            unseeded = other.pipeline(bytes((0x20,)) + bytes(ep.actions.tolist()))
            assert [o.raw for o in unseeded[1:]] != [o.raw for o in replies[2::2]]
