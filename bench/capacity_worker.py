"""The load worker of a capacity ramp: one process hosting many synthetic actors, started by
the ramp as `python -m tat.bench.capacity_worker SPEC.json`.

Each synthetic actor has its own BusSender (spool, publish, resend, delete on ack) under ids
<actor>.<boot>.<n>, its ack subscriber and a subscriber on the weights; the worker sends copies
of the pool's episodes at Poisson times. A worker never loads the weights it receives (a real
actor would, on its own core): it reads the version from the message's head, and fully decodes
the first copy of each version.
"""
from __future__ import annotations

import heapq
import json
import math
import shutil
import sqlite3
import sys
import threading
import time
from contextlib import closing
from dataclasses import replace
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from tat.actor.spool import BusSender, Spool
from tat.bench.capacity_config import RUN, WorkerSpec
from tat.bus.lifecycle import configure_logging, write_atomically
from tat.bus.schemas import Ack, Episode, Metrics, SchemaError, Weights, decode, encode
from tat.bus.session import Keys, make_config, payload_of, put_lossy
from tat.supervise import wait_for


class WorkerFailed(RuntimeError):
    """A load worker could not do its part (a session refused, an exit without a report)."""


def open_sessions(endpoint: str, count: int) -> list[Any]:
    """`count` client sessions on the router, or WorkerFailed saying which one it refused."""
    import zenoh

    config = make_config([endpoint], [], mode="client")
    sessions: list[Any] = []
    for k in range(count):
        try:
            sessions.append(zenoh.open(config))
        except zenoh.ZError as exc:
            for session in sessions:
                session.close()
            reason = str(exc).split("  at ")[0]  # without zenoh's source location
            raise WorkerFailed(f"the router refused session {k + 1} of {count} of a load worker ({reason}); a zenoh "
                               "router admits transport/unicast/max_sessions sessions, 1,000 by default") from None
    return sessions


def weights_version(payload: bytes) -> int:
    """The version of an encoded Weights read from its head (`tat.bus.wire.pack` writes the
    schema, the type and then the message's first field, the version), without the
    checksum over ~1 MB that a full decode costs."""
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(payload[:512])
    for _ in range(min(unpacker.read_map_header(), 4)):
        key, value = unpacker.unpack(), unpacker.unpack()
        if key == "version" and isinstance(value, int):
            return value
    raise SchemaError("field_missing", "no version in the head of a Weights message")


class LoadSender(BusSender):
    """The actor's BusSender, also timing each episode from its first send to its ack (the
    base class times from the latest publish, which a resend resets)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._times = threading.Lock()
        self.first_sent: dict[str, float] = {}
        self.latency: dict[str, float] = {}
        """Episode id -> seconds from its first send to its first ack."""

    def send(self, episode: Episode) -> None:
        with self._times:
            self.first_sent[episode.id] = time.time()
        super().send(episode)

    def on_ack(self, ack: Ack) -> int:
        now = time.time()
        if ack.actor == self.actor:
            with self._times:
                for i in ack.episode_ids:
                    if i in self.first_sent and i not in self.latency:
                        self.latency[i] = now - self.first_sent[i]
        return super().on_ack(ack)


class WeightsCheck:
    """Per worker: the first copy of each version is decoded in full (it must be a valid
    Weights of that version); the others only have their version read."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.checked: dict[int, int] = {}
        """Version -> bytes of its message."""
        self.invalid = 0

    def check(self, version: int, payload: bytes) -> None:
        with self._lock:
            if version in self.checked:
                return
            self.checked[version] = len(payload)
        try:
            if decode(payload, Weights).version != version:
                raise SchemaError("inconsistent", "the head's version is not the message's")
        except SchemaError:
            self.refuse()

    def refuse(self) -> None:
        with self._lock:
            self.invalid += 1


class SyntheticActor:
    """One actor's traffic: episodes through a LoadSender, acks, weights, heartbeats."""

    def __init__(self, session: Any, keys: Keys, actor: str, spool: Path, spec: WorkerSpec,
                 weights: WeightsCheck) -> None:
        self.session, self.keys, self.actor, self.weights = session, keys, actor, weights
        self.sender = LoadSender(session, keys, actor, Spool(spool / actor, owned=True), retry_after=spec.retry_after_s)
        self.arrivals: dict[int, float] = {}
        """Weights version -> when it first reached this actor."""
        self.sent = 0
        self.next_beat = math.inf
        """When its next heartbeat is due (set by the worker's loop)."""
        self._subscriber = session.declare_subscriber(keys.weights, self._on_weights)

    def _on_weights(self, sample: Any) -> None:
        at = time.time()
        payload = payload_of(sample)
        try:
            version = weights_version(payload)
        except (SchemaError, ValueError, msgpack.UnpackException):
            self.weights.refuse()
            return
        self.arrivals.setdefault(version, at)
        self.weights.check(version, payload)

    def send(self, episode: Episode) -> None:
        self.sender.send(replace(episode, id=self.sender.new_id(), actor=self.actor, created=time.time()))
        self.sent += 1

    def heartbeat(self) -> None:
        latencies = self.sender.take_latencies()
        values = {"actor/episodes": float(self.sent), "actor/spooled": float(self.sender.pending),
                  "actor/ack_latency_s": float(np.median(latencies)) if latencies else float("nan"),
                  "actor/weights_version": float(max(self.arrivals, default=-1))}
        put_lossy(self.session, self.keys.metrics("actor", self.actor),
                  encode(Metrics("actor", self.actor, values, time.time())))

    def close(self) -> None:
        self._subscriber.undeclare()
        self.sender.close()


