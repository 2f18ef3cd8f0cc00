"""`make bench`: run the benchmarks and write their figures to docs/benchmarks.md.

Each section runs real binaries on this machine and reports medians and ratios
measured in this one run, with the machine and the command that produced them.
`--only SECTION` reruns one section and replaces just it in the existing file."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from tat.actor.bench import SearchBenchConfig
from tat.bench.capacity import capacity_markdown as capacity_section
from tat.bench.capacity_config import CapacityConfig
from tat.bench.capacity_render import TITLE as CAPACITY_TITLE
from tat.bench.loop import loop_markdown as section
from tat.machine import machine_description

REPO = Path(__file__).resolve().parent.parent
SIM_BUILD = REPO / "sim" / "build"


@dataclass(frozen=True)
class BenchConfig:
    episodes: int = 1000
    """Whole episodes per policy for the in-process figures and the survival baseline."""
    tcp_requests: int = 20000
    """One-at-a-time requests per TCP measurement (pipelined runs send more)."""
    repeats: int = 5
    """TCP measurements per server; the median is reported."""
    search_seconds: float = SearchBenchConfig.seconds
    """Repetitions of a search sweep configuration stop at 3 or after this many seconds."""
    episode_games: int = SearchBenchConfig.episode_games
    """K of the search section's whole-episode run (the longest part, ~2-3 min)."""
    capacity_actors: tuple[int, ...] = CapacityConfig.actors
    """N synthetic actors of each step of the capacity ramp."""
    capacity_window_s: float = CapacityConfig.window_s
    """Seconds of each measured window of the capacity ramp."""
    output: Path = REPO / "docs" / "benchmarks.md"


def run_json(cmd: list[str]) -> dict:
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=600).stdout
    return json.loads(out)


