"""The `loop` section of `make bench`: the distributed system's rates on this machine.

    actors    router, replay and an idle learner (default network, publishes v0 and never
              trains) as processes; N = 1 then 2 actor processes (ResNet-20, K games,
              EXPIRE) for each M, and once with TensorFlow's own thread default. Positions/s
              from the actors' heartbeats (actor/moves_played counts every move, unfinished
              games included) over a fixed window after a warm-up, held until other
              processes are idle (`tat.bench.watch`); episodes/hour = positions/s x 3600 / mean
              moves per episode.
    learner   `python -m tat.learner.bench`: samples/s of the thesis's training step, alone.
    bus       publish -> ack (the actors' actor/ack_latency_s: spool written, episode
              published, stored in one fsynced transaction, ack back) and the store's
              received - created; weights: a training learner (--episodes-per-update small)
              publishes, the actors swap in between rounds: the learner's "published weights
              vN" log line to each actor's "playing with weights version N" line.
    capacity  actors one learner serves = learner samples/s / (positions/s per actor x
              samples trained per new position), the latter 1 in the thesis schedule and up
              to --replay-ratio (8 by default) in the continuous one.
"""
from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tat.actor.config import ActorConfig
from tat.bench.watch import Arrivals, Heartbeats, cpu_jiffies, log_times, others_cores, wait_quiet
from tat.bus.options import default_of
from tat.bus.schemas import Episode, decode
from tat.bus.session import BusError, Keys, make_config, query
from tat.learner.config import LearnerConfig
from tat.machine import machine_description
from tat.supervise import Supervisor, free_port, port_open
from tat.supervise import wait_for as poll

TITLE = "## The distributed training loop (issue: The distributed training loop)"


@dataclass(frozen=True)
class LoopBenchConfig:
    agent: str = default_of(ActorConfig, "agent")
    """The actors' and the learner's --agent."""
    games: int = default_of(ActorConfig, "games")
    """K games per actor."""
    phases: tuple[tuple[int, int, tuple[int, ...]], ...] = ((500, 1, (1, 2)), (500, 0, (1,)), (50, 1, (1, 2)))
    """(M, the actors' --tf-threads, N values): for each, actors are started one after the
    other and a window measured at every N; then they are stopped (but the last phase's run
    on for the weights latency). M = 500 is the thesis's; --tf-threads 0 (TensorFlow's
    default, a thread per core) is there to show what the actor's default of 1 gains."""
    root_selection: str = "uct"
    """The actors' root selection: the thesis's UCT, which the loop tables of docs/benchmarks.md
    were measured with (the default run's Gumbel root costs 1.6 times UCT's per episode at the
    same M: docs/results.md)."""
    warmup_s: float = 15.0
    """Seconds after an actor's first move before its window opens (the first move builds
    fresh trees of M simulations; the compiled network's buckets get traced)."""
    window_s: dict[int, float] | None = None
    """Window per M (default 40 s for M >= 200, else 30 s)."""
    heartbeat_s: float = 2.0
    weights_s: float = 40.0
    """How long the training learner runs for the weights latency."""
    episodes_per_update: int = 4
    learner_seconds: float = 8.0
    """Timed seconds per batch size of the learner's training step."""
    batches: tuple[int, ...] = (32, 256)
    quiet_cores: float = 0.15
    """A window opens once other processes use less than this many cores (over 2 s) ..."""
    quiet_wait_s: float = 90.0
    """... or after this many seconds of waiting for it."""
    seed: int = 1

    def window(self, m: int) -> float:
        return (self.window_s or {}).get(m, 40.0 if m >= 200 else 30.0)


def wait_for(condition: Callable[[], Any], timeout: float, what: str, bench: Bench | None = None) -> Any:
    """`tat.supervise.wait_for`, checking that the bench's processes are alive between polls."""
    return poll(condition, timeout, what, poll_s=0.25, check=None if bench is None else bench.check_alive)


# === The runs ===========================================================================

