"""The `capacity` section of `make bench` (issue 28): how many actors one router, one replay
and one learner carry, found by loading them until a bound breaks.

    services  `tat router` (no access control), `tat replay` (SQLite on disk, one fsync per
              transaction) and a training `tat learner` (continuous schedule), processes on
              loopback, as `tat run` starts them.
    pool      a real `tat actor` plays K games against them once; its stored episodes are
              the pool every synthetic actor replays (real schema, real sizes).
    load      N synthetic actors in P worker processes (`python -m tat.bench.capacity SPEC`),
              each with its own zenoh session, its own BusSender (spool under /dev/shm,
              publish, resend after 10 s, delete on ack) under ids <actor>.<boot>.<n>, its ack
              subscriber and a subscriber on the weights; each sends a copy of a pool episode
              at Poisson times, `rate` a second on average.
    ramp      for each N: warm-up, a measured window, a drain (acks for everything sent); then
              the figures (the store, the workers' reports, /proc, the learner's metrics and
              log); the ramp stops at the first bound crossed (ack p99, loss, the workers
              falling behind) or when a service dies.

Time stamps are wall-clock (`time.time()`) on one machine, so times of different processes
compare. A worker never loads the weights it receives (a real actor would, on its own core):
it reads the version from the message's head, and fully decodes the first copy of each version.
"""
from __future__ import annotations

import heapq
import json
import logging
import math
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from contextlib import closing
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from tat.actor.config import ActorConfig
from tat.actor.spool import BusSender, Spool
from tat.bench.watch import cpu_jiffies, log_times, others_cores
from tat.bus.lifecycle import configure_logging, write_atomically
from tat.bus.options import default_of
from tat.bus.schemas import Ack, Episode, Metrics, SchemaError, Weights, decode, encode
from tat.bus.session import BusError, Keys, make_config, payload_of, put_lossy, query
from tat.learner.config import LearnerConfig
from tat.machine import machine_description
from tat.replay.store import FILENAME
from tat.supervise import Supervisor, WaitTimeout, free_port, port_open, wait_for

TITLE = "## Capacity under load (issue 28)"
RUN = "capacity"
RECORDER = "recorder"
"""Actor id of the real actor that plays the pool."""
SATURATED = 85.0
"""% of one core from which a process counts as saturated."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CapacityConfig:
    """One ramp: the services, the pool, the load and the bounds."""

    actors: tuple[int, ...] = (16, 64, 256, 1024)
    """N synthetic actors of each step, in order; the ramp may stop before the last."""
    rate: float = 0.2
    """Episodes per second each synthetic actor sends (Poisson): a real actor's pace."""
    workers: int = 2
    """Processes hosting the synthetic actors (at most N)."""
    actors_per_session: int = 1
    """Synthetic actors sharing one zenoh session (1: one each, as real actors have, so the
    router fans the weights out to N sessions)."""
    warmup_s: float = 15.0
    """Seconds of load before each window opens (sessions declared, queues filled)."""
    window_s: float = 60.0
    """Seconds of each measured window."""
    drain_s: float = 30.0
    """After the window, at most this long for the acks of everything sent."""
    retry_after_s: float = default_of(ActorConfig, "retry_after_s")
    """The senders' resend interval (the actor's --resend-after)."""
    heartbeat_s: float = default_of(ActorConfig, "heartbeat_s")
    """Seconds between a synthetic actor's heartbeats (small Metrics, as a real actor's)."""
    network: str = default_of(LearnerConfig, "network")
    """The learner's --network: its Weights are what the actors receive (~1.1 MB for default)."""
    publish_every: int = default_of(LearnerConfig, "publish_every")
    """The learner's --publish-every (gradient steps between weights versions)."""
    pool_episodes: int = 16
    """Episodes of the pool: K games of the real actor that records it."""
    recorder_nodes: int = default_of(ActorConfig, "nodes")
    """M of the recording actor (the pool's sizes depend on the episodes' lengths, not on M)."""
    pool_from: Path | None = None
    """A kept replay store (replay.sqlite3) to take the pool from instead of recording one."""
    max_ack_p99_s: float = 5.0
    """Bound: the ramp stops after a step whose ack p99 is above this."""
    max_lag_s: float = 2.0
    """Bound: ... or whose sends ran (p99) this much later than scheduled (workers too slow)."""
    root: Path | None = None
    """Where the store, the logs and the workers' reports are kept (default: a new temporary
    folder, left for inspection)."""
    spool_root: Path = Path("/dev/shm") if Path("/dev/shm").is_dir() else Path(tempfile.gettempdir())
    """Where the synthetic actors' spools live: tmpfs, so that the load's own fsyncs do not
    compete with the replay's (real actors spool on disks of their own)."""


