"""The actor service (`tat actor`): self-play with the newest weights, episodes to the replay.

One process plays K games at once (`BatchedSearch`: one batched network call per round,
the K games' server calls pipelined) on K connections to its own tat-server. It waits for
weights before the first move, swaps in each newer version between rounds, and hands every
finished episode to a `BusSender`: spooled on disk first, published, and deleted only when
the replay acknowledges it, so a replay that is down or restarting loses nothing.
Heartbeats go to tat/<run>/metrics/actor/<id>. With --reanalyse some of the K slots search
stored positions again instead (`tat.actor.reanalyse`), their new targets sent to the
replay. DQN actors play ε-greedily on the Q network instead of searching (`tat.actor.dqn_play`)."""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tat.actor.config import ActorConfig
from tat.actor.dqn_play import play_dqn
from tat.actor.episodes import to_episode
from tat.actor.leaf import NetworkEvaluator
from tat.actor.link import TatLink, serve_in_batches
from tat.actor.reanalyse import Position, PositionFeed, ReanalyseJobs, reanalysed_message
from tat.actor.selfplay import BatchedSearch, SearchCounts
from tat.actor.spool import BusSender, Spool
from tat.bus.lifecycle import AliveFile, process_values
from tat.bus.schemas import Episode, Metrics, encode
from tat.bus.session import Keys, put_lossy
from tat.bus.signing import load_verifier
from tat.net.weights import Networks, WeightsFeed
from tat.sim.address import parse_address
from tat.sim.launcher import ServerConfig, TatServer

if TYPE_CHECKING:
    import zenoh

    from tat.net.lite import Engine

log = logging.getLogger(__name__)



@dataclass
class ActorStats:
    """What the heartbeat reports."""

    started: float = field(default_factory=time.time)
    episodes: int = 0
    moves: int = 0
    """Moves of the finished episodes."""
    moves_played: int = 0
    """Moves played, those of unfinished games included (search agents)."""
    simulations: int = 0
    network_calls: int = 0
    """States the search sent to the network (`SearchCounts.network_calls`)."""
    transpositions: int = 0
    """Graph search's nodes reached again by another path (`SearchCounts.transpositions`)."""
    weights_version: int = -1
    newest_version: int = -1
    last_return: float = float("nan")
    sims_per_s: float = 0.0
    ack_latency_s: float = float("nan")
    """Median seconds from publishing an episode to its ack, over the last heartbeat interval."""
    reanalysed: int = 0
    """Stored positions searched again and sent (--reanalyse)."""
    reanalyse_mismatched: int = 0
    """Stored positions the server did not rebuild to their stored state."""
    weights_load_s: float = float("nan")
    """Seconds the newest version took to reach the inference engine (`Networks.load_s`)."""

    def values(self, agent: str, games: int, spooled: int) -> dict[str, float]:
        values: dict[str, float] = {
            "actor/episodes": self.episodes, "actor/moves": self.moves,
            "actor/moves_played": max(self.moves_played, self.moves),
            "actor/simulations": self.simulations, "selfplay/sims_per_s": self.sims_per_s,
            "actor/ack_latency_s": self.ack_latency_s,
            "actor/weights_version": self.weights_version,
            "actor/weights_lag": max(0, self.newest_version - self.weights_version),
            "actor/games": games, "actor/spooled": spooled, "actor/last_return": self.last_return,
            "actor/reanalysed": self.reanalysed, "actor/reanalyse_mismatched": self.reanalyse_mismatched,
            "actor/weights_load_s": self.weights_load_s,
            f"actor/agent/{agent}": 1.0, "actor/uptime_s": time.time() - self.started}
        if agent != "dqn":  # DQN evaluates a state per move, no search counts it: no figure beats a wrong 0
            values |= {"actor/network_calls": self.network_calls, "actor/transpositions": self.transpositions}
        return values

    def take(self, counts: SearchCounts) -> None:
        """The search's running counts, as the next heartbeat reports them."""
        self.simulations, self.moves_played = counts.simulations, counts.moves
        self.network_calls, self.transpositions = counts.network_calls, counts.transpositions