class Bench:
    """One run's processes and observations."""

    def __init__(self, sup: Any, root: Path, port: int, cfg: LoopBenchConfig) -> None:
        self.sup, self.root, self.cfg, self.port = sup, root, cfg, port
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.keys = Keys("bench")
        self.bus = ["--connect", self.endpoint, "--run", "bench"]
        self.session: Any = None
        self.beats: Heartbeats | None = None
        self.stopped: set[str] = set()

    def check_alive(self) -> None:
        for child in self.sup.dead():
            if child.name not in self.stopped:
                raise RuntimeError(f"{child.name} exited ({child.proc.returncode}):\n{child.tail()}")

    def stop(self, child: Any) -> None:
        self.stopped.add(child.name)
        self.sup.stop(child)

    def start_services(self) -> None:
        """The router, our session on it, the replay and the idle learner."""
        import zenoh

        self.sup.start("router", "router", "--listen", self.endpoint)
        wait_for(lambda: port_open(self.port), 30, "the router")
        self.session = zenoh.open(make_config([self.endpoint], [], mode="client"))
        self.beats = Heartbeats(self.session, self.keys)
        self.arrivals = Arrivals(self.session, self.keys)
        self.sup.start("replay", "replay", "--store", str(self.root / "replay"), "--metrics-interval", "2", *self.bus)
        self.learner = self.start_learner(10**9)  # never trains: publishes v0 only

    def start_learner(self, episodes_per_update: int) -> Any:
        child = self.sup.start(f"learner-{episodes_per_update}", "learner", "--agent", self.cfg.agent,
                               "--network", "default", "--seed",
                               str(self.cfg.seed), "--schedule", "thesis", "--episodes-per-update",
                               str(episodes_per_update), "--dashboard", "off", *self.bus)

        def ready() -> bool:
            try:
                return bool(query(self.session, self.keys.weights_latest, b"", timeout=2.0))
            except BusError:
                return False
        wait_for(ready, 120, "the learner's weights", self)
        return child

    def start_actor(self, name: str, m: int, threads: int) -> Any:
        child = self.sup.start(name, "actor", "--agent", self.cfg.agent, "--id", name, "--games", str(self.cfg.games),
                               "--nodes", str(m), "--root-selection", self.cfg.root_selection,
                               "--tf-threads", str(threads),
                               "--spool", str(self.root / "spool"), "--heartbeat", str(self.cfg.heartbeat_s),
                               "--seed", str(self.cfg.seed + len(self.sup.children)), *self.bus)
        beats = self.beats
        assert beats is not None  # listening since start_services
        wait_for(lambda: any(v.get("actor/moves_played", 0) > 0 for _, v in beats.of(name)), 180,
                 f"{name}'s first move", self)
        return child

    def window(self, actors: list[str], m: int) -> dict:
        """Rates of `actors` over one window, opened once the newest has warmed up."""
        time.sleep(self.cfg.warmup_s)
        wait_quiet(self.cfg.quiet_cores, self.cfg.quiet_wait_s)
        t0, cpu0 = time.time(), cpu_jiffies()
        time.sleep(self.cfg.window(m))
        t1, cpu1 = time.time(), cpu_jiffies()
        beats = self.beats
        assert beats is not None  # listening since start_services
        per = {a: {k: beats.rate(a, k, t0, t1) for k in ("actor/moves_played", "actor/simulations",
                                                         "actor/episodes")} for a in actors}
        return {"nodes": m, "actors": len(actors), "window_s": t1 - t0, "ids": actors,
                "others_cores": others_cores(cpu0, cpu1, t1 - t0),
                "positions_per_s": sum(p["actor/moves_played"][0] for p in per.values()),
                "sims_per_s": sum(p["actor/simulations"][0] for p in per.values()),
                "episodes_in_window": sum(p["actor/episodes"][1] for p in per.values())}

    def sweep(self) -> list[dict]:
        rows = []
        for phase, (m, threads, counts) in enumerate(self.cfg.phases):
            names: list[str] = []
            for n in counts:
                while len(names) < n:
                    names.append(f"p{phase}-{len(names)}")
                    print(f"loop: M = {m}, --tf-threads {threads}: starting {names[-1]} …", file=sys.stderr)
                    self.start_actor(names[-1], m, threads)
                rows.append({**self.window(list(names), m), "tf_threads": threads})
                print(f"loop: M = {m}, N = {n}: {rows[-1]['positions_per_s']:.1f} positions/s", file=sys.stderr)
            if phase < len(self.cfg.phases) - 1:
                for child in [c for c in self.sup.children if c.name in names]:
                    self.stop(child)
        return rows

    def close(self) -> None:
        if self.beats is not None:
            self.beats.close()
            self.arrivals.close()
        if self.session is not None:
            self.session.close()


