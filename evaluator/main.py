"""`tat eval`: evaluate each new weights version greedily (§8.3), or print the stored results.

Its store is the run's, <dir>/eval (runs/<run>/eval, as `tat run` lays a run out: `--run`,
which is also the run of the bus keys tat/<run>/..., and `--dir`), unless `--store` names
one or several (`tat.bus.runfiles`)."""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import secrets
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tat.actor.config import ActorConfig
from tat.bus.errors import UserError
from tat.bus.lifecycle import AliveFile, configure_logging, import_tensorflow, stop_on_signals
from tat.bus.monitor import hms
from tat.bus.options import ExtendAfterDefault, add_options, values
from tat.bus.runfiles import add_run_args, missing_store, run_files
from tat.bus.session import DEFAULT_RUN, add_session_args, config_from_args, open_session
from tat.bus.signing import SigningError
from tat.bus.stats import ci95
from tat.evaluator.config import EvalConfig
from tat.evaluator.curve import format_runs, format_summary, selfplay_returns, summarise, summarise_runs
from tat.evaluator.curve import plot as draw
from tat.evaluator.kept import find_weights, network_of
from tat.evaluator.results import COLUMNS, FILENAME, EvalRecord, ResultStore, format_table
from tat.sim.launcher import ServerConfig, TatServer

if TYPE_CHECKING:
    from tat.net.network import Inference

OPTIONS = ("episodes", "every", "keep_every", "dt", "max_time", "seed", "heartbeat_s", "weights_key", "id")
"""The EvalConfig fields that are `tat eval`'s options (`tat.bus.options`); --store, which
--report takes several of, is its own."""
SEARCH_OPTIONS = ("agent", "nodes", "rollout_weight", "rollout_policy", "root_selection", "gumbel_q_floor",
                  "graph_search")
"""The ActorConfig fields that say, with `--weights X --with-search`, which search to add
(the actor's own options and defaults: the agent as `tat run` plays it)."""
PROGRESS_EVERY_S = 10.0
"""Seconds between the progress lines `tat eval --weights` writes to stderr while it plays."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat eval`."""

    p = subparsers.add_parser("eval", help="evaluate each weights version greedily; --report prints the results",
                              description="For each new weights version on tat/<run>/weights, play --episodes "
                                          "episodes with the network alone (argmax of P or Q over the valid "
                                          "actions, no search) on a private tat-server; publish the mean return "
                                          "on tat/<run>/eval/<version> and store it under --store.")
    p.add_argument("--report", action="store_true",
                   help="print the stored results of --run as a table with a summary and exit; with several "
                        "--store, one block per store (labelled by the store's parent folder, e.g. runs/A/eval -> A); "
                        "without --run, a store that holds one other run (a `tat compare` leg's) reports that one")
    p.add_argument("--store", type=Path, nargs="+", default=None, metavar="DIR", action=ExtendAfterDefault,
                   help="directory of the results database and the kept weights (default <dir>/eval: the run's, "
                        "as `tat run` lays it out; given, it wins over --dir); --report takes several")
    p.add_argument("--weights", default=None, metavar="best|VERSION|FILE",
                   help="evaluate one kept version of the run's store (best, or its number) or a weights file "
                        "once, print the result and exit (no bus needed)")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="--report: also draw the learning curve of every store into this PNG")
    p.add_argument("--until", type=float, default=None, metavar="MINUTES",
                   help="--report: only the versions evaluated within this many training minutes (to compare "
                        "runs on the same budget)")
    p.add_argument("--selfplay", action="store_true",
                   help="--report: add the self-play return per version (network plus search) from the run's "
                        "replay store, <store>/../replay, as `tat run` lays a run out")
    p.add_argument("--brief", action="store_true",
                   help="--report: each store's summary without its table of versions")
    p.add_argument("--json", action="store_true", help="--report: print JSON (records and summary) instead")
    p.add_argument("--csv", action="store_true", help="--report: print CSV (one row per version) instead")
    add_options(p, EvalConfig, OPTIONS)
    searched = p.add_argument_group(
        "the agent as it is played (with --weights)",
        "--with-search also plays the network plus the actor's search on the same episodes' seeds "
        "(`tat.evaluator.searched`: two fresh servers with one --seed, root noise off); the options below "
        "are the actor's, with its defaults")
    searched.add_argument("--with-search", action="store_true",
                          help="--weights: also play the same seeds with the search and print both")
    add_options(searched, ActorConfig, SEARCH_OPTIONS)
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_session_args(p)
    add_run_args(p, with_run=False)  # the bus's --run names the run's directory too, as in `tat run`
    p.set_defaults(func=run)



