"""`tat compare`'s results: each leg's figures read from its stores, one row per agent (or
variant), the Markdown table, results.json and compare.png.

Two kinds of interval, labelled in every cell (`tat.bus.stats`): "runs" is Student's t over
the seeds' figures, what a rerun of the setting may give; "ep" is over one evaluation's
episodes, how well one version was measured. One seed has only the second. "Best" is the
maximum of tens of noisy 50-episode means, biased upward by the choice, so each leg's best
version is also played again on fresh seeds (`rebest.json`, `tat.compare.play_best`), and
that is the figure to quote.

`write_results` is what a comparison writes when it ends; `tat compare --report` only reads
(`report_text`): the record of a kept comparison is never rewritten by a later checkout.
"""
from __future__ import annotations

import dataclasses
import json
import math
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from tat.bus.lifecycle import replace_durably, write_atomically
from tat.bus.runfiles import leg_name
from tat.bus.stats import across_runs, ci95
from tat.evaluator.curve import MARKS, SelfPlay, plot_seeds, selfplay_returns, summarise
from tat.evaluator.results import EvalRecord, ResultStore
from tat.machine import code_provenance

LEG_FILE = "leg.json"
"""A leg's wall-clock seconds spent, whether it is done, and the code that ran it."""
SEARCHED_FILE = "searched.json"
"""A leg's best version with and without its search on the same seeds."""
REBEST_FILE = "rebest.json"
"""A leg's best version played again by the network alone on fresh seeds."""
RESULTS_JSON, RESULTS_TABLE, RESULTS_PLOT = "results.json", "results.md", "compare.png"
SELFPLAY_VERSIONS = 3
"""The table's self-play return is over the games of each leg's newest versions this many."""