# === Figures from the store and the logs ================================================

def store_figures(store: Path, rows: list[dict]) -> dict:
    """Moves per episode of each M's actors, and the store's received - created latency."""
    with sqlite3.connect(f"file:{store}?mode=ro", uri=True) as db:
        stored = db.execute("SELECT actor, moves, total_return, received, payload FROM episodes").fetchall()
    nodes = {a: row["nodes"] for row in rows for a in row["ids"]}
    by_m: dict[int, list[tuple[int, float]]] = {}
    lags = []
    for actor, moves, ret, received, payload in stored:
        by_m.setdefault(nodes[actor], []).append((moves, ret))
        lags.append(received - decode(payload, Episode).created)
    lengths = {m: (float(np.mean([x for x, _ in v])), float(np.mean([r for _, r in v])), len(v))
               for m, v in by_m.items()}
    return {"lengths": lengths, "commit_lag_s": float(np.median(lags)), "commit_lag_p90_s":
            float(np.percentile(lags, 90)), "stored": len(lags)}


def weights_latency(bench: Bench, actors: list[str]) -> dict:
    """Stop the idle learner, run a training one, pair publications with the actors' swaps."""
    bench.stop(bench.learner)
    print("loop: weights latency with a training learner …", file=sys.stderr)
    learner = bench.start_learner(bench.cfg.episodes_per_update)
    time.sleep(bench.cfg.weights_s)
    published = log_times(learner.log_path, r"published weights v(\d+)")
    lags, taken = [], 0
    for a in actors:
        used = log_times(bench.root / "logs" / f"{a}.log", r"playing with weights version (\d+)")
        pairs = [used[v] - published[v] for v in used if v in published and v > 0]
        lags += pairs
        taken += len(pairs)
    versions = max(published) if published else 0
    if not lags:
        raise RuntimeError("no weights version was published and taken in time")
    arrived = [t - published[v] for v, t in bench.arrivals.times.items() if v in published and v > 0]
    return {"versions": versions, "swaps": taken, "median_s": float(np.median(lags)),
            "p90_s": float(np.percentile(lags, 90)), "max_s": float(max(lags)),
            "bus_median_s": float(np.median(arrived)), "bus_p90_s": float(np.percentile(arrived, 90))}


def ack_latency(beats: Heartbeats) -> dict:
    values = [v["actor/ack_latency_s"] for _, _, v in beats.beats if np.isfinite(v.get("actor/ack_latency_s", np.nan))]
    return {"median_s": float(np.median(values)), "p90_s": float(np.percentile(values, 90)), "beats": len(values)}


def learner_figures(cfg: LoopBenchConfig) -> dict:
    cmd = [sys.executable, "-m", "tat.learner.bench", "--seconds", str(cfg.learner_seconds),
           *[a for b in cfg.batches for a in ("--batch", str(b))]]
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2"}
    out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True, timeout=600, env=env).stdout
    return {r["batch"]: r for r in json.loads(out)["rows"]}


