"""docs/benchmarks.md's section on the actor at its defaults, from `tat.actor.profile`'s JSON."""
from __future__ import annotations

TITLE = "## The actor at its defaults (issue 28, part 5): profile, a second inference engine, the search's hot path"

TARGET = 1.5
"""Issue 28: simulations per core-second at the defaults, after / before."""


def markdown(r: dict) -> str:
    """The section (a title, then tables), for the JSON `tat.actor.profile.run` returned."""
    cfg, s = r["config"], r["search"]
    names = list(r["variants"])
    first, last = names[0], names[-1]
    command = (f"python -m tat.actor.profile --core {cfg['core']} --moves {cfg['moves']} --repeats {cfg['repeats']} "
               f"--episode-repeats {cfg['episode_repeats']}"
               + (f" --before {cfg['before'][:12]}" if cfg["before"] else ""))
    lines = [
        TITLE, "",
        f"Measured on {r.get('measured', 'an unrecorded date')}, {r.get('machine', 'an unrecorded machine')}.", "",
        f"Command: `taskset -c {cfg['core']} nice -n 5 {command}`. The actor's defaults (`ActorConfig()`): "
        f"{'EXPIRE' if s['redundancy'] else 'EXPI'}, K = {r['games']} games, M = {s['nodes_per_move']}, "
        f"the {s['root_selection']} root, rollouts at weight {s['rollout_weight']:g}; ResNet-20 with random "
        "weights of a trained network's scale (`tat.net.engine_bench.random_network`: normalised batch norms, "
        "random heads), "
        "from the start of real episodes. One process and its tat-server on one core; a core-second is "
        "the actor's CPU time plus its server's. The variants run the same seeds, alternated "
        f"({cfg['repeats']} runs each of the first {cfg['moves']} moves of every game, "
        f"{cfg['episode_repeats']} of whole episodes), medians below.", "",
        *_profile_table(r["profiles"], first, last, r["variants"]),
        *_python_table(r["profiles"], first, last),
        *_side_by_side(r, first),
        *_network_lines(r),
    ]
    return "\n".join(lines)


def _label(name: str, variants: dict) -> str:
    engine, tree = variants[name]
    return f"{name} ({engine}, search of {tree[:7] if tree else 'now'})" if name in ("before",) else name


def _profile_table(profiles: dict, first: str, last: str, variants: dict) -> list[str]:
    before, after = profiles[first], profiles.get(last, profiles[first])
    rows = ["### Where one simulation's time goes (manual timers over the first moves)", "",
            f"| part | {_label(first, variants)} µs/sim | share | {last} µs/sim | share |",
            "|---|---:|---:|---:|---:|"]
    for b, a in zip(before["timers"], after["timers"]):
        rows.append(f"| {b['part']} | {b['us_per_sim']:,.0f} | {b['share']:.0%} | {a['us_per_sim']:,.0f} "
                    f"| {a['share']:.0%} |")
    rows += [f"| **one simulation** | **{before['us_per_sim']:,.0f}** | | **{after['us_per_sim']:,.0f}** | |", "",
             f"{before['calls_per_sim']:.1f} server calls per simulation ({before['calls']['rollout']:,} rollouts, "
             f"{before['calls']['descent']:,} descent calls), {before['leaves_per_round']:.1f} leaves per network "
             f"call; the server's own CPU is {before['server_cpu_us_per_sim']:.0f} µs per simulation (inside the "
             "server-call rows: it runs while the actor waits). The rollouts are timed apart by writing and "
             "reading a stage's rollouts as one batch and its other calls as another.", ""]
    return rows


def _python_table(profiles: dict, first: str, last: str) -> list[str]:
    before, after = profiles[first], profiles.get(last, profiles[first])
    rows = ["### The search's Python, split by cProfile (shares of its profiled time, scaled to the timers)", "",
            f"| part | {first} µs/sim | share | {last} µs/sim | share |", "|---|---:|---:|---:|---:|"]
    for b, a in zip(before["python"], after["python"]):
        rows.append(f"| {b['part']} | {b['us_per_sim']:,.0f} | {b['share']:.0%} | {a['us_per_sim']:,.0f} "
                    f"| {a['share']:.0%} |")
    return rows + [""]


