"""What the learner tells its dashboard: the newest metrics and the published versions, in a
thread-safe in-memory summary the learner writes and the dashboard's threads read.

Tags are slash-namespaced and the same everywhere (TensorBoard, the Metrics on the bus, the
dashboard): losses/value, losses/policy, losses/total (DQN: losses/q, losses/total),
learner/learning_rate, learner/samples_per_s, learner/replay_ratio, learner/version, ...
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class VersionRecord:
    """One published weights version."""

    version: int
    published: float
    """Unix time of the publication."""
    train_time: float
    """The learner's training wall time at publication, in seconds."""
    steps: int
    episodes: int


class Summary:
    """Latest metrics and the version history, readable from any thread (e.g. a dashboard)."""

    def __init__(self, history: int = 10_000) -> None:
        self._lock = threading.Lock()
        self._metrics: dict[str, float] = {}
        self._updated = 0.0
        self._versions: deque[VersionRecord] = deque(maxlen=history)

    def record_metrics(self, values: dict[str, float], when: float | None = None) -> None:
        with self._lock:
            self._metrics.update(values)
            self._updated = time.time() if when is None else when

    def record_version(self, record: VersionRecord) -> None:
        with self._lock:
            self._versions.append(record)

    def latest(self) -> tuple[dict[str, float], float]:
        """A copy of the newest metrics and when they were recorded (Unix time, 0 = never)."""
        with self._lock:
            return dict(self._metrics), self._updated

    def versions_since(self, version: int) -> list[VersionRecord]:
        """The records of versions newer than `version`, oldest first (cheap for a poller)."""
        with self._lock:
            newer = []
            for record in reversed(self._versions):
                if record.version <= version:
                    break
                newer.append(record)
        return newer[::-1]

    def snapshot(self) -> dict[str, Any]:
        """A JSON-able copy: {"metrics": {...}, "updated": t, "versions": [{...}, ...]}."""
        with self._lock:
            return {"metrics": dict(self._metrics), "updated": self._updated,
                    "versions": [asdict(v) for v in self._versions]}