def measure(cfg: LoopBenchConfig) -> dict:
    began = time.monotonic()
    print("loop: learner training speed …", file=sys.stderr)
    wait_quiet(cfg.quiet_cores, cfg.quiet_wait_s)
    learner = learner_figures(cfg)
    root = Path(tempfile.mkdtemp(prefix="tat-loopbench-"))
    with Supervisor(root / "logs", grace_s=20) as sup:
        bench = Bench(sup, root, free_port(), cfg)
        try:
            bench.start_services()
            rows = bench.sweep()
            weights = weights_latency(bench, rows[-1]["ids"])
            assert bench.beats is not None  # listening since start_services
            acks = ack_latency(bench.beats)
        finally:
            bench.close()
    store = store_figures(root / "replay" / "replay.sqlite3", rows)
    return {"learner": learner, "rows": rows, "weights": weights, "acks": acks, "store": store,
            "seconds": time.monotonic() - began, "root": str(root)}


# === The section ========================================================================

def loop_markdown(cfg: LoopBenchConfig | None = None) -> str:
    """Run the measurements and return the section of docs/benchmarks.md."""
    cfg = cfg or LoopBenchConfig()
    r = measure(cfg)
    windows = ", ".join(f"{cfg.window(m):.0f} s at M = {m}" for m in sorted({p[0] for p in cfg.phases}, reverse=True))
    return "\n".join([
        TITLE, "",
        f"Command: `tat bench --only loop` (part of `make bench`; {r['seconds'] / 60:.1f} min). "
        f"Machine: {machine_description()}. Every component is a `tat` process on loopback through one zenoh "
        "router, as `tat run` starts them: the replay (SQLite, fsync per transaction), a learner, and the "
        f"actors, each with its own tat-server. Actors: {cfg.agent.upper()} with the "
        f"{cfg.root_selection.upper()} root, ResNet-20, K = {cfg.games} games each, the "
        "untrained version-0 network (the learner only publishes v0 while throughput is measured), episodes "
        f"cut at 1000 s. Each N = 2 row adds a second actor to the running first one; a window opens "
        f"{cfg.warmup_s:.0f} s after the newest actor's first move and lasts {windows}. The machine has "
        f"{os.cpu_count()} cores, so N = 2 actors leave nothing for the rest.", "",
        *_actor_table(r, cfg), *_learner_table(r), *_bus_lines(r, cfg), *_capacity_table(r, cfg)])


