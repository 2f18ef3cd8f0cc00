"""`tat compare`: the thesis's comparison (Table 8.1, Figure 8.3) on one budget, repeatable.

Each agent (and seed) is one *leg*: a whole `tat run` system (`tat.run.start_services`)
trained for the same wall-clock budget, one leg after the other or, with --side-by-side,
all at once with the actors split between them. An ablation compares *variants* instead: the
same agent with other `tat run` settings (`--variant m16="--nodes 16"`), each variant of each
agent its own legs. Every leg shares one router (the legs' keys are
tat/<agent>[-<variant>]-s<seed>/…), with one ACL for all their runs and a password per role
and actor (`CompareConfig.write_access`), so the dashboard of the running leg's learner draws
every leg's evaluations on one chart; the finished legs' results are written into the next leg's
dashboard history (`tat.dashboard.evals.history_line`) for the same reason.

When a leg's budget is spent its actors and learner stop (the learner checkpoints), the
evaluator is given --drain seconds to evaluate the newest version, and the rest stops. The
comparison's directory holds compare.json (its settings), one run directory per leg (with
leg.json: the wall-clock seconds spent and whether it is done), and at the end results.json
(every number), results.md (the table) and compare.png (the plot). An interrupted
comparison continues where it stopped: done legs are kept, a leg cut short resumes from its
checkpoint and store for the rest of its budget.

After the legs, each search agent's best version (the one its evaluator kept) is also played
as the agent plays it, network plus search at the leg's settings, on the same episodes' seeds
as the network alone (`tat eval --with-search`, `tat.evaluator.searched`): the table shows
what the search adds. Each leg's answer is kept in its searched.json.

Its settings are `tat.compare_config`'s, kept in compare.json; a leg's processes are
`tat.compare_legs`'s, the results `tat.compare_results`'s; its command line is `tat.compare_cli`.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tat.actor.config import ActorConfig
from tat.bus.lifecycle import write_atomically
from tat.bus.options import argv
from tat.compare_config import CompareConfig
from tat.compare_legs import LegRun, seed_history, stamp, status
from tat.compare_results import REBEST_FILE, SEARCHED_FILE, Leg
from tat.evaluator.main import SEARCH_OPTIONS
from tat.run import dashboard_url, start_router
from tat.run_config import service_config
from tat.supervise import GiveUp, Keeper, Supervisor

STATUS_EVERY_S = 10.0
POLL_S = 1.0


def run_comparison(config: CompareConfig, stop: threading.Event) -> int:
    """Run every leg not done yet; 0 when all are, 1 if stopped or a leg gave up."""
    legs = config.legs
    todo = [leg for leg in legs if not leg.progress().get("done")]
    with Supervisor(config.directory / "logs") as routers:
        if todo:
            # One router for every leg, with one ACL for all their runs (`CompareConfig.write_access`);
            # each leg's weights are signed by its own learner.
            start_router(routers, config.shared, shared=config.write_access())
        router_keeper = Keeper(routers)
        waves = [todo] if config.side_by_side else [[leg] for leg in todo]
        for wave in waves:
            for leg in wave:
                seed_history(leg, [other for other in legs if other.progress().get("done")])
            runs = [LegRun(config, leg, config.shared.dashboard if i == 0 else None) for i, leg in enumerate(wave)]
            if config.shared.dashboard and runs:
                print(f"dashboard: {dashboard_url(config.shared.dashboard)} (once {runs[0].leg.name}'s learner "
                      "is up)", flush=True)
            try:
                for r in runs:
                    r.start()
                next_status = time.monotonic() + STATUS_EVERY_S
                while not all(r.finished for r in runs):
                    if stop.wait(POLL_S):
                        print(f"{stamp()}stopping every process (the learners checkpoint) …", flush=True)
                        return 1
                    for event in router_keeper.check():
                        print(f"{stamp()}{event}", file=sys.stderr, flush=True)
                    for r in runs:
                        r.poll()
                    if time.monotonic() >= next_status:
                        next_status += STATUS_EVERY_S
                        done = sum(1 for leg in legs if leg.progress().get("done"))
                        print(status(runs, done, len(legs)), flush=True)
            except GiveUp as exc:
                print(f"{stamp()}stopping: {exc}", file=sys.stderr, flush=True)
                return 1
            finally:
                for r in runs:
                    if not r.finished:
                        r.stop()
    for leg in legs:
        if not (rebest(config, leg, stop) and search_best(config, leg, stop)):
            print(f"{stamp()}stopped while {leg.name}'s best version was played again", flush=True)
            return 1
    return 0


REBEST_SEED = 1_000_000
"""The fresh seeds of a leg's best version are REBEST_SEED + its seed: neither the evaluator's
(which chose it) nor those of the same-seeds play (the leg's seed)."""


def rebest(config: CompareConfig, leg: Leg, stop: threading.Event) -> bool:
    """Play `leg`'s best version alone on fresh seeds, once (its rebest.json); False if `stop` came first."""
    path = leg.directory / REBEST_FILE
    episodes = config.rebest_episodes
    if episodes == 0 or path.exists():
        return True
    run = config.leg_config(leg, None)
    command = [sys.executable, "-m", "tat.cli", "eval", "--store", str(leg.directory / "eval"), "--weights", "best",
               "--episodes", str(episodes), "--max-time", str(run.max_time), "--seed", str(REBEST_SEED + leg.seed),
               "--json"]
    return play_best(leg, stop, command, path, f"its best version alone, {episodes} episodes on fresh seeds",
                     lambda r: f"version {r['version']} alone on fresh seeds: {r['network']['mean']:.1f} s",
                     {"seed": REBEST_SEED + leg.seed})


def search_best(config: CompareConfig, leg: Leg, stop: threading.Event) -> bool:
    """Play `leg`'s best version with and without its search on the same seeds, once (its
    searched.json); False if `stop` came first."""
    path = leg.directory / SEARCHED_FILE
    episodes = config.searched_episodes
    if leg.agent == "dqn" or episodes == 0 or path.exists():
        return True
    run = config.leg_config(leg, None)
    command = [sys.executable, "-m", "tat.cli", "eval", "--store", str(leg.directory / "eval"), "--weights", "best",
               "--episodes", str(episodes), "--max-time", str(run.max_time), "--seed", str(leg.seed), "--json",
               "--with-search", *argv(service_config(run, ActorConfig), SEARCH_OPTIONS)]
    return play_best(leg, stop, command, path,
                     f"its best version, {episodes} episodes with its search (M = {run.nodes}) and without, on "
                     "the same seeds",
                     lambda r: f"version {r['version']}: {r['network']['mean']:.1f} s alone, "
                               f"{r['searched']['mean']:.1f} s with its search")


def play_best(leg: Leg, stop: threading.Event, command: list[str], path: Path, doing: str,
              done: Callable[[dict[str, Any]], str], noted: dict[str, Any] | None = None) -> bool:
    """Run `tat eval --weights best ... --json` for `leg`, its answer kept in `path`; False if
    `stop` came first. A leg without a kept version, or whose play fails, is said and left out
    of that column (the failure is recorded too, so that a resume does not retry it for ever)."""
    print(f"{stamp()}{leg.name}: {doing} …", flush=True)
    began = time.monotonic()
    log = leg.directory / "logs" / f"{path.stem}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as err:
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=err, text=True)
        said = began
        while proc.poll() is None:
            if stop.wait(POLL_S):
                proc.send_signal(signal.SIGINT)  # its servers are stopped on the way out
                try:
                    proc.wait(30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(10)
                return False
            if time.monotonic() - said >= STATUS_EVERY_S * 6:
                said = time.monotonic()
                print(f"{stamp()}{leg.name}: still playing its best version ({said - began:.0f} s)", flush=True)
        out = proc.stdout.read() if proc.stdout else ""
    try:
        result = json.loads(out.strip().splitlines()[-1])
    except (IndexError, ValueError):
        result = None
    if proc.returncode != 0 or not isinstance(result, dict):
        tail = log.read_text().strip().splitlines()[-1:] or ["(no output)"]
        print(f"{stamp()}{leg.name}: its best version not played (exit {proc.returncode}): {tail[0]}",
              file=sys.stderr, flush=True)
        write_atomically(path, json.dumps({"failed": f"exit {proc.returncode}: {tail[0]}"}) + "\n")
        return True
    write_atomically(path, json.dumps({**result, **(noted or {})}, indent=1) + "\n")
    print(f"{stamp()}{leg.name}: {done(result)} ({time.monotonic() - began:.0f} s)", flush=True)
    return True
