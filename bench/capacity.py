"""The `capacity` section of `make bench` (issue 28): run the ramp that finds how many actors
one router, one replay and one learner carry, loading them until a bound breaks.

    services  `tat router` (no access control), `tat replay` (SQLite on disk, one fsync per
              transaction) and a training `tat learner` (continuous schedule), processes on
              loopback, as `tat run` starts them (`tat.bench.capacity_services`).
    pool      a real `tat actor` plays K games against them once; its stored episodes are
              the pool every synthetic actor replays (real schema, real sizes).
    load      N synthetic actors in P worker processes (`python -m tat.bench.capacity_worker
              SPEC`), each with its own zenoh session, its own BusSender (spool under /dev/shm,
              publish, resend after 10 s, delete on ack) under ids <actor>.<boot>.<n>, its ack
              subscriber and a subscriber on the weights; each sends a copy of a pool episode
              at Poisson times, `rate` a second on average.
    ramp      for each N (`tat.bench.capacity_step`): warm-up, a measured window, a drain (acks
              for everything sent); then the figures (the store, the workers' reports, /proc,
              the learner's metrics and log); the ramp (here) stops at the first bound crossed
              (ack p99, loss, the workers falling behind) or when a service dies.

The settings are `tat.bench.capacity_config`'s, the markdown `tat.bench.capacity_render`'s.
Time stamps are wall-clock (`time.time()`) on one machine, so times of different processes
compare.
"""
from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from tat.bench.capacity_config import CapacityConfig
from tat.bench.capacity_render import render
from tat.bench.capacity_services import CapacityBench, ServiceDied
from tat.bench.capacity_step import Step
from tat.bench.capacity_worker import WorkerFailed
from tat.supervise import Supervisor, WaitTimeout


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


def capacity_markdown(cfg: CapacityConfig | None = None) -> str:
    """Run the ramp and return the section of docs/benchmarks.md."""
    cfg = cfg or CapacityConfig()
    r = measure(cfg)
    print(f"capacity: the store, the logs and the workers' reports are in {r['root']}", file=sys.stderr)
    return render(r, cfg)