def _actor_table(r: dict, cfg: LoopBenchConfig) -> list[str]:
    lengths = r["store"]["lengths"]
    rows = ["### Self-play throughput of N actor processes", "",
            "Positions/s: moves played per second, from the heartbeats' actor/moves_played (every move, "
            "unfinished games included). Episodes/hour = positions/s × 3600 / mean moves per episode, the "
            "mean over every episode stored at that M: the K games of an actor start together and end in "
            "bursts, so episodes counted in a short window say little (they are shown as counted). TF threads: "
            "the actors' --tf-threads (1, the default, or 0: TensorFlow's own default of a thread per core). "
            "Others' CPU: cores kept busy by processes outside the benchmark during the window (from /proc; a "
            f"window waits up to {cfg.quiet_wait_s:.0f} s for them to drop under {cfg.quiet_cores} cores).", "",
            "| M | N actors | TF threads | positions/s | per actor | simulations/s | episodes/hour | moves per "
            "episode (episodes) | mean survival | episodes ended in the window | others' CPU |",
            "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in r["rows"]:
        moves, survival, count = lengths.get(row["nodes"], (float("nan"), float("nan"), 0))
        per_hour = row["positions_per_s"] * 3600 / moves if count else float("nan")
        threads = "per core" if row["tf_threads"] == 0 else str(row["tf_threads"])
        rows.append(f"| {row['nodes']} | {row['actors']} | {threads} | **{row['positions_per_s']:.1f}** | "
                    f"{row['positions_per_s'] / row['actors']:.1f} | {row['sims_per_s']:,.0f} | **{per_hour:,.0f}** | "
                    f"{moves:.1f} ({count}) | {survival:.1f} s | {row['episodes_in_window']:.0f} | "
                    f"{row['others_cores']:.2f} cores |")
    return rows + [""]


def _learner_table(r: dict) -> list[str]:
    rows = ["### Learner training speed (`python -m tat.learner.bench`, the learner alone)", "",
            "The thesis schedule's step (`PolicyValueTrainer.train_batch`: input encoding, forward, AlphaZero "
            "losses, backward, Adam) on the default network, random valid positions, TensorFlow on every core; "
            "median of about one-second chunks.", "",
            "| batch | samples/s | gradient steps/s |", "|---:|---:|---:|"]
    rows += [f"| {b} | **{x['samples_per_s']:,.0f}** | {x['steps_per_s']:.1f} |"
             for b, x in sorted(r["learner"].items())]
    return rows + [""]


def _bus_lines(r: dict, cfg: LoopBenchConfig) -> list[str]:
    a, s, w = r["acks"], r["store"], r["weights"]
    return ["### What the bus costs", "",
            f"- Episode publish → ack (actor/ack_latency_s: published → stored in one fsynced SQLite "
            f"transaction → ack received; the median of each {cfg.heartbeat_s:g} s heartbeat): median "
            f"**{1e3 * a['median_s']:.1f} ms**, p90 {1e3 * a['p90_s']:.1f} ms over {a['beats']} heartbeats.",
            f"- Episode end → row written (the store's `received` − the episode's `created`: spool write and "
            f"fsync, publish, router, the replay's inbox; the commit's own fsync comes after): median "
            f"**{1e3 * s['commit_lag_s']:.1f} ms**, p90 {1e3 * s['commit_lag_p90_s']:.1f} ms over "
            f"{s['stored']} episodes.",
            f"- Weights publication → use (a learner training every {cfg.episodes_per_update} episodes with "
            f"the last row's actors; its `published weights vN` log line to each actor's `playing with weights "
            f"version N`, which waits for the actor's current round and loads the arrays): median "
            f"**{1e3 * w['median_s']:.0f} ms**, p90 {1e3 * w['p90_s']:.0f} ms, max {1e3 * w['max_s']:.0f} ms over "
            f"{w['swaps']} swaps (versions 1..{w['versions']} in {cfg.weights_s:.0f} s; an actor skips versions "
            f"that came while it was busy). Of that, the bus (the same log line to the benchmark's own "
            f"subscriber receiving the ~1.1 MB message): median {1e3 * w['bus_median_s']:.1f} ms, p90 "
            f"{1e3 * w['bus_p90_s']:.1f} ms.", ""]


def _capacity_table(r: dict, cfg: LoopBenchConfig) -> list[str]:
    single = {row["nodes"]: row["positions_per_s"] for row in r["rows"]
              if row["actors"] == 1 and row["tf_threads"] == 1}
    batches = sorted(r["learner"])
    ratio = default_of(LearnerConfig, "replay_ratio")
    rows = ["### How many actors one learner serves", "",
            "actors = learner samples/s ÷ (positions/s per actor × samples trained per new position). The "
            "thesis schedule trains one pass over the positions of every N new episodes, so each new position "
            f"is trained once (factor 1); the continuous schedule, the default, trains up to --replay-ratio "
            f"samples per new position (default R = {ratio:g}, `LearnerConfig.replay_ratio`), so the same "
            f"learner keeps the ratio for 1/{ratio:g} as many actors. Positions/s per actor: the N = 1 row (one "
            "actor alone on this machine), as the learner's figure is the learner alone on it.", "",
            "| M | positions/s per actor | " + " | ".join(f"actors at batch {b}, factor 1" for b in batches)
            + " | " + " | ".join(f"at batch {b}, R = {ratio:g}" for b in batches) + " |",
            "|---:|---:|" + "---:|" * (2 * len(batches))]
    for m, pps in single.items():
        once = " | ".join(f"**{r['learner'][b]['samples_per_s'] / pps:,.0f}**" for b in batches)
        at_ratio = " | ".join(f"{r['learner'][b]['samples_per_s'] / (pps * ratio):,.1f}" for b in batches)
        rows.append(f"| {m} | {pps:.1f} | {once} | {at_ratio} |")
    return rows + [""]