@dataclass(frozen=True)
class WorkerSpec:
    """What one load worker process does (written as JSON, its only argument)."""

    endpoint: str
    actors: tuple[str, ...]
    pool: str
    """The replay store to read the pool from."""
    pool_actor: str | None
    """Only this actor's episodes of the pool store (None: the newest of any)."""
    pool_episodes: int
    spool: str
    rate: float
    actors_per_session: int
    retry_after_s: float
    heartbeat_s: float
    warmup_s: float
    window_s: float
    drain_s: float
    seed: int
    ready: str
    """File written when every session and subscriber is declared."""
    go: str
    """File the bench writes with the start time t0 (unix seconds)."""
    sampled: str
    """File the bench writes once it has read /proc at the window's end: the worker lives
    (and drains) at least until then, so that its figures are there to read."""
    result: str
    """File of the JSON report, written before exiting."""


# === The load worker: one process, many synthetic actors ================================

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
        self.sender = LoadSender(session, keys, actor, Spool(spool / actor), retry_after=spec.retry_after_s)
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


# === The ramp: services, pool, steps =====================================================

def proc_sample(pid: int) -> tuple[int, float]:
    """(utime + stime jiffies, resident MB) of one process; (0, 0) once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/status") as f:
            rss = next((int(line.split()[1]) for line in f if line.startswith("VmRSS:")), 0)
    except OSError:
        return 0, 0.0
    return int(fields[11]) + int(fields[12]), rss / 1024


class LearnerWatch:
    """The learner's Metrics on the bus, as (timestamp, values)."""

    def __init__(self, session: Any, keys: Keys) -> None:
        self._lock = threading.Lock()
        self.reports: list[tuple[float, dict[str, float]]] = []
        self._sub = session.declare_subscriber(keys.component_metrics("learner"), self._on)

    def _on(self, sample: Any) -> None:
        m = decode(payload_of(sample), Metrics)
        with self._lock:
            self.reports.append((m.timestamp, dict(m.values)))

    def figures(self, t0: float, t1: float) -> dict[str, float]:
        """Samples trained per second over [t0, t1] (its counter), the mean busy share and the
        batch size (samples per gradient step)."""
        with self._lock:
            inside = [(t, v) for t, v in self.reports if t0 <= t <= t1]
        if len(inside) < 2:
            return {"samples_per_s": math.nan, "busy": math.nan, "versions": 0, "batch": math.nan}
        (ta, a), (tb, b) = inside[0], inside[-1]
        steps = b["learner/steps"] - a["learner/steps"]
        return {"samples_per_s": (b["learner/samples"] - a["learner/samples"]) / max(tb - ta, 1e-9),
                "batch": (b["learner/samples"] - a["learner/samples"]) / steps if steps else math.nan,
                "busy": float(np.mean([v["learner/busy_fraction"] for _, v in inside[1:]])),
                "versions": int(b["learner/version"] - a["learner/version"])}

    def close(self) -> None:
        self._sub.undeclare()


class ServiceDied(RuntimeError):
    """A service of the bench exited during the ramp."""


