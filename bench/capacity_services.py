"""The services of a capacity ramp (router, replay, learner, as `tat run` starts them), the
pool a real actor records for it, and what the services tell the ramp: the learner's metrics,
the store's rows, the dashboard's verdict."""
from __future__ import annotations

import json
import math
import sqlite3
import threading
import urllib.error
import urllib.request
from contextlib import closing
from pathlib import Path
from typing import Any

import numpy as np

from tat.bench.capacity_config import RUN, CapacityConfig
from tat.bench.capacity_worker import read_pool
from tat.bus.schemas import Metrics, decode, encode
from tat.bus.session import BusError, Keys, make_config, payload_of, query
from tat.replay.store import FILENAME
from tat.supervise import Supervisor, free_port, port_open, wait_for

RECORDER = "recorder"
"""Actor id of the real actor that plays the pool."""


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


def dashboard_verdict(port: int) -> dict:
    """What the learner's dashboard says bounds the run (`tat.dashboard.bottleneck`), as a
    user sees it at the end of the window: {"answered", "bottleneck" (None until it has a
    minute of the learner's reports)}."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/summary", timeout=10) as reply:
            return {"answered": True, "bottleneck": json.loads(reply.read()).get("bottleneck")}
    except (OSError, urllib.error.URLError, ValueError) as exc:
        return {"answered": False, "bottleneck": None, "error": str(exc)}