class ActorService:
    """Everything an actor process holds: bus, weights, sender, stats."""

    def __init__(self, config: ActorConfig, session: zenoh.Session) -> None:
        self.alive = AliveFile(None)
        """Set by `tat actor --alive-file`; touched by every tick and while waiting."""
        self.config = config
        self.session = session
        self.keys = Keys(config.run)
        head = "q" if config.agent == "dqn" else "policy_value"
        self.networks = Networks(heads=(head,), engine=config.inference, threads=config.tf_threads)
        self.feed = WeightsFeed(session, self.keys, verifier=load_verifier(config.weights_key))
        spool = Spool(config.spool_dir / config.actor_id, owned=True)  # claimed in tat.actor.main
        self.sender = BusSender(session, self.keys, config.actor_id, spool, retry_after=config.retry_after_s)
        self.stats = ActorStats()
        self.inference: Engine | None = None
        """The network of the newest weights: None until `wait_for_weights` has them."""
        self.global_episodes = 0
        self._last_beat = 0.0
        self._last_sims = (time.monotonic(), 0)
        self.children: tuple[int, ...] = ()
        """Processes this actor started (its tat-server), whose CPU its metrics report."""

    # --- weights ---------------------------------------------------------------------

    def wait_for_weights(self, stop: threading.Event) -> bool:
        """Block until weights arrive (True) or `stop` is set (False), saying so in the log."""
        said = 0.0
        while not stop.is_set():
            self.alive.beat()
            self.feed.ask_latest()
            if self.swap_weights():
                return True
            if time.monotonic() - said > 10:
                log.info("waiting for weights from the learner on %s", self.keys.weights_latest)
                said = time.monotonic()
            stop.wait(1.0)
        return False

    def swap_weights(self) -> bool:
        """Load the newest weights if a newer version came in; True if it did. Weights of an
        architecture this actor does not know are refused (counted as "fingerprint", logged
        once) and the actor goes on with what it has, waiting for the next version."""
        from tat.net.network import WeightsMismatch

        weights = self.feed.take()
        if weights is None:
            return False
        try:
            _, self.inference = self.networks.serve(weights)
        except WeightsMismatch as exc:
            self.feed.reject(weights, "fingerprint", str(exc))
            return False
        self.stats.weights_version = weights.version
        self.stats.weights_load_s = self.networks.load_s
        self.global_episodes = weights.episodes
        log.info("playing with weights version %d (%s engine, loaded in %.0f ms)", weights.version,
                 type(self.inference).__name__, 1e3 * self.networks.load_s)
        return True

    # --- episodes and heartbeats -------------------------------------------------------

    def publish(self, episode: Episode, moves: int, total_return: float) -> None:
        self.sender.send(episode)
        self.stats.episodes += 1
        self.stats.moves += moves
        self.stats.last_return = total_return

    def tick(self, counts: SearchCounts | None = None, force: bool = False) -> None:
        """Resend what is due; send a heartbeat every heartbeat_s with the search's running
        `counts` (None: as last given; DQN gives none, it has no search)."""
        self.alive.beat()
        self.sender.resend_due()
        if counts is not None:
            self.stats.take(counts)
        now = time.monotonic()
        if not force and now - self._last_beat < self.config.heartbeat_s:
            return
        began, sims = self._last_sims
        simulations = self.stats.simulations
        self.stats.sims_per_s = (simulations - sims) / max(now - began, 1e-9)
        self.stats.newest_version = max(self.feed.newest_seen, self.stats.weights_version)
        latencies = self.sender.take_latencies()
        self.stats.ack_latency_s = float(np.median(latencies)) if latencies else float("nan")
        self._last_sims, self._last_beat = (now, simulations), now
        values = self.stats.values(self.config.agent, self.config.games, self.sender.pending)
        values["actor/weights_refused"] = float(sum(self.feed.refused.values()))  # another learner's versions
        values["actor/weights_invalid"] = float(sum(self.feed.invalid.values()))  # checksum, signature, ...
        values.update(process_values(self.children, (self.sender.spool.directory,)))
        metrics = Metrics("actor", self.config.actor_id, values, time.time())
        put_lossy(self.session, self.keys.metrics("actor", self.config.actor_id), encode(metrics))

    def close(self) -> None:
        """Say what this boot finished (every id <actor>.<boot>.1 .. n is stored or spooled)."""
        self.feed.close()
        self.sender.close()
        log.info("actor %s stopped: boot %s finished %d episodes (ids %s.%s.1 to .%d), %d not yet acknowledged "
                 "in %s", self.config.actor_id, self.sender.boot, self.stats.episodes, self.config.actor_id,
                 self.sender.boot, self.stats.episodes, self.sender.pending, self.sender.spool.directory)