class CapacityBench:
    """The services of one ramp, its pool and its steps."""

    def __init__(self, sup: Supervisor, root: Path, cfg: CapacityConfig) -> None:
        self.sup, self.root, self.cfg = sup, root, cfg
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.bus = ["--connect", self.endpoint, "--run", RUN]
        self.keys = Keys(RUN)
        self.store = root / "replay" / FILENAME
        self.stopped: set[str] = set()
        self.session: Any = None
        self.learner_watch: LearnerWatch | None = None
        self.pool: dict[str, Any] = {}

    def check_alive(self) -> None:
        for child in self.sup.dead():
            if child.name not in self.stopped:
                raise ServiceDied(f"{child.name} exited ({child.proc.returncode}):\n{child.tail()}")

    def start_services(self) -> None:
        import zenoh

        self.router = self.sup.start("router", "router", "--listen", self.endpoint)
        wait_for(lambda: port_open(self.port), 30, "the router", poll_s=0.2, check=self.check_alive)
        self.session = zenoh.open(make_config([self.endpoint], [], mode="client"))
        self.learner_watch = LearnerWatch(self.session, self.keys)
        self.replay = self.sup.start("replay", "replay", "--store", str(self.store.parent), "--metrics-interval", "2",
                                     *self.bus)
        self.dashboard = free_port()  # its verdict on the bottleneck is a column of the table
        self.learner = self.sup.start("learner", "learner", "--network", self.cfg.network, "--seed", "1",
                                      "--publish-every", str(self.cfg.publish_every),
                                      "--dashboard", f"127.0.0.1:{self.dashboard}", *self.bus)
        if self.cfg.pool_from is None:  # now: it loads TensorFlow while the learner does, then waits for weights
            self.recorder = self.sup.start(
                RECORDER, "actor", "--id", RECORDER, "--games", str(self.cfg.pool_episodes), "--nodes",
                str(self.cfg.recorder_nodes), "--spool", str(self.root / "recorder-spool"), "--seed", "1", *self.bus)

        def weights() -> bool:
            try:
                return bool(query(self.session, self.keys.weights_latest, b"", timeout=2.0))
            except BusError:
                return False
        wait_for(weights, 180, "the learner's first weights", poll_s=0.5, check=self.check_alive)

    def record_pool(self) -> None:
        """The pool: a kept store's newest episodes, or those of a real actor playing K games."""
        cfg = self.cfg
        if cfg.pool_from is None:
            wait_for(lambda: self.store.exists() and self.stored_of(RECORDER) >= cfg.pool_episodes, 600,
                     "the recorder's episodes", poll_s=0.5, check=self.check_alive)
            self.stopped.add(RECORDER)
            self.sup.stop(self.recorder)
        episodes = read_pool(self.pool_store, self.pool_actor, cfg.pool_episodes)
        sizes = [len(encode(e)) for e in episodes]
        self.pool = {"episodes": len(episodes), "moves": float(np.mean([e.moves for e in episodes])),
                     "bytes": float(np.mean(sizes)), "source": str(cfg.pool_from or "recorded")}

    @property
    def pool_store(self) -> Path:
        return self.cfg.pool_from or self.store

    @property
    def pool_actor(self) -> str | None:
        return None if self.cfg.pool_from else RECORDER

    def stored_of(self, prefix: str) -> int:
        return len(store_rows(self.store, prefix))

    def close(self) -> None:
        if self.learner_watch is not None:
            self.learner_watch.close()
        if self.session is not None:
            self.session.close()


def store_rows(store: Path, prefix: str) -> list[tuple[str, int, float]]:
    """(id, moves, received) of the stored episodes whose actor id starts with `prefix`."""
    with closing(sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=30)) as db:
        return db.execute("SELECT id, moves, received FROM episodes WHERE substr(actor, 1, ?) = ?",
                          (len(prefix), prefix)).fetchall()


