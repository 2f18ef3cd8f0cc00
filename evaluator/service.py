"""The thesis's metric (§8.3): the mean return of greedy episodes played by the network alone.

For every new weights version (or every k-th), `episodes` episodes are played with no
search: argmax of P over the valid actions (EXPI/EXPIRE) or of Q (DQN). They run in
lockstep on as many connections to one private tat-server: each step is one batched
network call for all unfinished episodes, then one write to every connection before any
reply is read, so the server steps the worlds while we wait for the first reply.

The architecture is recognised from the weights' fingerprint (default or tiny network,
policy/value or Q head), so the evaluator needs no --agent. Results are published on
tat/<run>/eval/<version> and stored in a `ResultStore`; versions already stored are not
evaluated again after a restart.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence

import numpy as np
import zenoh

from tat.bus.lifecycle import AliveFile, process_values
from tat.bus.schemas import EvalResult, Metrics, Weights, encode
from tat.bus.session import Keys, put_lossy, put_reliable
from tat.bus.signing import load_verifier
from tat.evaluator.config import EvalConfig
from tat.evaluator.kept import KeptWeights
from tat.evaluator.results import EvalRecord, ResultStore
from tat.net.network import Inference, WeightsMismatch
from tat.net.weights import Networks, WeightsFeed
from tat.sim.client import TatClient, step_all
from tat.sim.launcher import ServerConfig, TatServer
from tat.sim.observation import to_batch
from tat.sim.protocol import INPUT_RESET, move_seed, seed_input

log = logging.getLogger(__name__)

MAX_MOVES = 10_000_000
"""Guard against a server that never ends an episode (its --max-time always does)."""


# === Greedy play ====================================================================

def greedy_actions(inference: Inference, obs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The network's best valid action per row: argmax P (policy/value) or argmax Q."""
    first, second = inference(obs, valid)
    if inference.config.head == "q":
        return second.astype(np.int64)  # already the argmax of Q with invalid actions at -inf
    return np.where(valid, first, -1.0).argmax(axis=1)


def play_greedy(inference: Inference, address: tuple[str, int], episodes: int,
                seeds: Sequence[int] = ()) -> tuple[np.ndarray, int]:
    """(return of each of `episodes` lockstep episodes on the server at `address`, moves
    played). With `seeds`, episode k's move t follows the seed move_seed(seeds[k], t), as a
    seeded self-play episode's does (docs/protocol.md "Seed")."""
    clients = [TatClient(*address) for _ in range(episodes)]
    try:
        if seeds and len(seeds) != episodes:
            raise ValueError(f"{len(seeds)} seeds for {episodes} episodes")
        state = step_all(clients, [INPUT_RESET] * episodes)
        returns = np.zeros(episodes)
        moves_of = np.zeros(episodes, np.int64)
        active = [i for i, o in enumerate(state) if not (o.terminal or o.truncated)]
        moves = 0
        while active:
            valid = np.stack([state[i].valid for i in active])
            actions = greedy_actions(inference, to_batch([state[i] for i in active]), valid)
            calls = [seed_input(move_seed(seeds[i], int(moves_of[i]))) + bytes((int(a),))
                     for i, a in zip(active, actions)] if seeds else actions
            replies = step_all([clients[i] for i in active], calls)
            moves_of[active] += 1
            for i, a, o in zip(active, actions, replies):
                if o.rejected:
                    raise RuntimeError(f"the server rejected action {a}, which its mask called valid")
                returns[i] += o.reward
                state[i] = o
            moves += len(active)
            if moves > MAX_MOVES:
                raise RuntimeError(f"episodes still running after {moves} moves: is --max-time set?")
            active = [i for i in active if not (state[i].terminal or state[i].truncated)]
        return returns, moves
    finally:
        for c in clients:
            c.close(timeout=0.5)


# === The service ====================================================================

