"""What the loop benchmark watches: other processes' CPU use, heartbeats and weights on the
bus, and the times of log lines (every `tat` process logs with a millisecond timestamp).

The machine may be shared (tests, builds); `wait_quiet` holds a measurement until others
are nearly idle, and `others_cores` says how much they used during it anyway."""
from __future__ import annotations

import os
import re
import sys
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from tat.bus.schemas import Metrics, Weights, decode
from tat.bus.session import payload_of


def cpu_jiffies() -> tuple[int, int]:
    """(busy jiffies of the machine's processes, jiffies of this process and its descendants).
    Interrupt time is left out: loopback traffic and fsyncs of the benchmark itself land there."""
    with open("/proc/stat") as f:
        user, nice, system = map(int, f.readline().split()[1:4])
    parent: dict[int, int] = {}
    spent: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parent[int(entry)] = int(fields[1])
        spent[int(entry)] = int(fields[11]) + int(fields[12])  # utime + stime
    ours, frontier = set(), {os.getpid()}
    while frontier:
        ours |= frontier
        frontier = {p for p, pp in parent.items() if pp in frontier} - ours
    return user + nice + system, sum(spent.get(p, 0) for p in ours)


def others_cores(before: tuple[int, int], after: tuple[int, int], seconds: float) -> float:
    """Cores that processes outside this benchmark kept busy between two `cpu_jiffies()`."""
    tick = os.sysconf("SC_CLK_TCK")
    return max(0.0, ((after[0] - before[0]) - (after[1] - before[1])) / tick / seconds)


def wait_quiet(cores: float, max_wait_s: float) -> float:
    """Wait (at most `max_wait_s`) until other processes use under `cores` cores over 2 s;
    the seconds waited."""
    began = time.monotonic()
    while time.monotonic() - began < max_wait_s:
        before, t = cpu_jiffies(), time.monotonic()
        time.sleep(2.0)
        if others_cores(before, cpu_jiffies(), time.monotonic() - t) < cores:
            break
    waited = time.monotonic() - began
    if waited > 2.5:
        print(f"loop: waited {waited:.0f} s for other processes to calm down", file=sys.stderr)
    return waited



class Heartbeats:
    """Every actor heartbeat of one run: (timestamp, actor id, values)."""

    def __init__(self, session: Any, keys: Any) -> None:
        self._lock = threading.Lock()
        self.beats: list[tuple[float, str, dict[str, float]]] = []
        self._sub = session.declare_subscriber(f"{keys.root}/metrics/actor/*", self._on)

    def _on(self, sample: Any) -> None:
        m = decode(payload_of(sample), Metrics)
        with self._lock:
            self.beats.append((m.timestamp, m.id, dict(m.values)))

    def of(self, actor: str, t0: float = 0.0, t1: float = float("inf")) -> list[tuple[float, dict[str, float]]]:
        with self._lock:
            return [(t, v) for t, i, v in self.beats if i == actor and t0 <= t <= t1]

    def rate(self, actor: str, name: str, t0: float, t1: float) -> tuple[float, float]:
        """(increase of `name` per second between the first and last beats in [t0, t1], increase)."""
        beats = self.of(actor, t0, t1)
        if len(beats) < 2:
            raise RuntimeError(f"{actor}: fewer than two heartbeats in the window")
        (ta, a), (tb, b) = beats[0], beats[-1]
        return (b[name] - a[name]) / (tb - ta), b[name] - a[name]

    def close(self) -> None:
        self._sub.undeclare()


class Arrivals:
    """Unix time each weights version first reached this process over the bus."""

    def __init__(self, session: Any, keys: Any) -> None:
        self.times: dict[int, float] = {}
        self._sub = session.declare_subscriber(keys.weights, self._on)

    def _on(self, sample: Any) -> None:
        at = time.time()
        self.times.setdefault(decode(payload_of(sample), Weights).version, at)

    def close(self) -> None:
        self._sub.undeclare()


STAMP = r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) "


def log_times(path: Path, pattern: str) -> dict[int, float]:
    """version -> unix time of the first log line matching `pattern` (with a (\\d+) group)."""
    out: dict[int, float] = {}
    rx = re.compile(STAMP + r".*" + pattern)
    for line in path.read_text(errors="replace").splitlines():
        m = rx.match(line)
        if m:
            t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            out.setdefault(int(m.group(2)), t)
    return out