def start_listening(cmd: list[str]) -> tuple[subprocess.Popen, int]:
    """Start a server that prints its port on its first stdout line."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.strip().isdigit():
        proc.kill()
        raise RuntimeError(f"{cmd[0]} did not print its port (got {line!r})")
    return proc, int(line)


def tcp_figures(server_cmd: list[str], requests: int, pattern: str = "episodes") -> dict:
    proc, port = start_listening(server_cmd)
    try:
        return run_json([str(SIM_BUILD / "bench_tcp"), str(port), str(requests), pattern])
    finally:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def median(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[len(ordered) // 2]


def tcp_section(config: BenchConfig) -> tuple[dict, dict, dict]:
    """Alternate echo and tat-server runs so all see the same machine state."""
    keys = ("one_at_a_time_per_s", "pipelined_8_per_s", "pipelined_64_per_s")
    server = [str(SIM_BUILD / "tat-server"), "--port", "0", "--once", "--seed", "1"]
    runs = (
        ([str(SIM_BUILD / "echo_server")], "episodes"),
        (server, "episodes"),
        (server, "rejected"),
    )
    samples: list[dict[str, list[float]]] = [{k: [] for k in keys} for _ in runs]
    for _ in range(config.repeats):
        for sink, (cmd, pattern) in zip(samples, runs):
            figures = tcp_figures(cmd, config.tcp_requests, pattern)
            for k in keys:
                sink[k].append(figures[k])
    echo, tat, rejected = ({k: median(v) for k, v in s.items()} for s in samples)
    return echo, tat, rejected


def simulator_markdown(config: BenchConfig) -> str:
    sim = run_json([str(SIM_BUILD / "bench_sim"), str(config.episodes)])
    echo, tat, rejected = tcp_section(config)
    one = tat["one_at_a_time_per_s"]
    rows = [
        "## Simulator (issue: TAT simulator in C)",
        "",
        f"Command: `make bench` (runs `sim/build/bench_sim {config.episodes}` and "
        f"`sim/build/bench_tcp PORT {config.tcp_requests}` against `sim/build/tat-server` and "
        f"`sim/build/echo_server`, {config.repeats} alternating runs each, medians).",
        "",
        "### In-process, one core, Δt = 1 s (median of per-episode rates)",
        "",
        "| policy | steps/s | target |",
        "|---|---:|---|",
        f"| idle | {sim['idle']['median_steps_per_s']:,.0f} | |",
        f"| uniformly random valid | {sim['random']['median_steps_per_s']:,.0f} | ≥ 50,000 |",
        "",
        "### Save and restore (median ns per copy of the world)",
        "",
        "| infected | save | restore | target | bytes per world |",
        "|---:|---:|---:|---|---:|",
        f"| 50 | {sim['copy_50']['save_ns']:,.0f} | {sim['copy_50']['restore_ns']:,.0f} | restore ≤ 5,000 | "
        f"{sim['copy_50']['world_bytes']:,} |",
        f"| 500 | {sim['copy_500']['save_ns']:,.0f} | {sim['copy_500']['restore_ns']:,.0f} | | "
        f"{sim['copy_500']['world_bytes']:,} |",
        "",
        f"A fresh world holds {sim['world_bytes_initial']:,} bytes (struct, event heap and infected slots).",
        "",
        "### Over loopback TCP (requests/s; inputs: reset then 19 idles, repeated)",
        "",
        "| server | one at a time | pipelined 8 | pipelined 64 |",
        "|---|---:|---:|---:|",
        f"| minimal C echo (1 byte in, 182 out) | {echo['one_at_a_time_per_s']:,.0f} | "
        f"{echo['pipelined_8_per_s']:,.0f} | {echo['pipelined_64_per_s']:,.0f} |",
        f"| tat-server | {one:,.0f} | {tat['pipelined_8_per_s']:,.0f} | {tat['pipelined_64_per_s']:,.0f} |",
        f"| tat-server, every input rejected (no simulation) | {rejected['one_at_a_time_per_s']:,.0f} | "
        f"{rejected['pipelined_8_per_s']:,.0f} | {rejected['pipelined_64_per_s']:,.0f} |",
        "",
        f"- tat-server one at a time / echo one at a time: **{one / echo['one_at_a_time_per_s']:.0%}** (target ≥ 80%)",
        f"- tat-server pipelined 64 / one at a time: **{tat['pipelined_64_per_s'] / one:.1f}×** (target ≥ 5×)",
        f"- the server's own overhead (rejected inputs) one at a time / echo: "
        f"**{rejected['one_at_a_time_per_s'] / echo['one_at_a_time_per_s']:.0%}**",
        f"- loopback round trip measured by the echo server: "
        f"{1e6 / echo['one_at_a_time_per_s']:.1f} µs; one early-game step in-process: "
        f"{1e6 / tat['pipelined_64_per_s']:.1f} µs at most (pipelined 64 is bound by the simulation)",
        "",
        "### Survival baselines (seconds the main building stands, "
        f"{config.episodes} episodes each)",
        "",
        "| policy | mean | p10 | p90 |",
        "|---|---:|---:|---:|",
    ]
    for name, label in (("idle", "idle"), ("random", "uniformly random valid")):
        s = sim[name]
        rows.append(f"| {label} | {s['survival_mean_s']:.2f} | {s['survival_p10_s']:.2f} | {s['survival_p90_s']:.2f} |")
    rows.append("")
    return "\n".join(rows)


SEARCH_TITLE = ("## Self-play search (issue: policy/value network and expecti-max MCTS, batched across many games "
                "per actor)")


def search_markdown(config: BenchConfig) -> str:
    """One actor process on one core: `python -m tat.actor.bench` in a subprocess (it pins
    itself and its server to CPU 0 and sets TensorFlow's threads before TF starts)."""
    cmd = [sys.executable, "-m", "tat.actor.bench", "--seconds", str(config.search_seconds),
           "--episode-games", str(config.episode_games)]
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2"}
    proc = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True, timeout=1200, env=env)
    r = json.loads(proc.stdout)
    cfg = r["config"]
    rows = [
        SEARCH_TITLE, "",
        f"Command: `make bench` (runs `python -m tat.actor.bench --seconds {config.search_seconds:g} "
        f"--episode-games {config.episode_games}`; `tat bench --only search` reruns this "
        "section alone). One actor process and the tat-server it starts are pinned to one core "
        f"(CPU {cfg['core']}), TensorFlow runs one intra- and one inter-op thread: everything below "
        f"costs one core. EXPI with M = {cfg['nodes_per_move']}, untrained networks (Keras seed "
        f"{cfg['seed']}), from the start of real episodes (the early, idle-like game; dt = 1 s). "
        "Every game is its own connection to the one server. The sweep and the variants measure "
        f"the same work: the first {cfg['moves']} moves of every game (a fresh tree of M "
        "simulations, then one reusing its subtree); the runs are deterministic, so up to 3 "
        "identical ones are timed and the median kept. The compiled graphs are traced and run "
        "before any timing.", "",
        *_sweep_table(r["sweep"]),
        *_network_table(r["network"]),
        *_ablation_table(r["ablation"]),
        *_episode_lines(r["episodes"], r["thesis_episode_s"], cfg["nodes_per_move"]),
        *_bound_lines(r),
    ]
    return "\n".join(rows)