class Step:
    """One step of the ramp: N synthetic actors in their worker processes."""

    def __init__(self, bench: CapacityBench, index: int, n: int) -> None:
        self.bench, self.n, cfg = bench, n, bench.cfg
        self.prefix = f"cap{index}-"
        self.dir = bench.root / f"step{index}"
        self.dir.mkdir()
        p = max(1, min(cfg.workers, n))
        self.specs = [WorkerSpec(
            endpoint=bench.endpoint, actors=tuple(f"{self.prefix}w{w}-{i}" for i in range(w, n, p)),
            pool=str(bench.pool_store), pool_actor=bench.pool_actor, pool_episodes=cfg.pool_episodes,
            spool=str(cfg.spool_root / f"tat-capacity-{os.getpid()}-{index}-{w}"), rate=cfg.rate,
            actors_per_session=cfg.actors_per_session, retry_after_s=cfg.retry_after_s, heartbeat_s=cfg.heartbeat_s,
            warmup_s=cfg.warmup_s, window_s=cfg.window_s, drain_s=cfg.drain_s, seed=1000 * index + w,
            ready=str(self.dir / f"w{w}.ready"), go=str(self.dir / "go"), sampled=str(self.dir / "sampled"),
            result=str(self.dir / f"w{w}.json"))
            for w in range(p)]
        self.procs: list[subprocess.Popen] = []

    def start(self) -> None:
        for w, spec in enumerate(self.specs):
            path = self.dir / f"w{w}.spec.json"
            path.write_text(json.dumps(asdict(spec)))
            with open(self.bench.root / "logs" / f"{self.prefix}w{w}.log", "ab") as out:
                self.procs.append(subprocess.Popen([sys.executable, "-m", "tat.bench.capacity", str(path)],
                                                   stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                                   start_new_session=True))
        wait_for(lambda: all(Path(s.ready).exists() for s in self.specs), 60 + 0.1 * self.n, "the load workers",
                 poll_s=0.2, check=self.check)

    def check(self) -> None:
        self.bench.check_alive()
        for proc, spec in zip(self.procs, self.specs):
            if proc.poll() is None:
                continue
            result = Path(spec.result)
            if not result.exists():
                raise WorkerFailed(f"a load worker exited ({proc.returncode}); see {self.bench.root / 'logs'}")
            if "error" in (report := json.loads(result.read_text())):
                raise WorkerFailed(report["error"])

    def run(self) -> dict:
        """Go, sample /proc around the window, wait for the reports; the step's figures."""
        cfg, b = self.bench.cfg, self.bench
        t0 = time.time() + 0.5
        write_atomically(Path(self.specs[0].go), f"{t0!r}\n".encode())  # never read half written
        w0, w1 = t0 + cfg.warmup_s, t0 + cfg.warmup_s + cfg.window_s
        pids = {"router": [b.router.proc.pid], "replay": [b.replay.proc.pid], "learner": [b.learner.proc.pid],
                "workers": [p.pid for p in self.procs]}
        self.sleep_until(w0)
        before, machine0, s0 = {k: [proc_sample(p) for p in v] for k, v in pids.items()}, cpu_jiffies(), time.time()
        self.sleep_until(w1)
        after, machine1, s1 = {k: [proc_sample(p) for p in v] for k, v in pids.items()}, cpu_jiffies(), time.time()
        Path(self.specs[0].sampled).touch()
        verdict = dashboard_verdict(b.dashboard)
        deadline = cfg.drain_s + 120
        wait_for(lambda: all(Path(s.result).exists() for s in self.specs), deadline, "the load workers' reports",
                 poll_s=0.5, check=self.check)
        reports = [json.loads(Path(s.result).read_text()) for s in self.specs]
        return {**figures(self, reports, (w0, w1), cpu_figures(before, after, s1 - s0),
                          others_cores(machine0, machine1, s1 - s0)), "dashboard": verdict}

    def sleep_until(self, t: float) -> None:
        wait_for(lambda: time.time() >= t, t - time.time() + 30, "the clock", poll_s=0.25, check=self.check)

    def close(self) -> None:
        """Stop what is left of the workers (each exits by itself after its drain)."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)
        for spec in self.specs:
            shutil.rmtree(spec.spool, ignore_errors=True)


def dashboard_verdict(port: int) -> dict:
    """What the learner's dashboard says bounds the run (`tat.dashboard.bottleneck`), as a
    user sees it at the end of the window: {"answered", "bottleneck" (None until it has a
    minute of the learner's reports)}."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/summary", timeout=10) as reply:
            return {"answered": True, "bottleneck": json.loads(reply.read()).get("bottleneck")}
    except (OSError, urllib.error.URLError, ValueError) as exc:
        return {"answered": False, "bottleneck": None, "error": str(exc)}


# === Figures ==============================================================================

def quantile(values: list[float], q: float) -> float:
    """Nearest-rank quantile (an unacknowledged episode counts as infinitely late)."""
    if not values:
        return math.nan
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


def cpu_figures(before: dict[str, list[tuple[int, float]]], after: dict[str, list[tuple[int, float]]],
                seconds: float) -> dict[str, dict[str, float]]:
    """Per process group: % of one core over the window (total, and the busiest process) and RSS MB."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for name in before:
        pct = [100 * (a[0] - b[0]) / tick / seconds for a, b in zip(after[name], before[name])]
        out[name] = {"cpu": sum(pct), "cpu_max": max(pct), "rss_mb": sum(a[1] for a in after[name])}
    return out


def fanout_figures(reports: list[dict], published: dict[int, float], n: int, w0: float, w1: float) -> dict:
    """The learner's log line of each version published in the window to its last arrival."""
    arrivals: dict[int, list[float]] = {}
    for r in reports:
        for v, (first, last, count) in r["arrivals"].items():
            a = arrivals.setdefault(int(v), [first, last, 0])
            arrivals[int(v)] = [min(a[0], first), max(a[1], last), a[2] + count]
    versions = [v for v, t in published.items() if w0 <= t <= w1]
    complete = [v for v in versions if arrivals.get(v, [0, 0, 0])[2] >= n]
    times = [arrivals[v][1] - published[v] for v in complete]
    return {"versions": len(versions), "incomplete": len(versions) - len(complete), "p50_s": quantile(times, 0.5),
            "max_s": max(times, default=math.nan),
            "spread_max_s": max((arrivals[v][1] - arrivals[v][0] for v in complete), default=math.nan)}


def figures(step: Step, reports: list[dict], window: tuple[float, float], cpu: dict, others: float) -> dict:
    """The row of one step."""
    w0, w1 = window
    span = w1 - w0
    stored = store_rows(step.bench.store, step.prefix)
    stored_ids = {i for i, _, _ in stored}
    in_window = [(m, t) for _, m, t in stored if w0 <= t <= w1]
    sent = [(i, t) for r in reports for i, t in r["sent"]]
    latency = {i: x for r in reports for i, x in r["latency"].items()}
    acks = [latency.get(i, math.inf) for i, t in sent if w0 <= t <= w1]
    lags = [x for r in reports for x in r["lags"]]
    watch = step.bench.learner_watch
    assert watch is not None  # listening since start_services
    published = log_times(step.bench.learner.log_path, r"published weights v(\d+)")
    return {"actors": step.n, "workers": len(step.specs), "window_s": span,
            "offered_per_s": (len(lags) + sum(r["unsent"] for r in reports)) / span, "sent_per_s": len(lags) / span,
            "stored_per_s": len(in_window) / span, "positions_per_s": sum(m for m, _ in in_window) / span,
            "ack_p50_s": quantile(acks, 0.5), "ack_p99_s": quantile(acks, 0.99), "acks": len(acks),
            "sent": len(sent), "stored": len(stored_ids), "lost": sum(i not in stored_ids for i, _ in sent),
            "resent": sum(r["resent"] for r in reports), "unacked": sum(r["pending"] for r in reports),
            "lag_p99_s": quantile(lags, 0.99), "fanout": fanout_figures(reports, published, step.n, w0, w1),
            "weights_bytes": max(r["weights_bytes"] for r in reports),
            "weights_invalid": sum(r["weights_invalid"] for r in reports),
            "cpu": cpu, "others_cores": others, "learner": watch.figures(w0, w1)}


def crossed(row: dict, cfg: CapacityConfig) -> str | None:
    """The bound this step crossed, said in words, or None."""
    if row["lost"]:
        return f"{row['lost']} episodes lost (sent, not stored {cfg.drain_s:g} s after the window)"
    if not row["ack_p99_s"] <= cfg.max_ack_p99_s:
        return f"ack p99 {row['ack_p99_s']:.2f} s > {cfg.max_ack_p99_s:g} s"
    if row["lag_p99_s"] > cfg.max_lag_s or row["sent_per_s"] < 0.95 * row["offered_per_s"]:
        return (f"the load workers fell behind the offered rate (sends p99 {row['lag_p99_s']:.1f} s late, "
                f"{row['sent_per_s']:.1f} of {row['offered_per_s']:.1f}/s sent)")
    return None


def measure(cfg: CapacityConfig) -> dict:
    """Run the ramp; every step's row, what stopped it, the pool and the services' settings."""
    began = time.monotonic()
    root = cfg.root or Path(tempfile.mkdtemp(prefix="tat-capacity-"))
    rows: list[dict] = []
    stopped_by = None
    with Supervisor(root / "logs", grace_s=20) as sup:
        bench = CapacityBench(sup, root, cfg)
        try:
            bench.start_services()
            bench.record_pool()
            for index, n in enumerate(cfg.actors):
                print(f"capacity: N = {n} …", file=sys.stderr)
                step = Step(bench, index, n)
                try:
                    step.start()
                    rows.append(step.run())
                except (ServiceDied, WorkerFailed, WaitTimeout) as exc:  # the ramp's end, not the bench's
                    stopped_by = f"at N = {n}: {str(exc).splitlines()[0]}"
                    print(f"capacity: {stopped_by}", file=sys.stderr)
                    break
                finally:
                    step.close()
                r = rows[-1]
                print(f"capacity: N = {n}: {r['stored_per_s']:.1f} stored/s, ack p99 {r['ack_p99_s']:.3f} s, "
                      f"lost {r['lost']}, resent {r['resent']}", file=sys.stderr)
                if (bound := crossed(r, cfg)) is not None:
                    stopped_by = f"at N = {n}: {bound}"
                    break
        finally:
            bench.close()
    result = {"rows": rows, "stopped_by": stopped_by, "pool": bench.pool, "minutes": (time.monotonic() - began) / 60,
              "root": str(root)}
    (root / "result.json").write_text(json.dumps(result, indent=1))  # to render again, or to compare
    return result


# === The section ==========================================================================

def saturated_line(result: dict) -> str:
    """What saturated first: the first step with a process at SATURATED % of a core or more
    (else the last step), read from the CPU figures."""
    rows = result["rows"]
    if not rows:
        return "- What saturated first: no step completed."
    for row in rows:
        busy = sorted(((v["cpu_max"], LABELS[k]) for k, v in row["cpu"].items()), reverse=True)
        full = [f"{k} ({pct:.0f}% of a core)" for pct, k in busy if pct >= SATURATED]
        if full:
            break
    what = f"at N = {row['actors']}, {', '.join(full)}" if full else \
        f"no single process reached {SATURATED:.0f}% of a core (up to N = {row['actors']})"
    cores = os.cpu_count() or 1
    total = sum(v["cpu"] for v in row["cpu"].values()) / 100 + row["others_cores"]
    machine = f"the machine's {cores} cores were {total:.2f} busy" + (" (all of them)" if total >= 0.9 * cores else "")
    if row["others_cores"] >= 0.1:
        machine += f", {row['others_cores']:.2f} of them by processes outside the bench"
    listed = ", ".join(f"{k} {pct:.0f}%" for pct, k in busy)
    busy_share = row["learner"]["busy"]
    learner = "" if math.isnan(busy_share) else (
        f" The learner was training {busy_share:.0%} of the time: " +
        ("flat out, so it cannot keep its replay ratio with more data." if busy_share >= 0.9 else
         "the rest it waited for data (its replay ratio reached) or for the replay's answers."))
    return f"- What saturated first: {what}. Busiest single processes then: {listed}; {machine}.{learner}"


LABELS = {"router": "the router", "replay": "the replay", "learner": "the learner", "workers": "a load worker"}


def _ms(seconds: float) -> str:
    if math.isinf(seconds):
        return "∞"
    return "–" if math.isnan(seconds) else f"{1e3 * seconds:,.0f} ms" if seconds < 10 else f"{seconds:,.1f} s"


def _throughput_table(rows: list[dict]) -> list[str]:
    out = ["| N | workers | offered/s | stored/s | positions/s | ack p50 | ack p99 | lost | resent | weights fan-out "
           "p50 / max (versions) | learner samples/s (busy, samples per position) | the dashboard: bound by |",
           "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|"]
    for r in rows:
        f, lr = r["fanout"], r["learner"]
        fan = f"{_ms(f['p50_s'])} / {_ms(f['max_s'])} ({f['versions']}" + (
            f", {f['incomplete']} not reaching all)" if f["incomplete"] else ")")
        out.append(f"| {r['actors']} | {r['workers']} | {r['offered_per_s']:.1f} | **{r['stored_per_s']:.1f}** | "
                   f"{r['positions_per_s']:,.0f} | {_ms(r['ack_p50_s'])} | **{_ms(r['ack_p99_s'])}** | "
                   f"**{r['lost']}** | "
                   f"{r['resent']} | {fan} | {lr['samples_per_s']:,.0f} ({lr['busy']:.0%}, ratio "
                   f"{lr['samples_per_s'] / max(r['positions_per_s'], 1e-9):.1f}) | {_verdict(r.get('dashboard'))} |")
    return out


def _verdict(d: dict | None) -> str:
    if not d or not d["answered"]:
        return "– (no answer)"
    v = d["bottleneck"]
    if not v:
        return "– (under a minute of reports)"
    return f"{v['part']} (busy {v['busy_fraction']:.0%}, ratio {v['replay_ratio']:.1f} of {v['replay_ratio_target']:g})"


def _process_table(rows: list[dict]) -> list[str]:
    names = ("router", "replay", "learner", "workers")
    out = ["| N | " + " | ".join(f"{n} CPU" for n in names) + " | others (cores) | " +
           " | ".join(f"{n} RSS" for n in names) + " |", "|---:|" + "---:|" * (2 * len(names) + 1)]
    for r in rows:
        c = r["cpu"]
        workers = c["workers"]
        cpu = [f"{c[n]['cpu']:.0f}%" for n in names[:3]] + [f"{workers['cpu']:.0f}% (max {workers['cpu_max']:.0f}%)"]
        rss = [f"{c[n]['rss_mb']:,.0f} MB" for n in names]
        out.append(f"| {r['actors']} | " + " | ".join(cpu) + f" | {r['others_cores']:.2f} | " + " | ".join(rss) + " |")
    return out


def capacity_markdown(cfg: CapacityConfig | None = None) -> str:
    """Run the ramp and return the section of docs/benchmarks.md."""
    cfg = cfg or CapacityConfig()
    r = measure(cfg)
    print(f"capacity: the store, the logs and the workers' reports are in {r['root']}", file=sys.stderr)
    return render(r, cfg)


def command(cfg: CapacityConfig) -> str:
    """The command line of this ramp (the flags of `tat bench` that differ from the defaults)."""
    flags = ""
    if cfg.actors != CapacityConfig.actors:
        flags += f" --capacity-actors {','.join(map(str, cfg.actors))}"
    if cfg.window_s != CapacityConfig.window_s:
        flags += f" --capacity-window {cfg.window_s:g}"
    return f"tat bench --only capacity{flags}"


def render(r: dict, cfg: CapacityConfig) -> str:
    pool, rows = r["pool"], r["rows"]
    size = max((row["weights_bytes"] for row in rows), default=0)
    batch = next((f"{row['learner']['batch']:.0f}" for row in rows if math.isfinite(row["learner"]["batch"])), "?")
    source = (f"recorded at the start by a real `tat actor` (K = {cfg.pool_episodes} games, M = {cfg.recorder_nodes}, "
              "the learner's weights)" if pool.get("source") == "recorded" else
              f"the newest of the kept store {pool.get('source')}")
    sessions = "one zenoh session each" if cfg.actors_per_session == 1 else \
        f"{cfg.actors_per_session} per zenoh session"
    return "\n".join([
        TITLE, "",
        f"Command: `{command(cfg)}` (`make bench-capacity` runs the defaults; {r['minutes']:.1f} min). Machine: "
        f"{machine_description()}. Services: `tat router` without access control, `tat replay` (SQLite on disk, "
        f"WAL, one fsync per transaction) and a training `tat learner` (`--network {cfg.network}`, continuous "
        f"schedule, replay ratio {default_of(LearnerConfig, 'replay_ratio'):g}, its default batch size: "
        f"{batch} samples a step, a version every {cfg.publish_every} steps: "
        f"{size / 1e6:.2f} MB a message), each a process on loopback. Load: N synthetic actors in P worker "
        f"processes, {sessions}"
        f", every one with the actor's own BusSender (spool in {cfg.spool_root}, resend after {cfg.retry_after_s:g} s, "
        f"deleted on ack), its ack subscriber, a subscriber on the weights (it reads the version; it neither loads "
        f"them nor asks weights/latest at its start, as a real actor does) and a heartbeat every "
        f"{cfg.heartbeat_s:g} s. Each sends, at Poisson times, {cfg.rate:g} episodes/s, "
        f"each a copy under a fresh id (`<actor>.<boot>.<n>`) of one of {pool.get('episodes')} real episodes "
        f"({pool.get('moves', 0):.1f} moves, {pool.get('bytes', 0) / 1e3:.1f} kB on average) {source}. The load "
        "shares the machine with the services, so every figure is a floor.", "",
        f"Each step: {cfg.warmup_s:g} s warm-up, a {cfg.window_s:g} s window, then up to {cfg.drain_s:g} s for the "
        "acks. Stored/s and positions/s: rows of the step's actors committed in the window (the store). Ack: first "
        "send → ack at the synthetic actor, of the episodes sent in the window (one never acknowledged counts as "
        "infinitely late). Lost: sent and not in the store after the drain, checked by id. Fan-out: the learner's "
        "`published weights vN` log line (written when the put returns) to the last of the N actors receiving vN, "
        "for the versions published in the window. Learner: samples trained per second over the window (its "
        "learner/samples) and its busy share (learner/busy_fraction; the rest is waiting for data). CPU: % of one "
        "core over the window (/proc); workers: all P together (and the busiest); others: cores used by processes "
        f"outside the bench. Bounds: ack p99 > {cfg.max_ack_p99_s:g} s, any loss, or the workers' sends running "
        f"more than {cfg.max_lag_s:g} s late (p99).", "",
        "### Throughput, acks, loss and weights", "", *_throughput_table(rows), "",
        "### CPU (% of one core over the window) and memory (RSS at the window's end)", "", *_process_table(rows), "",
        f"- The ramp stopped: {r['stopped_by']}." if r["stopped_by"] else
        f"- The ramp ran to its last step (N = {cfg.actors[-1]}) without crossing a bound.",
        saturated_line(r), ""])


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -m tat.bench.capacity SPEC.json (a load worker of `tat bench --only capacity`)")
    sys.exit(worker_main(sys.argv[1]))
