"""Playout-cap randomisation (KataGo; SearchConfig.fast_fraction): some moves are searched
with few simulations and no root noise, played but never trained on."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from support.bus import make_episode
from support.mdps import GAMBLE, run_search
from support.toy import ModelEnvironment, UniformEvaluator
from tat.actor.config import ActorConfig, expi
from tat.actor.game import Game
from tat.actor.leaf import evaluate_requests
from tat.bus.schemas import Episode, decode, encode
from tat.replay.messages import Positions
from tat.replay.window import MoveWindow


def test_without_it_every_move_is_a_full_search_and_draws_no_random_number() -> None:
    config = expi(nodes_per_move=30)
    a = run_search(ModelEnvironment(GAMBLE, np.random.default_rng(4)), config, UniformEvaluator(), seed=4)
    assert a.full and a.budget == 30 and a.root.N == 30
    rng = np.random.default_rng(4)
    rng.dirichlet(np.full(3, config.dirichlet_alpha))  # the root noise: the only draw of a one-move search
    assert a.rng.random() == rng.random()  # so the thesis's search is the same bit for bit


def test_fast_moves_get_their_budget_and_no_noise_full_ones_both() -> None:
    config = expi(nodes_per_move=40, fast_fraction=0.75, fast_nodes=6)
    full = fast = 0
    for seed in range(200):
        search = run_search(ModelEnvironment(GAMBLE, np.random.default_rng(seed)), config, UniformEvaluator(),
                            seed=seed)
        noiseless = bool(np.all(search.root.prior == pytest.approx(1 / 3)))
        if search.full:
            full += 1
            assert search.root.N == 40 and not noiseless
        else:
            fast += 1
            assert search.root.N == 6 and noiseless
    assert 0.65 < fast / 200 < 0.85 and full + fast == 200


def test_a_game_marks_its_fast_moves_and_the_episode_carries_them() -> None:
    config = expi(nodes_per_move=20, fast_fraction=0.5, fast_nodes=4)
    marks = []
    for seed in range(30):
        game = Game(ModelEnvironment(GAMBLE, np.random.default_rng(seed)), config, np.random.default_rng(seed))
        while (request := game.next_request()) is not None:
            prior, value = evaluate_requests(UniformEvaluator(), [request])
            game.incorporate(prior[0], value[0])
        trajectory = game.trajectory()
        assert len(trajectory.trained) == len(trajectory.actions)
        marks += trajectory.trained
    assert 0 < sum(marks) < len(marks)

    ep = make_episode("a", 1, moves=4)
    assert ep.trained is None and decode(encode(ep), Episode).trained is None  # all trained: nothing sent
    marked = dataclasses.replace(ep, trained=np.array([True, False, False, True]))
    assert decode(encode(marked), Episode).trained.tolist() == [True, False, False, True]


def test_fast_moves_are_no_positions_for_the_replay_nor_the_thesis_schedule() -> None:
    ep = dataclasses.replace(make_episode("a", 1, moves=6), trained=np.array([True, False, True, False, False, True]))
    window = MoveWindow(1000)
    window.add(ep)
    window.add(dataclasses.replace(make_episode("a", 2, moves=3), trained=np.zeros(3, bool)))  # nothing to train on
    assert window.total == 3 and window.available(1000) == 3
    batch = window.sample_positions(300, 1000, np.random.default_rng(0))
    to_go = ep.returns_to_go()
    assert set(np.round(batch.values, 4).tolist()) == {round(float(to_go[t]), 4) for t in (0, 2, 5)}
    thesis = Positions.from_episodes([ep])
    assert len(thesis) == 3 and thesis.values.tolist() == pytest.approx(to_go[[0, 2, 5]].tolist())
    np.testing.assert_array_equal(thesis.maps, ep.maps[[0, 2, 5]])
    np.testing.assert_array_equal(thesis.policies, ep.policies[[0, 2, 5]])


def test_the_options_are_checked() -> None:
    for bad, says in (({"fast_fraction": 1.0}, "--fast-fraction"), ({"fast_nodes": 0}, "--fast-nodes")):
        with pytest.raises(ValueError, match=says):
            ActorConfig(**bad)
        with pytest.raises(ValueError, match=says):
            expi(**bad)
