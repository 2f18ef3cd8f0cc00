"""The capacity section of docs/benchmarks.md, rendered from a ramp's result: its command
line, the setup in words, the two tables and what saturated first."""
from __future__ import annotations

import math
import os

from tat.bench.capacity_config import CapacityConfig
from tat.bus.options import default_of
from tat.learner.config import LearnerConfig
from tat.machine import machine_description

TITLE = "## Capacity under load (issue 28)"
SATURATED = 85.0
"""% of one core from which a process counts as saturated."""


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