def _us(value: float, total: float) -> str:
    return f"{value:,.0f} ({value / total:.0%})"


def _sweep_table(sweep: list[dict]) -> list[str]:
    rows = ["### Simulations per second of one actor process, one core", "",
            "µs per simulation, and their share: the network call, the server calls (writes, "
            "reads and the server's own work, which runs on the same core), stacking the leaves "
            "into one batch, and the search's Python (selection, expansion, backup).", "",
            "| network | params | K games | sims/s | µs/sim | network | server calls | batch encode "
            "| search Python | calls/sim | µs/call |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s in sweep:
        t = s["us_per_sim"]
        rows.append(f"| {s['network']} | {s['params']:,} | {s['games']} | **{s['sims_per_s']:,.0f}** | {t:,.0f} "
                    f"| {_us(s['network_us'], t)} | {_us(s['env_us'], t)} | {_us(s['encode_us'], t)} "
                    f"| {_us(s['tree_us'], t)} | {s['calls_per_sim']:.1f} | {s['us_per_call']:.1f} |")
    best = next(s for s in sweep if s["network"].startswith("ResNet") and s["games"] == 64)
    verdict = "met" if best["sims_per_s"] >= 2000 else "NOT met"
    rows += ["", f"- Target (ResNet-20, one core): ≥ 2,000 simulations/s at K = 64 — "
             f"**{best['sims_per_s']:,.0f}/s, {verdict}**.", ""]
    return rows


def _network_table(network: list[dict]) -> list[str]:
    rows = ["### The bare compiled network (one thread, fixed batch buckets, no retracing)", "",
            "| network | batch | ms per call | µs per row |", "|---|---:|---:|---:|"]
    rows += [f"| {n['network']} | {n['batch']} | {n['ms_per_call']:.2f} | {n['us_per_row']:,.0f} |" for n in network]
    return rows + [""]


def _ablation_table(ablation: list[dict]) -> list[str]:
    k = ablation[0]["games"]
    rows = [f"### What the server path costs (K = {k}, tiny network so that the rest shows)", "",
            "| variant | sims/s | µs/sim | server calls µs/sim | µs per call | search Python µs/sim |",
            "|---|---:|---:|---:|---:|---:|"]
    rows += [f"| {a['variant']} | {a['sims_per_s']:,.0f} | {a['us_per_sim']:,.0f} | {a['env_us']:,.0f} | "
             f"{a['us_per_call']:.1f} | {a['tree_us']:,.0f} |" for a in ablation]
    return rows + ["", "SCHED_BATCH (`tat.actor.link.serve_in_batches`): a normal server sharing the core "
                   "preempts the actor on every write that wakes it; a batch server runs when the actor "
                   "blocks on its first read and serves the whole stage at once.", ""]


def _episode_lines(e: dict, thesis_s: float, m: int) -> list[str]:
    k = e["games"]
    first = e["first_move_s"]
    return [
        f"### Whole episodes: K = {k} games, ResNet-20, M = {m}, cut at {e['cut_s']:g} s", "",
        f"- first move of all {k} games (fresh trees, {m} simulations each): **{first:.1f} s** "
        f"(target ≤ {k * m / 2000:.0f} s, i.e. 2,000 simulations/s)",
        f"- {k} episodes of {e['moves_mean']:.1f} moves on average (at most {e['moves_max']}; the main "
        f"building stood {e['return_mean']:.1f} s on average), {e['sims_per_move']:.0f} new simulations "
        f"per move thanks to tree reuse, {e['sims_per_s']:,.0f} simulations/s over the run",
        f"- {e['wall_s']:.0f} s of one core for the {k} episodes: **{e['core_s_per_episode']:.1f} core-seconds "
        f"per game's episode** (target ≤ 10 s), {e['s_per_move_all_games']:.1f} s per move of all {k} games",
        f"- the thesis: 8 min 53 s ({thesis_s} s) per EXPI episode, **{e['thesis_ratio']:.0f}× as long**",
        f"- time shares over the run: network {e['network_share']:.0%}, server calls {e['env_share']:.0%}, "
        f"batch encode {e['encode_share']:.0%}, search Python {e['tree_share']:.0%}", ""]


RESNET20_FLOP = 16.6e6
"""Multiply-adds x 2 of ResNet-20 on one 13x13x8 input (convolutions: 2.5 M + 2.5 M + 3.3 M MACs
for the 13x13, 7x7 and 4x4 stages)."""


def _bound_lines(r: dict) -> list[str]:
    bare = {n["batch"]: n for n in r["network"] if n["network"].startswith("ResNet")}
    net = bare[64]
    best = next(s for s in r["sweep"] if s["network"].startswith("ResNet") and s["games"] == 64)
    rest = best["us_per_sim"] - best["network_us"]
    levels = best["calls_per_sim"]
    return ["### What bounds it", "",
            f"- The network. Bare, ResNet-20 costs {net['us_per_row']:.0f} µs per state at batch 64 on one "
            f"core ({bare[128]['us_per_row']:.0f} at batch 128): {RESNET20_FLOP / 1e6:.1f} MFLOP per input, "
            f"{RESNET20_FLOP / net['us_per_row'] / 1e3:.0f} GFLOP/s, so one core cannot pass "
            f"~{1e6 / net['us_per_row']:,.0f} simulations/s even with free Python. At K = 64 it is "
            f"{best['network_us']:.0f} of {best['us_per_sim']:.0f} µs per simulation "
            f"({best['network_us'] / best['us_per_sim']:.0%}).",
            f"- The rest, {rest:.0f} µs per simulation at K = 64, scales with the depth of the descent: "
            f"{levels:.1f} server calls per simulation (opening steps mostly have one outcome, so the "
            f"tree is deep) at {best['us_per_call']:.1f} µs each - write, read, and the server's own step on "
            f"the same core - and {best['tree_us'] / levels:.0f} µs of search Python per level (selection, "
            "bookkeeping; expansion and backup once per simulation).", ""]


def loop_markdown(config: BenchConfig) -> str:
    """The distributed system's rates (`tat.bench.loop`: processes over the bus, ~7 min)."""
    return section()


def capacity_markdown(config: BenchConfig) -> str:
    """Router, replay and learner under N synthetic actors (`tat.bench.capacity`, ~10 min)."""
    return capacity_section(CapacityConfig(actors=config.capacity_actors, window_s=config.capacity_window_s))


SECTIONS = {"simulator": ("## Simulator", simulator_markdown), "search": (SEARCH_TITLE, search_markdown),
            "loop": ("## The distributed training loop", loop_markdown),
            "capacity": (CAPACITY_TITLE, capacity_markdown)}


def replace_sections(old: str, new: dict[str, str]) -> str:
    """The body of an existing benchmarks.md with the sections in `new` (keyed by their
    first line) replaced, or appended if missing; the others are kept as they were."""
    parts: list[str] = []
    current: list[str] = []
    for line in old.splitlines(keepends=True):
        if line.startswith("## ") and current:
            parts.append("".join(current))
            current = []
        current.append(line)
    parts.append("".join(current))
    new = dict(new)
    out = []
    for part in (p for p in parts if p.startswith("## ")):
        match = next((t for t in new if part.startswith(t)), None)
        out.append(new.pop(match) if match else part)
    out += new.values()
    return "\n".join(part.strip("\n") + "\n" for part in out)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat bench` (what `make bench` runs)."""
    parser = subparsers.add_parser("bench", help="run the benchmarks and write docs/benchmarks.md",
                                   description=__doc__.split("\n\n")[0])
    add_bench_args(parser)
    parser.set_defaults(func=run)


def add_bench_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=BenchConfig.episodes, metavar="N",
                        help="simulator section: whole episodes per policy for the in-process rates and the "
                             "survival baselines (default %(default)s)")
    parser.add_argument("--output", type=Path, default=BenchConfig.output, metavar="FILE",
                        help="the Markdown file the sections are written into (default docs/benchmarks.md)")
    parser.add_argument("--only", choices=sorted(SECTIONS), action="append",
                        help="run only this section (repeatable); the file's other sections are kept")
    parser.add_argument("--search-seconds", type=float, default=BenchConfig.search_seconds, metavar="SECONDS",
                        help="search section: each configuration of the sweep is measured 3 times or for this "
                             "many seconds, whichever ends first (default %(default)s)")
    parser.add_argument("--episode-games", type=int, default=BenchConfig.episode_games, metavar="K",
                        help="search section: games played at once in its whole-episode run, the longest part "
                             "(default %(default)s)")
    parser.add_argument("--capacity-actors", type=actor_counts, default=BenchConfig.capacity_actors, metavar="N,N,...",
                        help="capacity section: synthetic actors of each step of the ramp (default "
                             f"{','.join(map(str, BenchConfig.capacity_actors))}; it stops early at a bound)")
    parser.add_argument("--capacity-window", type=float, default=BenchConfig.capacity_window_s, metavar="SECONDS",
                        help=f"capacity section: seconds of each step's measured window (default "
                             f"{BenchConfig.capacity_window_s:g}, after a warm-up)")


def actor_counts(text: str) -> tuple[int, ...]:
    """argparse type of --capacity-actors: positive integers separated by commas."""
    try:
        counts = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        counts = ()
    if not counts or min(counts) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list of positive integers such as 16,64,256")
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tat bench", description=__doc__)
    add_bench_args(parser)
    return run(parser.parse_args(argv))


def run(args: argparse.Namespace) -> int:
    config = BenchConfig(episodes=args.episodes, output=args.output, search_seconds=args.search_seconds,
                         episode_games=args.episode_games, capacity_actors=args.capacity_actors,
                         capacity_window_s=args.capacity_window)
    for binary in ("bench_sim", "bench_tcp", "echo_server", "tat-server"):
        if not (SIM_BUILD / binary).exists():
            print(f"missing sim/build/{binary}: run `make -C sim` first", file=sys.stderr)
            return 2
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    chosen = args.only or list(SECTIONS)
    new = {}
    for name in chosen:
        title, section = SECTIONS[name]
        print(f"benchmarking: {name} …", file=sys.stderr)
        text = section(config)
        head, _, body = text.partition("\n")
        new[title] = f"{head}\n\nMeasured on {started}.\n{body}"
    old = config.output.read_text() if args.only and config.output.exists() else ""
    header = (
        "# Benchmarks\n\n"
        f"Written by `make bench`; each section gives the date it was measured "
        f"(`tat bench --only SECTION` reruns one).\n\n"
        f"Machine: {machine_description()}. Every figure of a section comes from one run.\n\n"
    )
    config.output.write_text(header + replace_sections(old, new))
    print(f"wrote {config.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
