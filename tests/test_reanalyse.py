"""Reanalyse (tat.actor.reanalyse): stored positions rebuilt on a real tat-server from their
episode's seed and moves, searched again inside a BatchedSearch, and the whole loop - actors,
replay, learner behind an access-controlled router - closing with `tat smoke --reanalyse`."""
from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from support.toy import UniformEvaluator
from tat.actor.config import ActorConfig, expire
from tat.actor.episodes import to_episode
from tat.actor.link import TatLink, open_links
from tat.actor.reanalyse import Position, ReanalyseJobs, positions_of, rebuild
from tat.actor.selfplay import BatchedSearch
from tat.bus.schemas import Episode, StoredPositions, decode, encode
from tat.replay.window import MoveWindow
from tat.run_config import RunConfig, RunSettingsError


def _played_episodes(address: tuple[str, int], k: int = 2) -> list[Episode]:
    links = open_links(address, k)
    try:
        search = BatchedSearch(links, UniformEvaluator(), expire(nodes_per_move=6), np.random.default_rng(4))
        trajectories = search.play(k)
    finally:
        for link in links:
            link.close()
    return [to_episode(t, episode_id=f"a.0.{i}", actor="a", agent="expire", weights_version=1, wall_time=1.0)
            for i, t in enumerate(trajectories)]


def _stored(episodes: list[Episode], n: int = 40) -> list[Position]:
    window = MoveWindow(capacity=10_000)
    for ep in episodes:
        window.add(ep)
    message = window.stored_positions(n, last=10_000, rng=np.random.default_rng(5))
    return positions_of(decode(encode(message), StoredPositions))  # as the actor receives them


class ListFeed:
    """A PositionFeed without the bus: the positions given, then none."""

    def __init__(self, positions: list[Position]) -> None:
        self.positions = list(positions)

    def take(self) -> Position | None:
        return self.positions.pop(0) if self.positions else None


@pytest.mark.timeout(120)
def test_stored_positions_rebuild_on_another_server_and_a_wrong_one_does_not(start_server) -> None:
    episodes = _played_episodes(start_server(seed=3).address)
    positions = _stored(episodes)
    assert len({p.move for p in positions}) > 5 and max(p.move for p in positions) > 10
    by_id = {ep.id: ep for ep in episodes}
    with TatLink(start_server(seed=8).address) as link:
        for p in positions:
            root = rebuild(link, p)
            assert root is not None, f"move {p.move} of {p.episode_id}"
            ep = by_id[p.episode_id]
            assert np.array_equal(root.observation.map, ep.maps[p.move])
            assert np.array_equal(root.valid, ep.valid[p.move])
        moved = replace(positions[0], target=(positions[0].target[0] ^ 1, positions[0].target[1]))
        assert rebuild(link, moved) is None  # not the stored state
        assert rebuild(link, positions[1]) is not None  # and the link is still in step
    late = max(positions, key=lambda p: p.move)
    with TatLink(start_server(seed=8, dt=0.5).address) as other_dt:
        assert rebuild(other_dt, late) is None  # another --dt reaches other states


@pytest.mark.timeout(120)
def test_a_reanalysis_slot_searches_stored_positions_and_plays_when_it_has_none(start_server) -> None:
    server = start_server(seed=3)
    episodes = _played_episodes(server.address)
    valid = {ep.id: ep.valid for ep in episodes}
    positions = _stored(episodes, n=6)[:3]
    links = open_links(server.address, 2)
    try:
        config = replace(expire(nodes_per_move=10), fast_fraction=0.99)
        probe = ReanalyseJobs(ListFeed(positions[:1]), config, np.random.default_rng(6), slots=1)  # type: ignore[arg-type]
        assert probe(1, links[1]) is None  # not a reanalysis slot
        job = probe(0, links[0])
        assert job is not None and job.search.full and job.search.budget == 10  # no playout cap: a full search
        assert probe(0, links[0]) is None  # the feed is empty
        jobs = ReanalyseJobs(ListFeed(positions), config, np.random.default_rng(6), slots=1)  # type: ignore[arg-type]
        search = BatchedSearch(links, UniformEvaluator(), config, np.random.default_rng(7), reanalysis=jobs)
        trajectories = search.play(3)
    finally:
        for link in links:
            link.close()
    assert jobs.started == 3 and jobs.mismatched == 0
    assert [p for p, _, _ in search.reanalysed] == positions  # slot 0 took them in order, then played
    for position, policy, value in search.reanalysed:
        assert policy.sum() == pytest.approx(1.0) and np.all(policy[~valid[position.episode_id][position.move]] == 0)
        assert np.isfinite(value)
    assert len(trajectories) == 3  # the episodes asked for were all played


def test_reanalyse_options_are_checked() -> None:
    assert ActorConfig(games=16, reanalyse=0.25).reanalyse_slots == 4
    assert ActorConfig(games=2, reanalyse=0.1).reanalyse_slots == 1  # at least one slot when asked
    assert ActorConfig(games=16).reanalyse_slots == 0
    for games, bad in ((16, 1.0), (16, -0.1), (16, 0.97), (2, 0.75), (1, 0.1)):  # some games must play
        with pytest.raises(ValueError, match="--reanalyse"):
            ActorConfig(games=games, reanalyse=bad)
    with pytest.raises(ValueError, match="DQN"):
        ActorConfig(agent="dqn", reanalyse=0.5)
    with pytest.raises(RunSettingsError, match="--schedule continuous"):
        RunConfig(reanalyse=0.25, schedule="thesis")


def test_a_malformed_call_is_refused_before_it_is_sent(server) -> None:
    with TatLink(server.address) as link:
        link.reset()
        with pytest.raises(ValueError, match="9 bytes"):
            link.send_call(b"\x60\xc0\x01")  # a seed cut short: its reply would never come
        assert link.step(0).reward == 1.0  # nothing was sent: the link is still in step


@pytest.mark.slow
def test_the_reanalyse_loop_closes() -> None:
    """Actors take positions from the replay, search them again, and the replay takes the new
    targets, through the router's access control (tat smoke runs secure)."""
    out = subprocess.run([sys.executable, "-m", "tat.cli", "smoke", "--reanalyse", "0.5", "--timeout", "150"],
                         capture_output=True, text=True, timeout=240)
    print(out.stdout)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "[ok] the replay took reanalysed targets" in out.stdout
