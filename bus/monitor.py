"""A run as seen from the bus: the newest metrics of every component, the evaluations,
the weights versions. `tat run` prints it as a progress line, `tat smoke` judges it, and
the dashboard serves it."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from tat.bus.schemas import EvalResult, M, Metrics, SchemaError, Weights, decode
from tat.bus.session import Keys, payload_of

if TYPE_CHECKING:
    import zenoh

    from tat.bus.signing import Verifier

STALE_S = 30.0
"""A component whose last metrics are older than this is reported as stale."""


@dataclass(frozen=True)
class Seen:
    metrics: Metrics
    received: float = field(default_factory=time.time)

    @property
    def age_s(self) -> float:
        return time.time() - self.received


def metrics_source(key: str, keys: Keys) -> tuple[str, str] | None:
    """(component, id) of a metrics key tat/<run>/metrics/<component>/<id>, else None."""
    prefix = f"{keys.root}/metrics/"
    parts = key[len(prefix):].split("/") if key.startswith(prefix) else []
    return (parts[0], parts[1]) if len(parts) == 2 else None


class RunMonitor:
    """Subscribes to metrics/**, eval/* and weights of one run (thread-safe reads)."""

    def __init__(self, session: zenoh.Session, keys: Keys, verifier: Verifier | None = None) -> None:
        self.keys = keys
        self.verifier = verifier
        """The learner's public key: weights it did not sign are bad messages, no version."""
        self._lock = threading.Lock()
        self._metrics: dict[tuple[str, str], Seen] = {}
        self._evals: dict[int, EvalResult] = {}
        self._versions: set[int] = set()
        self.bad_messages = 0
        self._subscribers = [
            session.declare_subscriber(f"{keys.root}/metrics/**", self._on_metrics),
            session.declare_subscriber(keys.evals, self._on_eval),
            session.declare_subscriber(keys.weights, self._on_weights),
        ]

    def _decode(self, sample: zenoh.Sample, kind: type[M]) -> M | None:
        try:
            return decode(payload_of(sample), kind)
        except SchemaError:
            self.bad_messages += 1
            return None

    def _on_metrics(self, sample: zenoh.Sample) -> None:
        """Metrics are filed under their key's component and id, and only if the payload says
        the same: whoever may publish on one key cannot fake another component's figures."""
        m = self._decode(sample, Metrics)
        if m is None:
            return
        if metrics_source(str(sample.key_expr), self.keys) != (m.component, m.id):
            self.bad_messages += 1
            return
        with self._lock:
            self._metrics[(m.component, m.id)] = Seen(m)

    def _on_eval(self, sample: zenoh.Sample) -> None:
        e = self._decode(sample, EvalResult)
        if e is not None and str(sample.key_expr) != self.keys.eval(e.version):
            self.bad_messages += 1  # filed under its key's version or not at all
        elif e is not None:
            with self._lock:
                self._evals[e.version] = e

    def _on_weights(self, sample: zenoh.Sample) -> None:
        w = self._decode(sample, Weights)
        if w is not None and self.verifier is not None and not self.verifier.verify(w):
            self.bad_messages += 1
        elif w is not None:
            with self._lock:
                self._versions.add(w.version)

    def components(self, component: str) -> dict[str, Seen]:
        """id → newest metrics of every instance of `component` (actor, replay, learner, …)."""
        with self._lock:
            return {i: s for (c, i), s in self._metrics.items() if c == component}

    def everything(self) -> dict[tuple[str, str], Seen]:
        """(component, id) -> newest metrics of every instance seen, stale ones included."""
        with self._lock:
            return dict(self._metrics)

    def value(self, component: str, name: str, default: float = 0.0) -> float:
        """`name` summed over the instances of `component` that are not stale."""
        live = [s for s in self.components(component).values() if s.age_s < STALE_S]
        return float(sum(s.metrics.values.get(name, 0.0) for s in live)) if live else default

    def evals(self) -> list[EvalResult]:
        with self._lock:
            return [self._evals[v] for v in sorted(self._evals)]

    def versions(self) -> list[int]:
        """Weights versions seen published while monitoring."""
        with self._lock:
            return sorted(self._versions)

    def status_line(self) -> str:
        actors = self.components("actor")
        live = [s for s in actors.values() if s.age_s < STALE_S]
        versions = sorted({int(s.metrics.values.get("actor/weights_version", -1)) for s in live})
        evals = self.evals()
        latest = f"v{evals[-1].version}: {evals[-1].mean_return:.1f} s" if evals else "none yet"
        return (f"episodes stored {self.value('replay', 'replay/episodes'):.0f} | "
                f"learner v{self.value('learner', 'learner/version', -1):.0f} | "
                f"actors {len(live)}/{len(actors)} playing v{versions} at "
                f"{self.value('actor', 'selfplay/sims_per_s'):.0f} sims/s | latest eval {latest}")

    def close(self) -> None:
        for s in self._subscribers:
            s.undeclare()
