"""`make bench`: run the benchmarks and write their figures to docs/benchmarks.md.

Each section runs real binaries on this machine and reports medians and ratios
measured in this one run, with the machine and the command that produced them."""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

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
    output: Path = REPO / "docs" / "benchmarks.md"


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return f"{cpu}, {os.cpu_count()} cores, {mem_gib:.0f} GiB, {platform.system()} {platform.release()}"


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tat.bench", description=__doc__)
    parser.add_argument("--episodes", type=int, default=BenchConfig.episodes)
    parser.add_argument("--output", type=Path, default=BenchConfig.output)
    args = parser.parse_args(argv)
    config = BenchConfig(episodes=args.episodes, output=args.output)
    for binary in ("bench_sim", "bench_tcp", "echo_server", "tat-server"):
        if not (SIM_BUILD / binary).exists():
            print(f"missing sim/build/{binary}: run `make -C sim` first", file=sys.stderr)
            return 2
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    print("benchmarking the simulator …", file=sys.stderr)
    sections = [simulator_markdown(config)]
    header = (
        "# Benchmarks\n\n"
        f"Written by `make bench` on {started}.\n\n"
        f"Machine: {machine_description()}. Every figure below comes from this one run.\n\n"
    )
    config.output.write_text(header + "\n".join(sections))
    print(f"wrote {config.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