def read_pool(store: Path, actor: str | None, count: int) -> list[Episode]:
    """Up to `count` episodes of a replay store (of `actor` only, if given), newest first."""
    where, args = ("WHERE actor = ?", (actor, count)) if actor else ("", (count,))
    with closing(sqlite3.connect(f"file:{store}?mode=ro", uri=True)) as db:
        rows = db.execute(f"SELECT payload FROM episodes {where} ORDER BY seq DESC LIMIT ?", args).fetchall()
    if not rows:
        raise RuntimeError(f"no episodes in {store} to replay")
    return [decode(bytes(p), Episode, max_size=len(p)) for (p,) in rows]


class LoadWorker:
    """The synthetic actors of one process and the loop that paces their sends."""

    def __init__(self, spec: WorkerSpec) -> None:
        self.spec = spec
        self.pool = read_pool(Path(spec.pool), spec.pool_actor, spec.pool_episodes)
        self.rng = np.random.default_rng(spec.seed)
        self.weights = WeightsCheck()
        keys, spool = Keys(RUN), Path(spec.spool)
        self.sessions = open_sessions(spec.endpoint, math.ceil(len(spec.actors) / spec.actors_per_session))
        self.actors = [SyntheticActor(self.sessions[i // spec.actors_per_session], keys, a, spool, spec, self.weights)
                       for i, a in enumerate(spec.actors)]
        self.lags: list[float] = []
        """Seconds each send of the window ran after its scheduled time."""
        self.unsent = 0
        """Sends due in the window that had not run when it closed."""

    def run(self, t0: float) -> None:
        """Send from t0 to the window's end at the scheduled times, then drain."""
        s = self.spec
        w0, w1 = t0 + s.warmup_s, t0 + s.warmup_s + s.window_s
        due = [(t0 + self.rng.exponential(1 / s.rate), i) for i in range(len(self.actors))]
        heapq.heapify(due)
        for k, actor in enumerate(self.actors):  # heartbeats spread over the interval, as independent actors'
            actor.next_beat = t0 + s.heartbeat_s * k / len(self.actors)
        chores = t0
        while (now := time.time()) < w1:
            if now >= chores:
                self.chores(now)
                chores = now + 1.0
            when, i = due[0]
            if when > now:
                time.sleep(max(0.0, min(when, chores, w1) - now))
                continue
            heapq.heapreplace(due, (when + self.rng.exponential(1 / s.rate), i))
            self.actors[i].send(self.pool[int(self.rng.integers(len(self.pool)))])
            if when >= w0:
                self.lags.append(time.time() - when)
        self.unsent = sum(w0 <= when < w1 for when, _ in due)
        self.drain(w1 + s.drain_s)

    def chores(self, now: float) -> None:
        """What a real actor does between rounds: resend what is due, and beat when it is time."""
        for actor in self.actors:
            actor.sender.resend_due()
            if self.spec.heartbeat_s > 0 and now >= actor.next_beat:
                actor.heartbeat()
                actor.next_beat = now + self.spec.heartbeat_s

    def drain(self, deadline: float) -> None:
        """Wait (resending) until every episode is acknowledged or `deadline`."""
        while time.time() < deadline and any(a.sender.pending for a in self.actors):
            for a in self.actors:
                a.sender.resend_due()
            time.sleep(0.2)

    def report(self) -> dict:
        arrivals: dict[int, list[float]] = {}
        for a in self.actors:
            for v, t in a.arrivals.items():
                first, last, n = arrivals.get(v, [t, t, 0])
                arrivals[v] = [min(first, t), max(last, t), n + 1]
        senders = [a.sender for a in self.actors]
        return {"actors": len(self.actors), "sent": [[i, t] for s in senders for i, t in s.first_sent.items()],
                "latency": {i: x for s in senders for i, x in s.latency.items()},
                "resent": sum(s.resent for s in senders), "pending": sum(s.pending for s in senders),
                "lags": self.lags, "unsent": self.unsent, "arrivals": arrivals,
                "weights_bytes": max(self.weights.checked.values(), default=0), "weights_invalid": self.weights.invalid}

    def close(self) -> None:
        for a in self.actors:
            a.close()
        for session in self.sessions:
            session.close()


def worker_main(spec_path: str) -> int:
    """Entry of a load worker: set up, say ready, wait for t0, run, write the report."""
    configure_logging()
    raw = json.loads(Path(spec_path).read_text())
    spec = WorkerSpec(**{**raw, "actors": tuple(raw["actors"])})
    try:
        worker = LoadWorker(spec)
    except Exception as exc:  # the bench reports it as the end of the ramp
        error = str(exc) if isinstance(exc, WorkerFailed) else f"{type(exc).__name__}: {exc}"
        write_atomically(Path(spec.result), json.dumps({"error": error}))
        shutil.rmtree(spec.spool, ignore_errors=True)
        raise
    try:
        Path(spec.ready).write_text("ready\n")
        go = Path(spec.go)
        wait_for(lambda: go.exists() and go.read_text().strip(), 300, "the bench's go")
        worker.run(float(go.read_text()))
        sampled = Path(spec.sampled)
        wait_for(sampled.exists, spec.drain_s + 120, "the bench's reading of /proc")
        report = worker.report()
    finally:
        worker.close()
        shutil.rmtree(spec.spool, ignore_errors=True)
    write_atomically(Path(spec.result), json.dumps(report))  # the bench reads it once it exists
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -m tat.bench.capacity_worker SPEC.json (a load worker of `tat bench --only capacity`)")
    sys.exit(worker_main(sys.argv[1]))
