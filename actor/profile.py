"""The actor at its defaults, one simulation at a time: `python -m tat.actor.profile`.

One actor process and the tat-server it starts pinned to one core, TensorFlow on one thread, the
actor's defaults (`ActorConfig()`: EXPIRE, K = 16 games, M = 64, the Gumbel root, rollouts at
weight 0.5) and ResNet-20 ("default") with random weights of a trained network's scale
(`tat.net.engine_bench.random_network`), from the start of real episodes:

* profile  - where one simulation's time goes over the first `moves` moves of the K games, by
             manual timers: the network call, stacking the leaves' inputs, the server calls of the
             descents, the rollouts (their calls written and read apart) and the search's Python;
             the Python then split by cProfile over a second run of the same work;
* engines  - the same work through each inference engine (`tat.net.lite.ENGINES`) and, with
             `--before REV`, through the search's Gumbel root and EXPIRE index of git revision REV
             too (`search_code`), the runs alternated A B A B so that the ratios are robust to
             noise: simulations per core-second (the actor's CPU time plus its server's) and per
             wall second; the bare network per batch; the outputs of both engines on the leaves
             of a real search; the time a new weights version takes to reach each engine;
* episodes - K whole episodes per variant, alternated: episodes and positions per core-second.

Prints one JSON document; `--markdown` prints the docs/benchmarks.md subsection made of it.
"""
from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from functools import partial

import numpy as np

from tat.actor.bench import Actor, SearchBenchConfig, pin_one_core
from tat.actor.config import ActorConfig
from tat.actor.leaf import Evaluator
from tat.actor.profile_markdown import markdown
from tat.actor.search_revision import search_code
from tat.actor.selfplay import run_pipelined
from tat.actor.simulator import CONTROL_MASK, ROLLOUT, Call, Outcome, PipelinedEnvironment


@dataclass(frozen=True)
class ProfileConfig:
    core: int = 1
    """The one CPU the actor and its server run on."""
    moves: int = 8
    """Moves per game of the profile and engine runs: the first (a fresh tree), then tree reuse."""
    repeats: int = 3
    """Runs per engine, alternated with the other engine's."""
    episode_repeats: int = 2
    """Whole-episode runs per engine, alternated."""
    engines: tuple[str, ...] = ("tf", "tflite")
    """The inference engines compared (`tat.net.lite.ENGINES`), the first one the reference."""
    before: str | None = None
    """A git revision: also run the search's Gumbel root and EXPIRE index as they were there
    (`search_code`), each engine with either, so that before and after run side by side."""
    network: str = "default"
    seed: int = 1


# === The actor at its defaults ====================================================


def default_search():
    """The search of an actor at its defaults."""
    return ActorConfig(actor_id="profile").search_config()


def cpu_seconds(pid: int | None = None) -> float:
    """CPU seconds (user + system) used so far by process `pid` (None: this one, all threads)."""
    if pid is None:
        return time.process_time()
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class SplitExecutor:
    """`run_pipelined`, with a stage's rollouts written and read as one batch and its other
    calls as another, each timed: what the rollouts cost apart from the descents' steps."""

    def __init__(self) -> None:
        self.seconds = {"rollout": 0.0, "descent": 0.0}
        self.calls = {"rollout": 0, "descent": 0}

    def __call__(self, calls: Sequence[tuple[PipelinedEnvironment, Call]]) -> list[Outcome]:
        outcomes: list[Outcome | None] = [None] * len(calls)
        for kind in ("rollout", "descent"):
            chosen = [i for i, (_, call) in enumerate(calls) if _is_rollout(call) == (kind == "rollout")]
            if chosen:
                began = time.perf_counter()
                for i, outcome in zip(chosen, run_pipelined([calls[i] for i in chosen])):
                    outcomes[i] = outcome
                self.seconds[kind] += time.perf_counter() - began
                self.calls[kind] += len(chosen)
        return outcomes  # type: ignore[return-value]  # every index filled above


def _is_rollout(call: Call) -> bool:
    return len(call) == 1 and call[0] & CONTROL_MASK == ROLLOUT