def store_label(store: Path) -> str:
    """runs/A/eval -> A; a store not named eval is its own label."""
    store = Path(store)
    return store.parent.name if store.name == "eval" and store.parent.name else store.name


def load_runs(stores: list[Path], run: str, until_minutes: float | None = None) -> dict[str, list[EvalRecord]]:
    """label -> records of `run` in each store; SystemExit with one line if one has none. With the
    default run name, a store holding exactly one other run (a comparison's leg store, whose run
    is named after the leg) reports that run instead, saying so on stderr."""

    runs: dict[str, list[EvalRecord]] = {}
    for store in stores:
        try:
            results = ResultStore(store, readonly=True)
        except FileNotFoundError as exc:
            raise SystemExit(f"tat eval --report: {exc}") from None
        try:
            reported, records = run, results.records(run)
            held = [] if records else results.runs()
            if len(held) == 1 and run == DEFAULT_RUN:
                reported, records = held[0], results.records(held[0])
                print(f"tat eval --report: {results.path} holds no run {run!r}; reporting its only run, "
                      f"{reported!r}", file=sys.stderr)
        finally:
            results.close()
        if not records:
            raise SystemExit(f"tat eval --report: no evaluations of run {run!r} in {results.path}"
                             + (f" (it holds {', '.join(held)}: choose with --run)" if held else ""))
        if until_minutes is not None:
            records = [r for r in records if r.train_time <= until_minutes * 60.0]
            if not records:
                raise SystemExit(f"tat eval --report: no evaluation of run {reported!r} in {results.path} within "
                                 f"{until_minutes:g} training minutes")
        label = store_label(store)
        runs[label if label not in runs else str(store)] = records
    return runs


def report(stores: list[Path], run: str, plot: Path | None = None, as_json: bool = False,
           as_csv: bool = False, selfplay: bool = False, until_minutes: float | None = None,
           brief: bool = False) -> int:
    """`tat eval --report`: each store's table and summary and, with several stores (runs of
    one setting), the figures across them; `brief`: the summaries alone."""

    runs = load_runs(stores, run, until_minutes)
    games: dict[str, dict] = {}
    if selfplay:
        for label, store in zip(runs, stores):
            try:
                games[label] = selfplay_returns(Path(store).parent / "replay")
            except FileNotFoundError as exc:
                print(f"tat eval --report --selfplay: {label}: {exc}; its self-play is left out", file=sys.stderr)
        if not games:
            raise SystemExit("tat eval --report --selfplay: no store has a replay beside it (<store>/../replay)")
    try:
        if as_json:
            doc: dict[str, Any] = {"run": run, "stores": [{"label": label, "run": rs[0].run,
                                           "summary": summarise(rs).to_dict(),
                                           "records": [dataclasses.asdict(r) for r in rs],
                                           **({"selfplay": [dataclasses.asdict(g) for g in games[label].values()]}
                                              if label in games else {})}
                                          for label, rs in runs.items()]}
            if len(runs) > 1:
                doc["across_runs"] = summarise_runs([summarise(rs) for rs in runs.values()]).to_dict()
            print(json.dumps(doc, indent=1))
        elif as_csv:
            writer = csv.writer(sys.stdout)
            writer.writerow(("store", *COLUMNS))
            for label, rs in runs.items():
                writer.writerows((label, *dataclasses.astuple(r)) for r in rs)
        else:
            for i, (label, rs) in enumerate(runs.items()):
                if len(runs) > 1 and not brief:
                    print(("\n" if i else "") + f"== {label}")
                if not brief:
                    print(format_table(rs, games.get(label)))
                    print()
                print(format_summary(label, summarise(rs)))
            if len(runs) > 1:  # the stores as runs of one setting: the figures across them
                print()
                print(format_runs("all", summarise_runs([summarise(rs) for rs in runs.values()])))
        sys.stdout.flush()
    except BrokenPipeError:  # `tat eval --report | head` closed the pipe: not an error
        sys.stdout = None  # nothing more to flush at exit
        return 0
    if plot is not None:
        names = sorted({r.run for rs in runs.values() for r in rs})
        title = f"run {names[0]!r}: " if len(names) == 1 else ""
        print(f"plot: {draw(runs, plot, title=f'{title}evaluation return per weights version', selfplay=games)}",
              file=sys.stderr)
    return 0


