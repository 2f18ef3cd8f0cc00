"""One step of a capacity ramp: N synthetic actors in their worker processes, the window
measured around them, and the step's row of figures."""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

from tat.bench.capacity_config import WorkerSpec
from tat.bench.capacity_procs import cpu_figures, proc_sample
from tat.bench.capacity_services import CapacityBench, dashboard_verdict, store_rows
from tat.bench.capacity_worker import WorkerFailed
from tat.bench.watch import cpu_jiffies, log_times, others_cores
from tat.bus.lifecycle import write_atomically
from tat.supervise import wait_for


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
                self.procs.append(subprocess.Popen([sys.executable, "-m", "tat.bench.capacity_worker", str(path)],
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


def quantile(values: list[float], q: float) -> float:
    """Nearest-rank quantile (an unacknowledged episode counts as infinitely late)."""
    if not values:
        return math.nan
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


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
