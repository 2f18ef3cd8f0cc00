"""The replay service: episodes in, durably stored, acknowledged, and served to the learner.

The shape of zenoh's examples/z_storage.py: a subscriber and queryables over a store. All
zenoh callbacks only put (kind, ...) into one bounded inbox; a single loop thread owns the
store and the window and handles the inbox in order, so nothing here needs a lock. Per
round the loop takes up to `batch` messages, validates the episodes, stores the good ones in
ONE transaction, and only after that commit publishes the acks; then it answers queries
and puts the new targets of reanalysed positions (actors' `Reanalysed`) in the window.

A full inbox makes zenoh's receive thread wait in our callback; with BLOCK congestion
control that back-pressure reaches the publishers instead of dropping episodes.
"""
from __future__ import annotations

import logging
import queue
import sqlite3
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from tat.bus.lifecycle import AliveFile, process_values
from tat.bus.schemas import (
    Ack,
    Episode,
    Metrics,
    Reanalysed,
    SchemaError,
    StoredPositionsRequest,
    Weights,
    decode,
    encode,
)
from tat.bus.session import Keys, payload_of, put_lossy, query
from tat.bus.signing import load_verifier
from tat.bus.wire import FLOAT_TOL
from tat.replay.config import ReplayConfig
from tat.replay.messages import EpisodeBatch, EpisodesRequest, ReturnsRequest, SampleRequest, TransitionsRequest
from tat.replay.returns import ReturnsByVersion
from tat.replay.stats import Stats
from tat.replay.store import CLASH, Store
from tat.replay.window import MoveWindow

log = logging.getLogger(__name__)

POLL_S = 0.2
REQUEST_MAX = 4096
"""Bytes of a learner request; they are a few numbers."""
LATEST_WEIGHTS_TIMEOUT_S = 10.0
REPLY_OVERHEAD = 4096
"""Envelope bytes kept free when filling an EpisodeBatch up to max_payload."""