class EvalService:
    """Evaluates weights as the learner publishes them, until `stop` is set."""

    def __init__(self, config: EvalConfig, session: zenoh.Session, store: ResultStore) -> None:
        self.alive = AliveFile(None)
        """Set by `tat eval --alive-file`; touched every turn of the loop."""
        self.config, self.session, self.store = config, session, store
        self.keys = Keys(config.run)
        self.networks = Networks(config.networks)
        self._done = -1  # newest version evaluated (or found in the store) by this process
        self.kept = KeptWeights(store.path.parent, config.keep_every)
        self.feed = WeightsFeed(session, self.keys, accept=self._eligible, query_timeout=config.query_timeout,
                                verifier=load_verifier(config.weights_key))
        self.children: tuple[int, ...] = ()
        """Its tat-server, whose CPU its metrics report."""
        self._beat_at = 0.0

    def _eligible(self, weights: Weights) -> bool:
        """Every k-th version, newer than the newest evaluated (any thread)."""
        return weights.version % self.config.every == 0 and weights.version > self._done

    def _take(self) -> Weights | None:
        w = self.feed.take()
        if w is not None and self.store.has(self.config.run, w.version):
            log.info("version %d is already in %s: not evaluated again", w.version, self.store.path)
            self._done = max(self._done, w.version)
            return None
        return w

    def run(self, stop: threading.Event) -> None:
        c = self.config
        server = TatServer(ServerConfig.for_clients(c.episodes, dt=c.dt, seed=c.seed, max_time=c.max_time)).start()
        self.children = () if server.pid is None else (server.pid,)
        try:
            log.info("evaluator %s on %s/: %d episodes per version, every %d", c.id, self.keys.root, c.episodes,
                     c.every)
            self.feed.ask_latest()
            waited = None
            while not stop.is_set():
                self.alive.beat()
                if time.monotonic() - self._beat_at >= c.heartbeat_s:
                    self.publish_metrics({})
                weights = self._take()
                if weights is not None:
                    try:
                        self._evaluate(weights, server.address)
                    except WeightsMismatch as exc:  # another architecture cannot fix itself: skip it
                        # Counted and logged once; the next version is taken as usual (the feed
                        # takes none at or below this one), and `_done` stays, so that a snapshot
                        # of a huge version that cannot be loaded does not shut out the real ones.
                        self.feed.reject(weights, "fingerprint", f"not evaluated: {exc}")
                    waited = None
                    continue
                if self._done < 0 and (waited is None or time.monotonic() - waited >= c.wait_log_interval):
                    log.info("waiting for weights on %s (none published yet)", self.keys.weights)
                    waited = time.monotonic()
                if stop.wait(c.poll_interval) or self._done >= 0:
                    continue
                self.feed.ask_latest()  # until the first version: the learner may have started earlier
        finally:
            self.feed.close()
            server.stop()
            log.info("evaluator %s stopped", c.id)

    def publish_metrics(self, values: dict[str, float]) -> None:
        """`values` with what every heartbeat says: the newest version evaluated, weights
        refused (another learner's) and invalid, and the process's costs."""
        metrics = {**values, "eval/version": float(self._done), "eval/every": float(self.config.every),
                   "eval/weights_refused": float(sum(self.feed.refused.values())),
                   "eval/weights_invalid": float(sum(self.feed.invalid.values())),
                   **process_values(self.children, (self.config.store,))}
        put_lossy(self.session, self.keys.metrics("eval", self.config.id),
                  encode(Metrics("eval", self.config.id, metrics, time.time())))
        self._beat_at = time.monotonic()

    def _evaluate(self, weights: Weights, address: tuple[str, int]) -> EvalRecord:
        t0 = time.monotonic()
        name, inference = self.networks.load(weights)
        returns, moves = play_greedy(inference, address, self.config.episodes)
        record = EvalRecord(self.config.run, weights.version, float(returns.mean()), float(returns.std()),
                            float(returns.min()), float(returns.max()), len(returns), moves, weights.train_time,
                            time.monotonic() - t0, time.time())
        self.store.add(record)
        self._done = max(self._done, weights.version)
        try:
            for path in self.kept.consider(weights, record.mean_return, {"train_time": record.train_time,
                                                                          "architecture": name}):
                log.info("kept version %d in %s", weights.version, path)
        except OSError as exc:  # a full disk must not stop the evaluations
            log.error("could not keep the weights of version %d: %s", weights.version, exc)
        result = EvalResult(record.version, record.mean_return, record.episodes, record.wall_time, record.train_time,
                            record.std_return)
        put_reliable(self.session, self.keys.eval(record.version), encode(result))
        self.publish_metrics({"eval/mean_return": record.mean_return, "eval/std_return": record.std_return,
                              "eval/train_time": record.train_time, "eval/wall_time": record.wall_time})
        log.info("version %d (%s, %.0f s of training): mean return %.2f s over %d episodes (%d moves, %.1f s)",
                 record.version, name, record.train_time, record.mean_return, record.episodes, moves, record.wall_time)
        return record
