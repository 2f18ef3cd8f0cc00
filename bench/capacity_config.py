"""The settings of a capacity ramp (`CapacityConfig`) and of one of its load workers
(`WorkerSpec`, the JSON file a worker process is started with)."""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

from tat.actor.config import ActorConfig
from tat.bus.options import default_of
from tat.learner.config import LearnerConfig

RUN = "capacity"
"""The bus run of every ramp (its services, the recorder and the synthetic actors)."""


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