class ReplayService:
    """One replay on one zenoh session; `run(stop)` serves until `stop` is set."""

    def __init__(self, config: ReplayConfig, session: zenoh.Session) -> None:
        self.alive = AliveFile(None)
        """Set by `tat replay --alive-file`; touched every turn of the loop."""
        self.config = config
        self.session = session
        self.keys = Keys(config.run)
        self.window = MoveWindow(max(config.window, config.transitions))
        self.stats = Stats()
        self.rng = np.random.default_rng(config.seed)
        self.inbox: queue.Queue[tuple[Any, ...]] = queue.Queue(config.inbox)
        self._closing = threading.Event()
        self.store: Store | None = None
        self.returns = ReturnsByVersion()
        self.failing_since: float | None = None
        """Monotonic time since when every write to the store has failed (disk full, read-only)."""
        self._failed_batches = 0
        self._faults_told: set[str] = set()
        self.verifier = load_verifier(config.weights_key)
        self.newest_weights = -1
        """The newest weights version the learner has published (signed, with a verifier) since
        this replay started: no reanalysed target may claim a newer one."""
        self._answers: dict[str, Callable[[bytes], bytes]] = {
            "sample": self._sample, "transitions": self._transitions, "episodes": self._episodes,
            "returns": self._returns, "positions": self._positions}
        # Replies go on the queryable's own key: a query's key may be a wildcard.
        self._reply_keys = {"sample": self.keys.replay_sample, "transitions": self.keys.replay_transitions,
                            "episodes": self.keys.replay_episodes, "returns": self.keys.replay_returns,
                            "positions": self.keys.replay_positions}

    # --- lifecycle ------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        self.store = Store(self.config.store)
        try:
            self._load_window()
            self.returns = ReturnsByVersion(self.store.returns_by_version())
            entities = self._declare()
            threading.Thread(target=self._ask_latest_weights, name="latest-weights", daemon=True).start()
            try:
                log.info("replay %s ready on %s/ (%d episodes, %d positions)",
                         self.config.id, self.keys.root, self.store.episodes, self.store.moves)
                self._loop(stop)
            finally:
                self._closing.set()
                for entity in entities:
                    entity.undeclare()
                self._drop_pending()
        finally:
            self.store.close()
            log.info("replay %s stopped", self.config.id)

    def _declare(self) -> list[Any]:
        k = self.keys
        return [self.session.declare_subscriber(k.trajectories, self._on_put("episode")),
                self.session.declare_subscriber(k.weights, self._on_weights),
                self.session.declare_subscriber(k.reanalysed_all, self._on_put("reanalysed")),
                self.session.declare_queryable(k.replay_sample, self._on_query("sample")),
                self.session.declare_queryable(k.replay_transitions, self._on_query("transitions")),
                self.session.declare_queryable(k.replay_episodes, self._on_query("episodes")),
                self.session.declare_queryable(k.replay_returns, self._on_query("returns")),
                self.session.declare_queryable(k.replay_positions, self._on_query("positions"))]

    def _load_window(self) -> None:
        """Refill the in-memory window from the newest stored episodes after a restart."""
        assert self.store is not None
        for payload in self.store.recent(self.window.capacity):
            try:
                self.window.add(decode(payload, Episode, max_size=len(payload)))
            except SchemaError as exc:  # e.g. stored under an older schema version
                log.warning("stored episode not reloaded: %s", exc)

    def _drop_pending(self) -> None:
        """Finalize queued queries so their queriers stop waiting; episodes are retried."""
        while True:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return
            if item[0] == "query":
                item[2].drop()

    # --- zenoh callbacks (zenoh's threads) ------------------------------------------

    def _on_put(self, kind: str) -> Callable[[zenoh.Sample], None]:
        """The subscriber callback of messages of `kind` (episode, reanalysed)."""
        limit = self.config.max_episode_bytes if kind == "episode" else Reanalysed.LIMITS.max_bytes

        def on_sample(sample: zenoh.Sample) -> None:
            size = len(sample.payload)
            if size > limit:  # do not even copy it
                self._enqueue(("oversized", str(sample.key_expr), (size, limit)))
            else:
                self._enqueue((kind, str(sample.key_expr), payload_of(sample)))
        return on_sample

    def _on_weights(self, sample: zenoh.Sample) -> None:
        self._note_weights(payload_of(sample))

    def _note_weights(self, payload: bytes) -> None:
        """Note the learner's newest version (only the number: the arrays are not kept)."""
        try:
            weights = decode(payload, Weights)
        except SchemaError:
            return
        if self.verifier is None or self.verifier.check(weights.checksum(), weights.signature):
            self.newest_weights = max(self.newest_weights, weights.version)

    def _ask_latest_weights(self) -> None:
        """At start, the learner's newest snapshot, so that a restarted replay does not refuse
        every reanalysed target until the learner's next publication (none while it is down)."""
        try:
            self._note_weights(query(self.session, self.keys.weights_latest, b"", LATEST_WEIGHTS_TIMEOUT_S))
        except Exception:  # no learner yet (BusError), the session closing: its next publication tells
            pass

    def _on_query(self, kind: str) -> Callable[[zenoh.Query], None]:
        def on_query(q: zenoh.Query) -> None:
            size = 0 if q.payload is None else len(q.payload)
            if size > REQUEST_MAX:  # refused before it takes a place in the inbox
                with q:
                    q.reply_err(f"bad_request: oversized: {size} bytes > limit {REQUEST_MAX}".encode())
                return
            self._enqueue(("query", kind, q))
        return on_query

    def _enqueue(self, item: tuple[Any, ...]) -> None:
        while not self._closing.is_set():
            try:
                self.inbox.put(item, timeout=POLL_S)
                return
            except queue.Full:
                continue
        if item[0] == "query":
            item[2].drop()

    # --- the loop -------------------------------------------------------------------

    def _loop(self, stop: threading.Event) -> None:
        """Every message is handled on its own (`_isolated`): nothing a peer sends stops it."""
        next_metrics = time.monotonic()
        told_duplicates = 0
        while not stop.is_set():
            self.alive.beat()
            items = self._take(timeout=max(0.0, min(POLL_S, next_metrics - time.monotonic())))
            self._ingest([i for i in items if i[0] in ("episode", "oversized")])
            for item in items:
                if item[0] == "query":
                    self._answer(item[1], item[2])
                elif item[0] == "reanalysed":
                    self._isolated(item[1], self._reanalysed, item[1], item[2])
            # Copies dropped are told at once, not at the next heartbeat: they come in bursts
            # after an outage, which is when this replay may be the next to go.
            duplicates = self.stats.counts["duplicates"]
            if time.monotonic() >= next_metrics or duplicates != told_duplicates:
                self._publish_metrics()
                told_duplicates = duplicates
                next_metrics = time.monotonic() + self.config.metrics_interval

    def _take(self, timeout: float) -> list[tuple[Any, ...]]:
        """The next inbox items: wait up to `timeout` for one, then take what is there."""
        try:
            items = [self.inbox.get(timeout=timeout)] if timeout > 0 else [self.inbox.get_nowait()]
        except queue.Empty:
            return []
        while len(items) < self.config.batch:
            try:
                items.append(self.inbox.get_nowait())
            except queue.Empty:
                break
        return items

    def _ingest(self, items: list[tuple[Any, ...]]) -> None:
        """Validate, store in one transaction, then acknowledge every good episode."""
        good: list[tuple[Episode, bytes]] = []
        for kind, key, payload in items:
            if kind == "oversized":
                self._rejected(key, SchemaError("oversized", f"{payload[0]} bytes > limit {payload[1]}"))
                continue
            episode = self._isolated(key, self._validate, key, payload)
            if episode is not None:
                good.append((episode, payload))
        if not good:
            return
        assert self.store is not None
        try:
            seqs = self.store.add(good)
        except Exception as exc:  # nothing is acked: the actors keep the episodes and resend them
            self._store_failed(exc)
            return
        if self.failing_since is not None:
            log.info("storing again after %.0f s; the %d batches refused meanwhile come back as resends",
                     time.monotonic() - self.failing_since, self._failed_batches)
            self.failing_since, self._failed_batches = None, 0
        acks: dict[str, list[str]] = defaultdict(list)
        for (ep, _), seq in zip(good, seqs):
            if seq == CLASH:  # not acknowledged: whoever really played it keeps it and resends
                self._rejected(self.keys.trajectory(ep.actor),
                               SchemaError("id_clash", f"episode {ep.id} is stored with other contents"))
                continue
            if seq is None:
                self.stats.count("duplicates")
            else:
                self.window.add(ep)
                self.returns.add(ep.weights_version, ep.total_return)
                self.stats.count("stored")
                self.stats.count("stored_positions", ep.moves)
            acks[ep.actor].append(ep.id)
        for actor, ids in acks.items():
            self._send(self.keys.ack(actor), encode(Ack(actor, tuple(ids), self.config.id)))

    def _store_failed(self, exc: Exception) -> None:
        """One line when the store starts failing (disk full, read-only, I/O error), then quiet
        until it works again; an error that is no storage trouble keeps its traceback."""
        self.stats.count("store_errors")
        self._failed_batches += 1
        storage = isinstance(exc, (sqlite3.OperationalError, OSError))
        if self.failing_since is not None and storage:
            return
        self.failing_since = self.failing_since or time.monotonic()
        if storage:
            log.error("cannot store episodes in %s (%s): acknowledging none, so the actors keep them in their spools "
                      "and resend them; retrying with every batch", self.store.path if self.store else "?", exc)
        else:
            log.exception("cannot store episodes: acknowledging none, retrying with every batch")

    def _send(self, key: str, payload: bytes) -> None:
        """A lossy put that cannot stop the loop: a lost ack means one resend, nothing worse."""
        try:
            put_lossy(self.session, key, payload)
        except Exception:
            self.stats.count("send_errors")
            log.warning("could not publish on %s", key, exc_info=True)

    def _validate(self, key: str, payload: bytes) -> Episode:
        """The episode in `payload`, if it is one the run's actors can have played."""
        c = self.config
        ep = decode(payload, Episode, c.max_episode_bytes)
        if ep.actor != Keys.last_chunk(key):
            raise SchemaError("actor_mismatch", f"episode of actor {ep.actor!r} published on {key}")
        if not ep.id.startswith(ep.actor + "."):  # else one actor could take another's future ids
            raise SchemaError("actor_mismatch", f"episode id {ep.id!r} is not one of actor {ep.actor!r}'s")
        if ep.moves > c.max_moves:
            raise SchemaError("too_long", f"{ep.moves} moves > {c.max_moves} (max_time {c.max_time} s / dt {c.dt} s)")
        if ep.moves and float(ep.rewards.max()) > c.dt * (1 + FLOAT_TOL):
            raise SchemaError("reward_range", f"a move's reward {float(ep.rewards.max())} s > dt = {c.dt} s")
        return ep

    def _isolated(self, key: str, handle: Callable[..., Any], *args: Any) -> Any:
        """`handle(*args)`, or None if the message was refused: a SchemaError is counted as
        its reason, and any other exception (a check missing somewhere) as "handler_fault",
        logged with its traceback once per exception type. Either way the loop goes on."""
        try:
            return handle(*args)
        except SchemaError as exc:
            self._rejected(key, exc)
        except Exception as exc:
            fault = type(exc).__name__
            if fault not in self._faults_told:
                self._faults_told.add(fault)
                log.error("handling a message on %s raised %s: refused, going on", key, fault, exc_info=True)
            self._rejected(key, SchemaError("handler_fault", f"{fault}: {str(exc)[:200]}"))
        return None

    def _rejected(self, key: str, exc: SchemaError) -> None:
        n = self.stats.reject(exc.reason)
        if n <= 10 or n % 1000 == 0:  # a flood of bad messages must not flood the log
            log.warning("rejected message #%d for %s on %s: %s", n, exc.reason, key, exc)

    def _reanalysed(self, key: str, payload: bytes) -> None:
        """New targets for stored positions (an actor's reanalyse), put in place in the window."""
        message = decode(payload, Reanalysed)
        if message.actor != Keys.last_chunk(key):
            raise SchemaError("actor_mismatch", f"targets of actor {message.actor!r} published on {key}")
        if message.weights_version > self.newest_weights:  # would win over every real target for good
            raise SchemaError("version_ahead", f"targets of weights v{message.weights_version}, and the learner's "
                                               f"newest is v{self.newest_weights}")
        try:
            applied, stale = self.window.reanalysed(message)
        except ValueError as exc:
            raise SchemaError("inconsistent", str(exc)) from None
        self.stats.count("reanalysed", applied)
        self.stats.count("reanalysed_stale", stale)  # the episode left the window, or newer targets are in place

    # --- queries --------------------------------------------------------------------

    def _answer(self, kind: str, q: zenoh.Query) -> None:
        with q:
            self.stats.count(f"queries/{kind}")
            try:
                reply = self._answers[kind](payload_of(q))
            except SchemaError as exc:
                self.stats.count("bad_queries")
                q.reply_err(f"bad_request: {exc}".encode())
            except LookupError as exc:
                q.reply_err(f"empty: {exc}".encode())
            except Exception as exc:  # a bug must not stop the replay: the querier hears of it
                log.exception("answering a %s query failed", kind)
                q.reply_err(f"internal: {type(exc).__name__}: {exc}".encode())
            else:
                q.reply(self._reply_keys[kind], reply)

    def _sample(self, payload: bytes) -> bytes:
        req = decode(payload, SampleRequest, REQUEST_MAX)
        return encode(self.window.sample_positions(req.n, self.config.window, self.rng, req.bootstrap))

    def _transitions(self, payload: bytes) -> bytes:
        req = decode(payload, TransitionsRequest, REQUEST_MAX)
        return encode(self.window.sample_transitions(req.n, self.config.transitions, self.rng))

    def _episodes(self, payload: bytes) -> bytes:
        req = decode(payload, EpisodesRequest, REQUEST_MAX)
        assert self.store is not None
        items = self.store.after(req.after, req.limit, self.config.max_payload - REPLY_OVERHEAD)
        return EpisodeBatch.encode_raw(items, self.store.newest)

    def _positions(self, payload: bytes) -> bytes:
        req = decode(payload, StoredPositionsRequest, REQUEST_MAX)
        return encode(self.window.stored_positions(req.n, self.config.window, self.rng,
                                                   self.config.max_payload - REPLY_OVERHEAD))

    def _returns(self, payload: bytes) -> bytes:
        req = decode(payload, ReturnsRequest, REQUEST_MAX)
        return encode(self.returns.message(req.since))

    # --- metrics --------------------------------------------------------------------

    def _publish_metrics(self) -> None:
        assert self.store is not None
        gauges = {"episodes": self.store.episodes, "positions": self.store.moves,
                  "newest_seq": self.store.newest, "window_positions": self.window.available(self.config.window),
                  "transition_buffer": self.window.available(self.config.transitions),
                  "inbox": self.inbox.qsize(), "store_failing": float(self.failing_since is not None),
                  "store_bytes": self.store.size_bytes()}
        metrics = Metrics("replay", self.config.id,
                          {**self.stats.snapshot(gauges), **process_values(data=(self.config.store,))}, time.time())
        self._send(self.keys.metrics("replay", self.config.id), encode(metrics))