class ProgressLines:
    """What `tat eval --weights` has played, on stderr (with the search it takes minutes, and
    stdout holds the result alone): a line every `every` s and one as each part ends,

        network alone: 50 of 50 episodes finished, 0:00:14
        with search: 12 of 50 episodes finished, 0:01:40 (0:01:54 in all)

    Called as (part, episodes finished) by `tat.evaluator.searched`, as often as it likes."""

    def __init__(self, episodes: int, indent: str = "  ", every: float = PROGRESS_EVERY_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.episodes, self.indent, self.every, self.clock = episodes, indent, every, clock
        self.began = self._said = self._part_began = self._heard = clock()
        self._part = ""
        self._ended: set[str] = set()

    def __call__(self, part: str, finished: int) -> None:
        now = self.clock()
        if part != self._part:  # a part begins where the one before it ended (its last word)
            self._part_began = self.began if not self._part else self._heard
            self._part = part
        self._heard = now
        ended = finished >= self.episodes and part not in self._ended
        if not ended and (now - self._said < self.every or part in self._ended):
            return
        self._said = now
        if ended:
            self._ended.add(part)
        in_all = f" ({hms(now - self.began)} in all)" if self._part_began > self.began else ""
        print(f"{self.indent}{part}: {finished} of {self.episodes} episodes finished, "
              f"{hms(now - self._part_began)}{in_all}", file=sys.stderr, flush=True)


def evaluate_once(store: Path, which: str, episodes: int, dt: float | None, max_time: float | None,
                  seed: int | None, search: ActorConfig | None = None, as_json: bool = False) -> int:
    """`tat eval --weights`: one kept version (or a weights file), played greedily on a private
    server; with `search`, also with the search on the same episodes' seeds. UserError for
    weights that are missing, unreadable or of an unknown architecture."""
    if episodes < 1:
        raise UserError("--episodes must be at least 1", option="--weights", code=2)
    try:
        weights = find_weights(store, which)  # before TensorFlow: a mistake is told at once
        name, inference = network_of(weights)
    except UserError as exc:
        raise UserError(str(exc), option="--weights") from None
    heading = f"version {weights.version} ({name}, {weights.train_time / 60:.0f} training minutes)"
    if search is not None:
        return evaluate_with_search(inference, search, heading, weights.version, episodes, dt, max_time, seed, as_json)
    from tat.evaluator.searched import NETWORK_ALONE, episode_seeds, play_network

    progress = ProgressLines(episodes, indent="")  # no heading on stderr to stand under
    with TatServer(ServerConfig.for_clients(episodes, dt=dt, seed=seed, max_time=max_time)) as server:
        # with --seed, the episode seeds --with-search gives the network alone: the same worlds
        returns, moves = play_network(inference, server.address, episodes,
                                      episode_seeds(seed, episodes) if seed is not None else (),
                                      lambda finished: progress(NETWORK_ALONE, finished))
    half = ci95(float(returns.std()), len(returns))
    if as_json:
        print(json.dumps({"version": weights.version, "network": {
            "mean": float(returns.mean()), "std": float(returns.std()), "ci95": half, "episodes": len(returns),
            "moves": moves}}))
        return 0
    print(f"{heading}: mean return {returns.mean():.2f} s ± {half:.2f} (95%) over {len(returns)} network-only "
          f"episodes, {moves} moves")
    return 0


def evaluate_with_search(inference: Inference, search: ActorConfig, heading: str, version: int, episodes: int,
                         dt: float | None, max_time: float | None, seed: int | None, as_json: bool) -> int:
    """Both metrics on the same seeds (`tat.evaluator.searched.same_seeds`), printed."""
    from tat.evaluator.searched import same_seeds

    seed = secrets.randbits(63) if seed is None else seed  # one seed for both servers, said below
    if not as_json:
        print(f"{heading}: {episodes} episodes each, network alone then with {search.agent} at M = {search.nodes} "
              f"(rollout weight {search.rollout_weight:g}, {search.root_selection} root), seed {seed} ...",
              file=sys.stderr, flush=True)
    result = same_seeds(inference, search.search_config(), episodes, seed, dt, max_time, ProgressLines(episodes))
    if as_json:
        print(json.dumps({"version": version, "agent": search.agent, **result.to_dict()}))
        return 0
    for label, r in (("network alone", result.network), (f"with search, M = {result.nodes}", result.searched)):
        print(f"  {label:24} {r.mean:6.2f} s ± {r.ci95:.2f} (95%, std {r.std:.2f}) over {r.episodes} episodes, "
              f"{r.moves} moves")
    print(f"  the search adds {result.searched.mean - result.network.mean:+.2f} s on the same seeds (seed {seed})")
    return 0


def stores_of(args: argparse.Namespace) -> list[Path]:
    """The stores `tat eval` reads or writes: its --store (or TAT_STORE), else the run's <dir>/eval."""
    return [Path(store) for store in args.store] if args.store is not None else [run_files(args).eval_store]


def run(args: argparse.Namespace) -> int:
    stores = stores_of(args)
    if args.report:
        for asked in stores:  # one line saying how to name the run, before the report reads any
            if not (Path(asked) / FILENAME).is_file():
                raise UserError(missing_store(Path(asked), "no evaluation results"), option="--report")
        return report(stores, args.run, args.plot, args.json, args.csv, args.selfplay, args.until, args.brief)
    if args.weights is not None:
        if len(stores) != 1 or args.plot or args.csv:
            raise UserError("one --store, and no --plot or --csv (they are --report's)", option="--weights", code=2)
        search = None
        if args.with_search:
            try:
                search = ActorConfig(**values(args, ActorConfig, SEARCH_OPTIONS))
            except ValueError as exc:
                raise UserError(str(exc), option="--with-search", code=2) from None
            if search.agent == "dqn":
                raise UserError("the search needs --agent expi or expire (DQN has none)", option="--with-search",
                                code=2)
        return evaluate_once(stores[0], args.weights, args.episodes, args.dt, args.max_time, args.seed,
                             search, args.json)
    if args.with_search:
        raise UserError("--with-search only with --weights", code=2)
    if len(stores) != 1 or args.plot or args.json or args.csv:
        raise UserError("one --store; --plot and --csv only with --report, --json with --report or --weights", code=2)
    args.store = stores[0]

    configure_logging(args.verbose)
    stop = stop_on_signals()  # first: a stop while TensorFlow loads (seconds) still ends in order, exit 0
    import_tensorflow(args.verbose)
    try:
        config = EvalConfig(**values(args, EvalConfig, OPTIONS), store=args.store, run=args.run)
    except ValueError as exc:
        raise UserError(str(exc), code=2) from None
    if stop.is_set():
        return 0

    from tat.evaluator.service import EvalService

    store = ResultStore(config.store)
    try:
        with open_session(config_from_args(args), "eval") as session:
            try:
                service = EvalService(config, session, store)
            except SigningError as exc:  # --weights-key unreadable or no public key
                raise UserError(str(exc)) from None
            service.alive = AliveFile(args.alive_file)
            service.run(stop)
    finally:
        store.close()
    return 0