def _side_by_side(r: dict, first: str) -> list[str]:
    moves, episodes = r["moves"]["medians"], r["episodes"]["medians"]
    base, base_e = moves[first]["sims_per_core_s"], episodes[first]
    rows = ["### Side by side", "",
            "| variant | engine | search code | sims per core-second (first moves) | × | whole episodes: "
            "sims per core-second | episodes per core-second | positions per core-second | × |",
            "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for name, (engine, tree) in r["variants"].items():
        m, e = moves[name], episodes[name]
        rows.append(f"| {name} | {engine} | {tree[:7] if tree else 'now'} | {m['sims_per_core_s']:,.0f} "
                    f"| {m['sims_per_core_s'] / base:.2f} | {e['sims_per_core_s']:,.0f} "
                    f"| {e['episodes_per_core_s']:.3f} | {e['positions_per_core_s']:.1f} "
                    f"| {e['positions_per_core_s'] / base_e['positions_per_core_s']:.2f} |")
    last = list(r["variants"])[-1]
    ratio = moves[last]["sims_per_core_s"] / base
    verdict = "met" if ratio >= TARGET else "NOT met"
    e = episodes[last]
    pairs = sorted(a["sims_per_core_s"] / b["sims_per_core_s"]
                   for a, b in zip(r["moves"]["runs"][last], r["moves"]["runs"][first]))
    claim = (f"Target: ≥ {TARGET:g}× simulations per core-second at the defaults — **{ratio:.2f}×, {verdict}**"
             if r["config"]["before"] else f"{last} over {first}: **{ratio:.2f}×** simulations per core-second")
    rows += ["", f"- {claim} "
             f"on the medians of the first moves (round by round, {last} over {first} of the same round: "
             f"{pairs[0]:.2f}× to {pairs[-1]:.2f}×, median {pairs[len(pairs) // 2]:.2f}×); "
             f"whole episodes {e['sims_per_core_s'] / base_e['sims_per_core_s']:.2f}× ("
             f"{base_e['episodes_per_core_s']:.3f} → {e['episodes_per_core_s']:.3f} episodes, "
             f"{base_e['positions_per_core_s']:.1f} → {e['positions_per_core_s']:.1f} positions per core-second; "
             f"{e['moves_per_episode']:.1f} moves per episode, {e['episodes']:.0f} episodes a run).",
             "- Runs (sims per core-second, in order): " + "; ".join(
                 f"{name} " + ", ".join(f"{x['sims_per_core_s']:,.0f}" for x in runs)
                 for name, runs in r["moves"]["runs"].items()), ""]
    return rows


def _network_lines(r: dict) -> list[str]:
    engines = [k for k in r["network"][0] if k != "batch"]
    rows = ["### The bare network (µs per state, engines alternated call by call)", "",
            "| batch | " + " | ".join(engines) + " | × |", "|---:|" + "---:|" * (len(engines) + 1)]
    for n in r["network"]:
        rows.append(f"| {n['batch']} | " + " | ".join(f"{n[e]:,.0f}" for e in engines)
                    + f" | {n[engines[0]] / n[engines[-1]]:.2f} |")
    d = r["differences"]
    rows += ["", f"- Outputs: over {d['rows']} states (the leaves of a real search, then random inputs at batches "
             f"{', '.join(map(str, d['batch_sizes']))}), TensorFlow Lite's probabilities are within "
             f"{d['policy']:.1e} of TensorFlow's and its values within {d['value']:.1e} in the network's units "
             f"(seconds / value_scale; {d['value_s']:.1e} s, where TensorFlow's own answers for one state differ "
             "by ~1e-5 s between batch sizes) - `tat.net.lite.TOLERANCE` is 1e-5."]
    w = r.get("weights_update")
    if w:
        rows.append(f"- A new weights version: `set_weights` {1e3 * w['set_weights_s']:.0f} ms (all TensorFlow "
                    f"needs), then TensorFlow Lite's refresh {1e3 * w['tflite_refresh_s']:.0f} ms (median of "
                    f"{w['versions']}, at most {1e3 * w['tflite_refresh_max_s']:.0f}: fold the batch norms, write "
                    "the flatbuffer, rebuild the interpreters, check against TensorFlow's graph), against "
                    f"{w['tflite_layout_s']:.1f} s for the one conversion at start.")
    return rows + [""]
