"""The actor service's own parts: DQN's ε, trajectories as replay episodes, the search's
counts in the heartbeat, and the DQN loop closing end to end (the EXPIRE loop is `make smoke`)."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from support.toy import UniformEvaluator
from tat.actor.config import expi, expire
from tat.actor.dqn_play import epsilon, epsilon_greedy
from tat.actor.episodes import to_episode
from tat.actor.link import open_links
from tat.actor.selfplay import BatchedSearch, SearchCounts
from tat.actor.service import ActorStats
from tat.bus.schemas import Episode, decode, encode


@pytest.mark.parametrize(("episode", "eps"), [(0, 1.0), (2000, 1.0), (2500, 0.75), (3000, 0.5), (3900, 0.05),
                                              (10**6, 0.05)])
def test_epsilon_follows_section_8_2_1(episode: int, eps: float) -> None:
    assert epsilon(episode) == pytest.approx(eps)


def test_epsilon_greedy_picks_only_valid_actions() -> None:
    rng = np.random.default_rng(0)
    valid = np.zeros((500, 10), bool)
    valid[:, [0, 3, 7]] = True
    greedy = np.full(500, 3)
    assert (epsilon_greedy(greedy, valid, 0.0, rng) == 3).all()
    explored = epsilon_greedy(greedy, valid, 1.0, rng)
    assert set(np.unique(explored)) == {0, 3, 7}


def test_a_searched_game_becomes_a_valid_replay_episode(server) -> None:
    links = open_links(server.address, 2)
    try:
        search = BatchedSearch(links, UniformEvaluator(), expire(nodes_per_move=4), np.random.default_rng(1))
        trajectories = search.play(2)
    finally:
        for link in links:
            link.close()
    for i, trajectory in enumerate(trajectories):
        episode = to_episode(trajectory, episode_id=f"a.0.{i}", actor="a", agent="expire", weights_version=3,
                             wall_time=trajectory.wall_time)
        back = decode(encode(episode), Episode)  # the replay's own validation
        assert back.moves == len(trajectory.actions) > 5
        assert back.maps.shape == (back.moves + 1, 13, 13)
        assert back.maps[0][6, 11] == 0x8F  # s_0: the main building at [6, 11], full health
        assert back.terminal and back.total_return == pytest.approx(sum(trajectory.rewards))
        assert np.allclose(back.policies.sum(axis=1), 1.0)


def test_the_heartbeat_reports_the_searchs_network_calls_and_transpositions(server) -> None:
    """A real graph search on the real tat-server: the running counts the learner's
    search/network_calls_per_move and search/transpositions_per_move divide by the moves."""
    counts: dict[bool, SearchCounts] = {}
    for graph in (False, True):
        links = open_links(server.address, 2)
        try:
            search = BatchedSearch(links, UniformEvaluator(), expi(nodes_per_move=100, graph=graph),
                                   np.random.default_rng(1))
            search.start(2)
            while search.running and search.moves < 20:
                search.round()
        finally:
            for link in links:
                link.close()
        counts[graph] = search.counts()
        assert counts[graph].network_calls == search.stats.leaves > 0  # every state the network saw, once
        assert counts[graph].moves >= 20 and counts[graph].simulations > counts[graph].moves
    assert counts[False].transpositions == 0 < counts[True].transpositions
    stats = ActorStats()
    stats.take(counts[True])
    values = stats.values("expi", games=2, spooled=0)
    assert values["actor/network_calls"] == counts[True].network_calls
    assert values["actor/transpositions"] == counts[True].transpositions
    assert values["actor/simulations"] == counts[True].simulations
    assert values["actor/moves_played"] == counts[True].moves
    assert "actor/network_calls" not in ActorStats().values("dqn", games=2, spooled=0)  # no search counts them


@pytest.mark.slow
def test_the_dqn_loop_closes() -> None:
    out = subprocess.run([sys.executable, "-m", "tat.cli", "smoke", "--agent", "dqn", "--timeout", "150"],
                         capture_output=True, text=True, timeout=240)
    print(out.stdout)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "tat smoke: passed" in out.stdout