class Recording:
    """An evaluator that answers through the one it `wrap`s and keeps every answer, and the
    inputs of the first `inputs` calls; `replay()` answers the same calls again from the kept answers."""

    def __init__(self, inputs: int = 0) -> None:
        self.evaluator: Evaluator | None = None
        self.inputs = inputs
        self.answers: list[tuple[np.ndarray, np.ndarray]] = []
        self.batches: list[tuple[np.ndarray, np.ndarray]] = []

    def wrap(self, evaluator: Evaluator) -> Recording:
        self.evaluator = evaluator
        return self

    def evaluate(self, features: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        assert self.evaluator is not None, "wrap() an evaluator first"
        answer = self.evaluator.evaluate(features, valid)
        self.answers.append(answer)
        if len(self.batches) < self.inputs:
            self.batches.append((features.copy(), valid.copy()))
        return answer

    def replay(self) -> Evaluator:
        answers = iter(self.answers)

        class Replay:
            def evaluate(self, features: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                return next(answers)

        return Replay()


def play_moves(inference, cfg: ProfileConfig, *, tree: str | None = None, executor=None,
               evaluator: Callable[[Evaluator], Evaluator] | None = None, profiler: cProfile.Profile | None = None,
               whole: bool = False) -> dict:
    """K fresh games at the defaults through `inference`, with the search code of revision
    `tree` (`search_code`): their first `cfg.moves` moves (or, `whole`, their whole episodes).
    `evaluator` wraps (or replaces) the network's evaluator. The rates, and `BatchStats`' counters."""
    k = ActorConfig.games
    with search_code(tree), Actor(inference, k, SearchBenchConfig(seed=cfg.seed), search=default_search()) as actor:
        driver = actor.driver
        if executor is not None:
            driver.executor = executor
        if evaluator is not None:
            driver.evaluator = evaluator(driver.evaluator)
        driver.start(k)
        server = actor.server.pid
        wall, cpu, served = time.perf_counter(), cpu_seconds(), cpu_seconds(server)
        trajectories = []
        if profiler is not None:
            profiler.enable()
        while driver.running and (whole or not all(g is None or g.moves > cfg.moves for g in driver.games)):
            trajectories += driver.round()
        if profiler is not None:
            profiler.disable()
        wall = time.perf_counter() - wall
        actor_cpu, server_cpu = cpu_seconds() - cpu, cpu_seconds(server) - served
        stats, sims = driver.stats, driver.simulations
        moves = sum(len(t.actions) for t in trajectories) if whole else driver.moves
    core = actor_cpu + server_cpu
    return {"simulations": sims, "moves": moves, "episodes": len(trajectories), "wall_s": wall,
            "actor_cpu_s": actor_cpu, "server_cpu_s": server_cpu, "core_s": core,
            "sims_per_core_s": sims / core, "sims_per_s": sims / wall,
            "positions_per_core_s": moves / core, "episodes_per_core_s": len(trajectories) / core,
            "moves_per_episode": moves / max(len(trajectories), 1),
            "round_s": stats.round_s, "env_s": stats.env_s, "encode_s": stats.encode_s,
            "network_s": stats.network_s, "tree_s": stats.tree_s, "rounds": stats.rounds,
            "leaves": stats.leaves, "env_calls": stats.env_calls}


# === (a) The profile ====================================================================

PYTHON_PARTS = (
    ("Gumbel root: selection per simulation", (("gumbel.py", "select"),)),
    ("per move: the Gumbel sample, the policy target, the move's choice and value",
     (("mcts.py", "_begin_gumbel"), ("game.py", "_begin_move"))),
    ("UCT selection below the root", (("tree.py", "uct_action"),)),
    ("EXPIRE redundancy index (re-filing, R updates, pruning)",
     (("redundancy.py", "after_simulation"), ("redundancy.py", "move"), ("redundancy.py", "prune"))),
    ("expansion (new decision nodes, priors)", (("tree.py", "__init__"), ("tree.py", "set_prior"))),
    ("backup", (("tree.py", "backup"),)),
)
"""The search's Python by cProfile's cumulative time of disjoint entry points (file, function)."""


def profile(inference, cfg: ProfileConfig, tree: str | None = None) -> dict:
    """Manual timers over one run, then cProfile over the same work with the network's answers
    replayed (the same search without the engine: TensorFlow Lite's interpreter upsets
    cProfile's accounting of the frames it runs under)."""
    split = SplitExecutor()
    recording = Recording()
    timed = play_moves(inference, cfg, tree=tree, executor=split, evaluator=recording.wrap)
    sims = timed["simulations"]
    us = lambda s: 1e6 * s / sims  # noqa: E731 - µs per simulation
    rows = [("network call", us(timed["network_s"])), ("stacking the leaves' inputs", us(timed["encode_s"])),
            ("server calls: descents (restore/save + steps)", us(split.seconds["descent"])),
            ("server calls: rollouts", us(split.seconds["rollout"])),
            ("search Python (selection, expansion, backup, EXPIRE, bookkeeping)", us(timed["tree_s"])),
            ("outside the rounds", us(timed["wall_s"] - timed["round_s"]))]
    profiler = cProfile.Profile()
    profiled = play_moves(inference, cfg, tree=tree, profiler=profiler, evaluator=lambda _: recording.replay())
    python = _python_parts(pstats.Stats(profiler), us(timed["tree_s"]))
    return {"timers": [{"part": p, "us_per_sim": v, "share": v / us(timed["wall_s"])} for p, v in rows],
            "us_per_sim": us(timed["wall_s"]), "server_cpu_us_per_sim": us(timed["server_cpu_s"]),
            "calls": split.calls, "calls_per_sim": timed["env_calls"] / sims,
            "leaves_per_round": timed["leaves"] / max(timed["rounds"], 1), "run": timed,
            "python": python, "profiled_simulations": profiled["simulations"]}


def _python_parts(stats: pstats.Stats, tree_us: float) -> list[dict]:
    """The search's Python split by cProfile, as shares of its profiled time scaled to the
    manual timers' µs per simulation (the profiler slows Python more than C)."""
    cumulative: dict[tuple[str, str], float] = {}
    for (filename, _, name), (_, _, _, ct, _) in stats.stats.items():  # type: ignore[attr-defined]
        key = (os.path.basename(filename), name)
        cumulative[key] = cumulative.get(key, 0.0) + ct
    total = cumulative.get(("selfplay.py", "round"), 0.0) - sum(
        cumulative.get(k, 0.0) for k in (("selfplay.py", "run_pipelined"), ("leaf.py", "stack_requests"),
                                         ("profile.py", "evaluate")))
    parts = [(label, sum(cumulative.get(key, 0.0) for key in keys)) for label, keys in PYTHON_PARTS]
    parts.append(("the rest: the state machines (need/feed/descend), games, stats", total - sum(s for _, s in parts)))
    return [{"part": label, "share": s / total, "us_per_sim": tree_us * s / total} for label, s in parts]


# === (b) Variants side by side ============================================================


def alternate(variants: dict[str, Callable[[], dict]], repeats: int) -> dict[str, list[dict]]:
    """Every variant `repeats` times, in the order A B A B ... (the first of all discarded
    beforehand as a warm-up of the process's caches)."""
    next(iter(variants.values()))()
    runs: dict[str, list[dict]] = {name: [] for name in variants}
    for _ in range(repeats):
        for name, run in variants.items():
            runs[name].append(run())
            print(f"  {name}: {runs[name][-1]['sims_per_core_s']:,.0f} sims per core-second", file=sys.stderr)
    return runs


def medians(runs: dict[str, list[dict]], keys: Sequence[str]) -> dict[str, dict[str, float]]:
    return {name: {k: float(np.median([r[k] for r in rs])) for k in keys} for name, rs in runs.items()}


# === Driver ================================================================================


def machine() -> str:
    """The CPU's model name and the number of cores, as /proc/cpuinfo says."""
    try:
        with open("/proc/cpuinfo") as f:
            models = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
    except OSError:
        return "unknown"
    return f"{models[0] if models else 'unknown CPU'}, {len(models)} cores"


def variants(cfg: ProfileConfig) -> dict[str, tuple[str, str | None]]:
    """The variants measured side by side: name -> (engine, search code revision)."""
    if cfg.before is None:
        return {engine: (engine, None) for engine in cfg.engines}
    first, *others = cfg.engines
    return {"before": (first, cfg.before), **{f"{e}, search before": (e, cfg.before) for e in others},
            f"{first}, search now": (first, None), **{f"after ({e})": (e, None) for e in others}}


def run(cfg: ProfileConfig) -> dict:
    from tat.net.engine_bench import bare_network, differences, random_network, weights_update
    from tat.net.lite import LiteInference, make_inference
    from tat.net.network import preset

    pin_one_core(cfg.core)
    config = preset(cfg.network)
    model = random_network(config, cfg.seed)
    inferences = {}
    for engine in cfg.engines:
        began = time.perf_counter()
        inferences[engine] = make_inference(model, config, engine)
        inferences[engine].warm_up(ActorConfig.games)
        print(f"{engine}: ready in {time.perf_counter() - began:.1f} s", file=sys.stderr)
    chosen = variants(cfg)
    first, last = next(iter(chosen)), list(chosen)[-1]
    profiles = {}
    for name in dict.fromkeys((first, last)):
        print(f"profile of {name} …", file=sys.stderr)
        engine, tree = chosen[name]
        profiles[name] = profile(inferences[engine], cfg, tree)
    leaves = Recording(inputs=8)
    play_moves(inferences[cfg.engines[0]], replace(cfg, moves=1), evaluator=leaves.wrap)
    print("moves …", file=sys.stderr)
    runs = alternate({name: partial(play_moves, inferences[e], cfg, tree=t) for name, (e, t) in chosen.items()},
                     cfg.repeats)
    print("whole episodes …", file=sys.stderr)
    episodes = alternate({name: partial(play_moves, inferences[e], cfg, tree=t, whole=True)
                          for name, (e, t) in chosen.items()}, cfg.episode_repeats)
    result = {"config": asdict(cfg), "search": asdict(default_search()), "games": ActorConfig.games,
              "measured": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": machine(),
              "variants": chosen, "profiles": profiles,
              "moves": {"runs": runs, "medians": medians(runs, RATE_KEYS)},
              "episodes": {"runs": episodes, "medians": medians(episodes, RATE_KEYS + EPISODE_KEYS)},
              "network": bare_network(inferences, config),
              "differences": differences(inferences, config, leaves.batches)}
    lite = inferences.get("tflite")
    if isinstance(lite, LiteInference):
        result["weights_update"] = weights_update(model, config, lite)
    return result


RATE_KEYS = ("sims_per_core_s", "sims_per_s", "core_s", "wall_s", "simulations", "network_s", "tree_s", "env_s")
EPISODE_KEYS = ("episodes_per_core_s", "positions_per_core_s", "moves_per_episode", "episodes", "moves")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tat.actor.profile", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--core", type=int, default=ProfileConfig.core)
    parser.add_argument("--moves", type=int, default=ProfileConfig.moves)
    parser.add_argument("--repeats", type=int, default=ProfileConfig.repeats)
    parser.add_argument("--episode-repeats", type=int, default=ProfileConfig.episode_repeats)
    parser.add_argument("--engines", default=",".join(ProfileConfig.engines))
    parser.add_argument("--before", default=None, metavar="REVISION",
                        help="also run the search code (Gumbel root, EXPIRE index) of this git revision")
    parser.add_argument("--markdown", action="store_true", help="print the docs/benchmarks.md subsection")
    parser.add_argument("--from-json", default=None, metavar="FILE", help="render FILE instead of measuring")
    args = parser.parse_args(argv)
    if args.from_json:
        with open(args.from_json) as f:
            result = json.load(f)
    else:
        cfg = ProfileConfig(core=args.core, moves=args.moves, repeats=args.repeats,
                            episode_repeats=args.episode_repeats, engines=tuple(args.engines.split(",")),
                            before=args.before)
        result = run(cfg)
    if args.markdown:
        print(markdown(result))
    else:
        json.dump(result, sys.stdout, indent=1)
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