def format_duration(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def entry_label(agent: str, variant: str) -> str:
    """How the table and the plot name an (agent, variant)."""
    return f"{agent} {variant}" if variant else agent


@dataclass(frozen=True)
class Leg:
    agent: str
    seed: int
    directory: Path
    variant: str = ""

    @property
    def name(self) -> str:
        return leg_name(self.agent, self.variant, self.seed)

    @property
    def label(self) -> str:
        return entry_label(self.agent, self.variant)

    def progress(self) -> dict[str, Any]:
        try:
            return json.loads((self.directory / LEG_FILE).read_text())
        except (OSError, ValueError):
            return {"elapsed_s": 0.0, "done": False}

    def record(self, elapsed_s: float, done: bool) -> None:
        """Time spent and whether done, and which code ran the leg: every distinct commit,
        Python and machine that played part of it (a resume may bring other code)."""
        ran = self.progress().get("ran", [])
        here = code_provenance()
        if here not in ran:
            ran = [*ran, here]
        write_atomically(self.directory / LEG_FILE,
                         json.dumps({"elapsed_s": elapsed_s, "done": done, "ran": ran}) + "\n")


class Comparison(Protocol):
    """What the results need of a comparison (`tat.compare_config.CompareConfig`)."""

    @property
    def budget_s(self) -> float: ...

    @property
    def seeds(self) -> int: ...

    @property
    def directory(self) -> Path: ...

    @property
    def legs(self) -> list[Leg]: ...

    @property
    def labels(self) -> list[str]: ...

    def to_dict(self) -> dict[str, Any]: ...


def eval_records(leg: Leg) -> list[EvalRecord]:
    try:
        store = ResultStore(leg.directory / "eval", readonly=True)
    except FileNotFoundError:
        return []
    try:
        return store.records(leg.name)
    except sqlite3.OperationalError:  # the evaluator has not created its table yet
        return []
    finally:
        store.close()


@dataclass(frozen=True)
class LegResult:
    agent: str
    seed: int
    name: str
    label: str
    elapsed_s: float
    episodes: int | None
    """Episodes stored by its replay (None: the leg's directory keeps no replay store)."""
    records: list[EvalRecord]
    selfplay: dict[int, SelfPlay]
    searched: dict[str, Any] | None = None
    """The best version with and without its search on the same seeds (`search_best`)."""
    rebest: dict[str, Any] | None = None
    """The best version alone on fresh seeds: {"version", "network": {"mean", "std", "episodes"}}."""


def _played(path: Path) -> dict[str, Any] | None:
    """A searched.json or rebest.json, None when absent, unreadable or a recorded failure."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return None if not isinstance(doc, dict) or "failed" in doc else doc


def leg_result(leg: Leg) -> LegResult:
    try:
        games: dict[int, SelfPlay] | None = selfplay_returns(leg.directory / "replay")
    except FileNotFoundError:
        games = None
    return LegResult(leg.agent, leg.seed, leg.name, leg.label, float(leg.progress().get("elapsed_s", 0.0)),
                     None if games is None else sum(g.episodes for g in games.values()), eval_records(leg),
                     games or {}, _played(leg.directory / SEARCHED_FILE), _played(leg.directory / REBEST_FILE))


def pooled(values: list[tuple[float, float, int]]) -> tuple[float, float]:
    """(mean, 95% half-width) of the mean of several seeds' means, each (mean, std, episodes),
    over the episodes only: the seeds' evaluation episodes are independent, so their variances
    of the mean add. It says how well the versions were measured, not how far a rerun may land."""
    k = len(values)
    mean = sum(m for m, _, _ in values) / k
    var = sum(s * s / max(n, 1) for _, s, n in values) / (k * k)
    return mean, 1.96 * math.sqrt(var)


def newest_selfplay(games: dict[int, SelfPlay], versions: int = SELFPLAY_VERSIONS) -> list[SelfPlay]:
    return [games[v] for v in sorted(games)[-versions:]]


def selfplay_mean(games: list[SelfPlay]) -> tuple[float, float]:
    """(mean, 95% half-width) over every episode of `games` (per-version means, counts and
    standard deviations pooled into one sample)."""
    n = sum(g.episodes for g in games)
    mean = sum(g.mean_return * g.episodes for g in games) / n
    second = sum((g.std_return ** 2 + g.mean_return ** 2) * g.episodes for g in games) / n
    return mean, ci95(math.sqrt(max(0.0, second - mean * mean)), n)


def _figure(row: dict[str, Any], key: str, per_seed: list[tuple[float, float, int]]) -> None:
    """row[key] (the seeds' mean), row[key_ci] (over their episodes) and row[key_across]
    (over the seeds, with 2 or more) from each seed's (mean, std, episodes)."""
    if not per_seed:
        row.update({key: None, f"{key}_ci": None, f"{key}_across": None})
        return
    row[key], row[f"{key}_ci"] = pooled(per_seed)
    row[f"{key}_across"] = across_runs([m for m, _, _ in per_seed]).to_dict() if len(per_seed) > 1 else None


def agent_row(label: str, legs: list[LegResult]) -> dict[str, Any]:
    """One row of the table (Table 8.1's columns and more) over the seeds of an agent (or of
    one variant of it: `label`)."""
    evaluated = [leg for leg in legs if leg.records]
    known = [leg.episodes for leg in legs if leg.episodes is not None]
    row: dict[str, Any] = {"agent": label, "seeds": len(legs), "episodes": sum(known) if known else None,
                           "wall_s": sum(leg.elapsed_s for leg in legs)}
    row["s_per_episode"] = row["wall_s"] / row["episodes"] if row["episodes"] else None
    games = [g for leg in legs for g in newest_selfplay(leg.selfplay)]
    row["selfplay"], row["selfplay_ci"] = selfplay_mean(games) if games else (None, None)
    updates = [(leg.records[-1].train_time, leg.records[-1].version) for leg in evaluated]
    row["train_s_per_version"] = (sum(t for t, _ in updates) / sum(v for _, v in updates)
                                  if updates and sum(v for _, v in updates) > 0 else None)
    searched = [leg.searched for leg in legs if leg.searched]
    for key in ("network", "searched"):
        _figure(row, f"same_seeds_{key}", [(s[key]["mean"], s[key]["std"], s[key]["episodes"]) for s in searched])
    rebest = [leg.rebest["network"] for leg in legs if leg.rebest]
    _figure(row, "rebest", [(r["mean"], r["std"], r["episodes"]) for r in rebest])
    row["rebest_episodes"] = [r["episodes"] for r in rebest]
    if not evaluated:
        row.update(final=None, final_ci=None, final_across=None, best=None, best_ci=None, best_across=None,
                   second_half=None, second_half_ci=None, second_half_across=None, best_versions=[], versions=0,
                   **{f"minutes_to_{m:g}": [None] * len(legs) for m in MARKS},
                   **{f"minutes_held_{m:g}": [None] * len(legs) for m in MARKS})
        return row
    finals = [max(leg.records, key=lambda r: r.version) for leg in evaluated]
    bests = [max(leg.records, key=lambda r: r.mean_return) for leg in evaluated]
    _figure(row, "final", [(r.mean_return, r.std_return, r.episodes) for r in finals])
    _figure(row, "best", [(r.mean_return, r.std_return, r.episodes) for r in bests])
    row["best_versions"] = [r.version for r in bests]
    row["versions"] = sum(len(leg.records) for leg in evaluated)
    summaries = {leg.name: summarise(leg.records) for leg in evaluated}
    # each seed's level over its second half; the band is over the seeds (consecutive versions
    # are too alike to be independent samples, and one seed's versions say nothing of the next
    # run's: two runs of the same settings differ by more)
    halves = across_runs([s.second_half_return for s in summaries.values()])
    row["second_half"], row["second_half_ci"] = halves.mean, halves.half_width
    row["second_half_across"] = halves.to_dict() if halves.runs > 1 else None
    for m in MARKS:
        for key, minutes in (("to", lambda s: s.first_at), ("held", lambda s: s.held_from)):
            row[f"minutes_{key}_{m:g}"] = [minutes(summaries[leg.name])[f"{m:g}"] if leg.name in summaries else None
                                           for leg in legs]
    return row


def _seconds(value: float | None, ci: float | None = None) -> str:
    if value is None:
        return "-"
    return f"{value:.1f} ± {ci:.1f}" if ci is not None else f"{value:.1f}"


def _labelled(r: dict[str, Any], key: str) -> str:
    """'57.2 ± 3.1 runs (± 0.8 ep)' with several seeds, '57.2 ± 0.8 ep' with one."""
    if r.get(key) is None:
        return "-"
    across = r.get(f"{key}_across")
    episodes = r.get(f"{key}_ci")
    if across:
        return f"{r[key]:.1f} ± {across['half_width']:.1f} runs (± {episodes:.1f} ep)"
    return f"{r[key]:.1f} ± {episodes:.1f} ep"


def format_rows(rows: list[dict[str, Any]]) -> str:
    """The table as Markdown (readable as text too), with the legend of its intervals."""
    def duration(value: float | None) -> str:  # DQN's episodes take hundredths of a second
        return "-" if value is None else f"{value:.2g}" if value < 1 else f"{value:.1f}"

    def same_seeds(r: dict[str, Any]) -> str:
        if r.get("same_seeds_searched") is None:
            return "-"
        return f"{_labelled(r, 'same_seeds_network')} / {_labelled(r, 'same_seeds_searched')}"

    def half(r: dict[str, Any]) -> str:
        if r.get("second_half") is None:
            return "-"
        across = r.get("second_half_across")
        if not across:
            return f"{r['second_half']:.1f} (one run)"
        return (f"{r['second_half']:.1f} ± {across['half_width']:.1f} runs "
                f"({across['lowest']:.1f}-{across['highest']:.1f})")

    def minutes(first: list[float | None], held: list[float | None]) -> str:
        """Each seed's first evaluation at the mark, and from when it held to the end."""
        def one(f: float | None, h: float | None) -> str:
            if f is None:
                return "not reached"
            return f"{f:.1f} min" + (" (not held)" if h is None else "" if h == f else f" (held from {h:.1f})")
        return " / ".join(one(f, h) for f, h in zip(first, held))

    fresh = sorted({n for r in rows for n in r.get("rebest_episodes", [])})
    head = ("agent", "seeds", "episodes", "s per episode", "training s per version", "final return (s)",
            "best return (s, the highest evaluation: biased up)",
            f"best version on {'/'.join(map(str, fresh)) or 'N'} fresh seeds (s)",
            "mean of the second half's versions (s)", "best version, same seeds: network alone / with search (s)",
            f"self-play, last {SELFPLAY_VERSIONS} versions (s, 95% ep)",
            *(f"time to {m:g} s (held to the end from)" for m in MARKS))
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = (r["agent"], str(r["seeds"]), "-" if r["episodes"] is None else str(r["episodes"]),
                 duration(r["s_per_episode"]), _seconds(r["train_s_per_version"]), _labelled(r, "final"),
                 _labelled(r, "best"), _labelled(r, "rebest"), half(r), same_seeds(r),
                 _seconds(r["selfplay"], r["selfplay_ci"]),
                 *(minutes(r[f"minutes_to_{m:g}"], r[f"minutes_held_{m:g}"]) for m in MARKS))
        lines.append("| " + " | ".join(cells) + " |")
    legend = ("\n\nIntervals are 95%. \"runs\": Student's t over the seeds' figures, what another run of the "
              "setting may give; \"ep\": over the evaluation episodes only, how well those versions were "
              "measured (a rerun differs by more). The best return is the highest of many noisy evaluations; "
              "quote the best version on fresh seeds instead.")
    return "\n".join(lines) + legend


def provenance(legs: list[Leg] | None = None) -> dict[str, Any]:
    """Where the numbers come from: the code that ran the legs (`ran`: each distinct one, as
    the legs recorded it) and the code and date that wrote the results."""
    ran: list[dict[str, Any]] = []
    for leg in legs or []:
        ran += [r for r in leg.progress().get("ran", []) if r not in ran]
    return {**code_provenance(), "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "ran": ran}


def ran_by(doc: dict[str, Any]) -> str:
    """'commit X, Python Y, CPU, N cores' of the code that ran the legs, several joined by '; '
    when a resume changed it; 'code not recorded' when the legs kept no record."""
    runs = doc["provenance"]["ran"]
    if not runs:
        return "the code that ran the legs is not recorded"
    return "; ".join(f"commit {r['commit']}, Python {r['python']}, {r['cpu']}, {r['cores']} cores" for r in runs)


def results_doc(config: Comparison) -> tuple[dict[str, Any], list[LegResult], list[str]]:
    """results.json's document from the legs' stores; the legs' results; the rows' labels."""
    results = [leg_result(leg) for leg in config.legs]
    labels = config.labels
    rows = [agent_row(label, [r for r in results if r.label == label]) for label in labels]
    doc: dict[str, Any] = {
        "settings": config.to_dict(), "provenance": provenance(config.legs), "agents": rows,
        "legs": [{"agent": r.agent, "label": r.label, "seed": r.seed, "run": r.name, "elapsed_s": r.elapsed_s,
                  "episodes": r.episodes,
                  "summary": summarise(r.records).to_dict() if r.records else None,
                  "evaluations": [dataclasses.asdict(e) for e in r.records],
                  "selfplay": [dataclasses.asdict(g) for g in sorted(r.selfplay.values(), key=lambda g: g.version)],
                  "same_seeds": r.searched, "rebest": r.rebest}
                 for r in results]}
    return doc, results, labels


def table_text(config: Comparison, doc: dict[str, Any]) -> str:
    return (f"`tat compare`, {format_duration(config.budget_s)} per leg, {config.seeds} seed(s) per agent "
            f"({ran_by(doc)})\n\n{format_rows(doc['agents'])}\n")


def write_results(config: Comparison) -> dict[str, Path]:
    """results.json, results.md and compare.png from the legs' stores (at a comparison's end)."""
    doc, results, labels = results_doc(config)
    out = config.directory
    paths = {"json": out / RESULTS_JSON, "table": out / RESULTS_TABLE, "plot": out / RESULTS_PLOT}
    write_atomically(paths["json"], json.dumps(doc, indent=1) + "\n")
    write_atomically(paths["table"], table_text(config, doc))
    drawn = plot_seeds({label: [r.records for r in results if r.label == label] for label in labels},
                       paths["plot"].with_name("compare.tmp.png"),
                       title=f"tat compare: {format_duration(config.budget_s)} per leg, "
                             "network-only evaluation per version",
                       selfplay={label: [r.selfplay for r in results if r.label == label] for label in labels})
    replace_durably(drawn, paths["plot"])  # drawn under another name by matplotlib, then renamed in place
    return paths


def report_text(config: Comparison) -> str:
    """The table of the comparison as it stands, from its stores, touching nothing. Its
    provenance is the legs' own record (or, for legs that kept none, the results.json written
    when the comparison ended), never the code reading it now."""
    doc, _, _ = results_doc(config)
    if not doc["provenance"]["ran"]:
        try:
            written = json.loads((config.directory / RESULTS_JSON).read_text())["provenance"]
            doc["provenance"]["ran"] = written.get("ran") or [written]
        except (OSError, ValueError, KeyError, TypeError):
            pass
    return table_text(config, doc)

