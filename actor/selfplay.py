"""K self-play games sharing one network call per round, their server calls pipelined.

`BatchedSearch` keeps K games (`tat.actor.game.Game`) on K environments in lock-step. A
round advances every game until it reaches a leaf, then answers all leaves with ONE
evaluator call (minigo's strategies.py). Getting there is a sequence of *stages*: each
stage collects the pending environment call of every game that is still descending (a
"restore + a" or a one-action step), runs them all - on a `PipelinedEnvironment` that is
one write per game, then one read per game, so the K round trips overlap instead of
queueing - and feeds each game its outcome. A game that ends its episode is replaced by a
new one in the same slot, within the same round. With `reanalysis` given, a slot may take a
stored position to search again instead of a new episode (`tat.actor.reanalyse`): its
search's leaves share the rounds' network calls like any game's, and its result lands in
`reanalysed`.

The sequential executor runs the same calls one round trip at a time, in the same order,
so both give the same games for the same seeds; only the time differs.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from tat.actor.config import SearchConfig
from tat.actor.game import Game, Sample, Trajectory
from tat.actor.leaf import Evaluator, Request, stack_requests
from tat.actor.reanalyse import Position, Reanalysis
from tat.actor.simulator import Call, Environment, Outcome, PipelinedEnvironment, run_call

__all__ = ["BatchStats", "BatchedSearch", "Game", "Sample", "SearchCounts", "Trajectory",
           "run_pipelined", "run_sequential"]

Executor = Callable[[Sequence[tuple[Environment, Call]]], list[Outcome]]
"""Runs one call on each of distinct environments; their outcomes, in order."""
Reanalyses = Callable[[int, Environment], Reanalysis | None]
"""Given a free slot and its environment: a stored position rebuilt there to search again,
or None (play a new episode in the slot)."""


def run_sequential(calls: Sequence[tuple[Environment, Call]]) -> list[Outcome]:
    """One call after the other, each waiting for its replies."""
    return [run_call(env, call) for env, call in calls]


def run_pipelined(calls: Sequence[tuple[PipelinedEnvironment, Call]]) -> list[Outcome]:
    """Write every call first, then read every reply: the round trips overlap."""
    for env, call in calls:
        env.send_call(call)
    return [env.recv_call() for env, _ in calls]


@dataclass
class BatchStats:
    """Counters and time accumulators of a `BatchedSearch`, for selfplay/* metrics."""

    rounds: int = 0
    """Evaluator calls made (one per round)."""
    leaves: int = 0
    """States evaluated (the summed batch sizes)."""
    episodes: int = 0
    stages: int = 0
    """Executor calls: each writes (at most) one call per game, then reads the replies."""
    env_calls: int = 0
    """Environment calls run (a call is one write of one or two inputs)."""
    round_s: float = 0.0
    """Seconds in `round()`, the three below included."""
    env_s: float = 0.0
    """Seconds in the executor: writes, reads and decoding of the server's replies."""
    encode_s: float = 0.0
    """Seconds stacking the leaves' network inputs into one batch."""
    network_s: float = 0.0
    """Seconds in the evaluator (the network call)."""

    @property
    def tree_s(self) -> float:
        """The rest: the search's own Python (selection, expansion, backup, bookkeeping)."""
        return self.round_s - self.env_s - self.encode_s - self.network_s


@dataclass(frozen=True)
class SearchCounts:
    """Running counts of a `BatchedSearch` since it began, its running games' included: what
    an actor's heartbeat reports (actor/simulations, actor/moves_played, ...). Each only
    grows, so that a rate or a ratio over a short window is exact."""

    simulations: int = 0
    """Simulations (descents from a root), reanalyses' included."""
    moves: int = 0
    """Moves played by the self-play games (a reanalysis plays none)."""
    network_calls: int = 0
    """States sent to the network (`Search.evaluations`: new leaves and fresh roots), not
    batches: `BatchStats.rounds` counts those."""
    transpositions: int = 0
    """Graph search's nodes reached again by another path (`Search.transpositions`; 0 for the tree)."""

    @staticmethod
    def of(game: Game | Reanalysis) -> SearchCounts:
        """One game's (or reanalysis's) counts so far."""
        search = game.search
        return SearchCounts(search.simulations, game.moves, search.evaluations, search.transpositions)

    def __add__(self, other: SearchCounts) -> SearchCounts:
        return SearchCounts(self.simulations + other.simulations, self.moves + other.moves,
                            self.network_calls + other.network_calls, self.transpositions + other.transpositions)


class BatchedSearch:
    """K searches over K environments, one batched evaluator call per round."""

    def __init__(self, envs: Sequence[Environment], evaluator: Evaluator, config: SearchConfig,
                 rng: np.random.Generator, pipeline: bool | None = None, reanalysis: Reanalyses | None = None,
                 episode_seeds: Sequence[int] = ()) -> None:
        """`pipeline`: overlap the games' server calls (None: whenever every environment is
        a `PipelinedEnvironment`; False: one round trip at a time). `reanalysis`: asked
        first whenever a slot is free. `episode_seeds`: the seeds (`Game`) of the first
        episodes started, in the order they start."""
        if not envs:
            raise ValueError("need at least one environment")
        if len({id(env) for env in envs}) != len(envs):
            raise ValueError("every game needs its own environment")
        can_pipeline = all(isinstance(env, PipelinedEnvironment) for env in envs)
        if pipeline and not can_pipeline:
            raise ValueError("pipelining needs environments with send_call/recv_call")
        self.envs = list(envs)
        self.evaluator = evaluator
        self.config = config
        self.rng = rng
        # run_pipelined takes PipelinedEnvironments only, which can_pipeline found every env to be.
        pipelined = cast(Executor, run_pipelined)
        self.executor: Executor = pipelined if can_pipeline and pipeline is not False else run_sequential
        self.stats = BatchStats()
        self.reanalysis = reanalysis
        self.reanalysed: list[tuple[Position, np.ndarray, float]] = []
        """Finished reanalyses (position, policy target, root value), for the caller to take."""
        self.games: list[Game | Reanalysis | None] = [None] * len(self.envs)
        self._episode_seeds = list(episode_seeds)
        self._to_start = 0
        self._finished = SearchCounts()
        """The counts of the games (and reanalyses) that have ended."""

    def counts(self) -> SearchCounts:
        """The search's running counts: the ended games' plus those of the games in the slots."""
        return sum((SearchCounts.of(g) for g in self.games if g is not None), self._finished)

    @property
    def simulations(self) -> int:
        """Simulations run by all games so far (finished ones included)."""
        return self.counts().simulations

    @property
    def moves(self) -> int:
        """Moves played by all games so far (finished ones included): unlike the moves of
        finished episodes, this grows steadily, so a rate over a short window is exact."""
        return self.counts().moves

    def _new_game(self, slot: int) -> Game | Reanalysis | None:
        if self._to_start <= 0:
            return None  # the episodes asked for are all started: nothing new, reanalyses neither
        if self.reanalysis is not None and (job := self.reanalysis(slot, self.envs[slot])) is not None:
            return job
        self._to_start -= 1
        # Each game its own stream, so a game's search does not depend on the others'.
        seed = self._episode_seeds.pop(0) if self._episode_seeds else None
        return Game(self.envs[slot], self.config, np.random.default_rng(self.rng.integers(2**63)), seed)

    def _need(self, slot: int, finished: list[Trajectory]) -> Call | Request | None:
        """The need of the game in `slot`, replacing games that have ended."""
        game = self.games[slot]
        while game is not None:
            need = game.need()
            if need is not None:
                return need
            self._finished += SearchCounts.of(game)
            if isinstance(game, Reanalysis):
                self.reanalysed.append(game.result())
            else:
                finished.append(game.trajectory())
                self.stats.episodes += 1
            game = self.games[slot] = self._new_game(slot)
        return None

    def round(self) -> list[Trajectory]:
        """Advance every running game to a leaf, evaluate all leaves at once; returns the
        episodes that finished."""
        began = time.perf_counter()
        finished: list[Trajectory] = []
        leaves: list[tuple[int, Request]] = []
        calls: list[tuple[int, Call]] = []
        for slot in range(len(self.games)):
            self._sort(slot, self._need(slot, finished), calls, leaves)
        while calls:
            self._stage(calls, finished, leaves)
        if leaves:
            self._evaluate(leaves)
        self.stats.round_s += time.perf_counter() - began
        return finished

    def _stage(self, calls: list[tuple[int, Call]], finished: list[Trajectory],
               leaves: list[tuple[int, Request]]) -> None:
        """Run the pending calls (one per game) and sort each game's next need; `calls` is
        refilled with the next stage's."""
        began = time.perf_counter()
        outcomes = self.executor([(self.envs[slot], call) for slot, call in calls])
        self.stats.env_s += time.perf_counter() - began
        self.stats.stages += 1
        self.stats.env_calls += len(calls)
        slots = [slot for slot, _ in calls]
        calls.clear()
        for slot, outcome in zip(slots, outcomes):
            game = self.games[slot]
            assert game is not None  # it asked for the call
            game.feed(outcome)
            self._sort(slot, self._need(slot, finished), calls, leaves)

    @staticmethod
    def _sort(slot: int, need: Call | Request | None, calls: list[tuple[int, Call]],
              leaves: list[tuple[int, Request]]) -> None:
        if isinstance(need, bytes):
            calls.append((slot, need))
        elif need is not None:
            leaves.append((slot, need))

    def _evaluate(self, leaves: list[tuple[int, Request]]) -> None:
        """One evaluator call for every game's leaf."""
        began = time.perf_counter()
        features, valid = stack_requests([request for _, request in leaves])
        encoded = time.perf_counter()
        priors, values = self.evaluator.evaluate(features, valid)
        self.stats.encode_s += encoded - began
        self.stats.network_s += time.perf_counter() - encoded
        for (slot, _), prior, value in zip(leaves, priors, values):
            game = self.games[slot]
            assert game is not None  # it asked for the leaf's evaluation
            game.incorporate(prior, value)
        self.stats.rounds += 1
        self.stats.leaves += len(leaves)

    def start(self, episodes: int) -> None:
        """Queue `episodes` more episodes; idle slots start one at once."""
        self._to_start += episodes
        for slot in range(len(self.games)):
            if self.games[slot] is None:
                self.games[slot] = self._new_game(slot)

    @property
    def running(self) -> bool:
        return any(g is not None for g in self.games)

    def play(self, episodes: int) -> list[Trajectory]:
        """Run `episodes` episodes over the K environments (in completion order)."""
        self.start(episodes)
        trajectories: list[Trajectory] = []
        while self.running:
            trajectories.extend(self.round())
        return trajectories
