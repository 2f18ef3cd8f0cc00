"""The dashboard's `/metrics`: the newest metrics of every component of the run, in
Prometheus's text format, so that a Prometheus (and a Grafana on it) can watch a long run.

Every value a component publishes (`tat.bus.schemas.Metrics`) becomes a gauge named `tat_` +
its name with every character outside [A-Za-z0-9_] as `_` (`actor/weights_version` ->
`tat_actor_weights_version`, `process/rss_mb` -> `tat_process_rss_mb`), labelled with the
run, the component and the instance id; components silent for longer than `STALE_S` are left
out, and `tat_component_up` says which were. The text is made by prometheus_client.
"""
from __future__ import annotations

import math
import re
from collections.abc import Iterator

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from tat.bus.monitor import STALE_S, RunMonitor

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
LABELS = ("run", "component", "id")


def metric_name(name: str) -> str:
    """The Prometheus name of a tat metric."""
    return "tat_" + re.sub(r"[^A-Za-z0-9_]", "_", name)


class RunCollector(Collector):
    """Gauges from a RunMonitor, collected afresh at every scrape."""

    def __init__(self, monitor: RunMonitor, run: str) -> None:
        self.monitor, self.run = monitor, run

    def collect(self) -> Iterator[Metric]:
        families: dict[str, GaugeMetricFamily] = {}
        up = GaugeMetricFamily("tat_component_up", "1 if the component published metrics in the last "
                               f"{STALE_S:.0f} s", labels=LABELS)
        for (component, instance), seen in sorted(self.monitor.everything().items()):
            labels = [self.run, component, instance]
            live = seen.age_s < STALE_S
            up.add_metric(labels, 1.0 if live else 0.0)
            if not live:
                continue
            for name, value in sorted(seen.metrics.values.items()):
                if not math.isfinite(value):
                    continue  # NaN is "not measured yet" here, not a value to plot
                key = metric_name(name)
                if key not in families:
                    families[key] = GaugeMetricFamily(key, f"tat metric {name}", labels=LABELS)
                families[key].add_metric(labels, value)
        yield up
        yield from families.values()


def exposition(monitor: RunMonitor, run: str) -> bytes:
    """The text a scrape of /metrics gets."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(RunCollector(monitor, run))
    return generate_latest(registry)