def limit_threads(threads: int) -> None:
    """TensorFlow's intra- and inter-op thread pools (0: leave its default); call before
    TensorFlow runs anything."""
    if threads > 0:
        import tensorflow as tf
        tf.config.threading.set_intra_op_parallelism_threads(threads)
        tf.config.threading.set_inter_op_parallelism_threads(threads)


def run_actor(config: ActorConfig, session: zenoh.Session, stop: threading.Event,
              alive_file: Path | None = None) -> int:
    """Play until `stop`; the exit code."""

    limit_threads(config.tf_threads)
    service = ActorService(config, session)
    service.sender.stop = stop  # a send waiting for room in the spool gives up when the actor stops
    service.alive = AliveFile(alive_file)
    service.sender.while_waiting = service.alive.beat
    server = None
    try:
        if config.sim:
            address = parse_address(config.sim)
        else:
            server = TatServer(ServerConfig.for_clients(config.games + config.reanalyse_slots, dt=config.dt,
                                                        seed=config.seed, max_time=config.max_time)).start()
            address = server.address
            pid = server.pid
            assert pid is not None  # started above
            service.children = (pid,)
            serve_in_batches(pid)  # it shares our core: let it serve whole stages
        log.info("actor %s: %s, %d games, M = %d, %s root, rollout weight %g, simulator at %s:%d", config.actor_id,
                 config.agent, config.games, config.nodes, config.root_selection, config.rollout_weight, *address)
        if not service.wait_for_weights(stop):
            return 0
        if config.agent == "dqn":
            play_dqn(service, address, stop)
        else:
            play_search(service, address, stop)
        return 0
    finally:
        if service.inference is not None:
            service.tick(force=True)
        service.close()
        if server is not None:
            server.stop()


def play_search(service: ActorService, address: tuple[str, int], stop: threading.Event) -> None:
    """EXPI/EXPIRE self-play: K searches, one network call per round."""

    config = service.config
    search_config = config.search_config()
    links = [TatLink(address) for _ in range(config.games)]
    rng = np.random.default_rng(config.seed)
    feed = PositionFeed(service.session, service.keys, want=2 * config.reanalyse_slots) if config.reanalyse else None
    try:
        assert service.inference is not None  # run_actor waited for weights
        evaluator = NetworkEvaluator(service.inference)
        jobs = None if feed is None else ReanalyseJobs(feed, search_config, rng, config.reanalyse_slots)
        search = BatchedSearch(links, evaluator, search_config, rng, reanalysis=jobs)
        search.start(1 << 62)  # play until stopped
        while not stop.is_set():
            if service.swap_weights():
                assert service.inference is not None  # just swapped in
                evaluator.inference = service.inference
            for trajectory in search.round():
                episode = to_episode(trajectory, episode_id=service.sender.new_id(), actor=config.actor_id,
                                     agent=config.agent, weights_version=service.stats.weights_version,
                                     wall_time=trajectory.wall_time)
                service.publish(episode, len(trajectory.actions), trajectory.total_return)
            if search.reanalysed:
                send_reanalysed(service, search.reanalysed)
                search.reanalysed = []
            if jobs is not None:
                service.stats.reanalyse_mismatched = jobs.mismatched
            service.tick(search.counts())
    finally:
        if feed is not None:
            feed.close()
        for link in links:
            link.close()


def send_reanalysed(service: ActorService, results: list[tuple[Position, np.ndarray, float]]) -> None:
    """The new targets to the replay, searched with the weights now in use. Lossy, never
    blocking the games: a lost message only leaves the stored targets in place."""
    message = reanalysed_message(service.config.actor_id, service.stats.weights_version, results)
    try:
        put_lossy(service.session, service.keys.reanalysed(service.config.actor_id), encode(message))
    except Exception:  # zenoh refuses while the router is away: the next ones go through
        log.warning("could not send %d reanalysed positions", len(results), exc_info=True)
        return
    service.stats.reanalysed += len(results)
