"""The catalogue of metric names (tat.dashboard.metric_names) against the code that publishes
them, Prometheus's naming conventions and the README's table.

What is published is found two ways: by calling the metrics-building functions that are
cheap to call (an actor's `ActorStats.values`, the replay's `Stats.snapshot`, every service's
`process_values`), and by reading the source with `ast` for the rest (the learner's and the
evaluator's need TensorFlow and a bus). The source read is that of every module that makes
Metrics (a `Metrics(...)` call: a new publisher is found by itself) and of the modules whose
values those pass on (`FEEDERS`); in it a published name is a string key of a dict literal or
of an item assignment (`values["actor/weights_refused"] = ...`), so that the names a module
merely reads (`.get("actor/weights_version")`), the bus's key expressions (`replay/sample`)
and TensorBoard-only tags (tat.learner.summary's) are not taken for published ones. An
f-string key's placeholders become "x" (`actor/agent/x`).
"""
from __future__ import annotations

import ast
import os
import re
from pathlib import Path

from support.packages import package_folders
from tat.actor.service import ActorStats
from tat.bus.lifecycle import process_values
from tat.dashboard.metric_names import CATALOGUE, MIB, lookup, markdown_table
from tat.replay.stats import Stats

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = tuple(folder for folder in package_folders() if folder != "dashboard")
"""The folders whose modules may make Metrics (the dashboard only reads them)."""
FEEDERS = ("learner/training.py",)
"""Modules that build part of a maker's values without making Metrics, and whose builders are
not called here: the learner's losses (`LossTotals.means` of the trainers' dicts). The other
such builders, process_values and Stats.snapshot, are called instead."""
NAMESPACED = re.compile(r"(actor|selfplay|learner|losses|replay|process|eval|router)/[A-Za-z0-9_/]+")
PROMETHEUS_NAME = re.compile(r"tat_[a-z0-9_]+")
NOT_BASE_UNITS = re.compile(r"_(s|ms|us|mb|kb|gb|mib|percent|fraction|per_s)(_total)?$")


def rendered(node: ast.expr | None) -> str | None:
    """A string or f-string node's text, each placeholder as "x"; None for anything else."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr):
        return "".join(v.value if isinstance(v, ast.Constant) else "x" for v in node.values)
    return None


def makes_metrics(tree: ast.AST) -> bool:
    return any(isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "Metrics"
               for node in ast.walk(tree))


def publishing_modules() -> dict[Path, ast.AST]:
    """Path -> syntax tree of every module that makes Metrics, and of the FEEDERS."""
    trees = {path: ast.parse(path.read_text(), filename=str(path))
             for folder in FOLDERS for path in sorted((ROOT / folder).glob("*.py"))}
    return {path: tree for path, tree in trees.items() if makes_metrics(tree) or path in {ROOT / f for f in FEEDERS}}


def source_keys(tree: ast.AST) -> set[str]:
    """Every string key of a dict literal or an item assignment in `tree`."""
    keys: set[str] = set()
    for node in ast.walk(tree):
        candidates: list[ast.expr | None] = []
        if isinstance(node, ast.Dict):
            candidates = list(node.keys)
        elif isinstance(node, ast.Assign):
            candidates = [t.slice for t in node.targets if isinstance(t, ast.Subscript)]
        keys |= {text for text in map(rendered, candidates) if text is not None}
    return keys


def replay_names() -> set[str]:
    """The replay's names through its real `Stats.snapshot`: the counters its code counts
    (`stats.count("stored")`), a rejection, and the gauges `_publish_metrics` hands it."""
    counted, gauges = set(), set()
    for path in sorted((ROOT / "replay").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "count"
                    and ast.unparse(node.func.value).endswith("stats") and node.args):
                counted.add(rendered(node.args[0]))
            elif (isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict)
                  and any(isinstance(t, ast.Name) and t.id == "gauges" for t in node.targets)):
                gauges |= {rendered(k) for k in node.value.keys}
    assert {"stored", "duplicates", "queries/x"} <= counted and {"episodes", "store_bytes"} <= gauges  # the scan sees
    stats = Stats()
    for name in counted - {None}:
        stats.count(str(name))
    stats.reject("x")
    return set(stats.snapshot({str(g): 0.0 for g in gauges - {None}}))


def published(tmp: Path) -> set[str]:
    """Every metric name the code publishes, patterned ones with "x" for their last part."""
    modules = publishing_modules()
    assert {"actor/service.py", "learner/service.py", "replay/service.py", "evaluator/service.py"} <= {
        path.relative_to(ROOT).as_posix() for path in modules}  # the scan sees the services
    names = {k for tree in modules.values() for k in source_keys(tree) if NAMESPACED.fullmatch(k)}
    names |= set(ActorStats().values("x", games=2, spooled=0))
    names |= set(process_values(children=(os.getpid(),), data=(tmp,)))
    return names | replay_names()


def test_every_published_name_is_catalogued_and_every_catalogued_one_published(tmp_path: Path) -> None:
    names = published(tmp_path)
    assert {"learner/busy_fraction", "losses/q", "eval/mean_return", "actor/weights_refused"} <= names  # the scan sees
    assert sorted(n for n in names if lookup(n) is None) == [], "add them to tat.dashboard.metric_names.CATALOGUE"
    found = {lookup(n)[0].name for n in names}  # type: ignore[index]
    assert [c.name for c in CATALOGUE if c.name not in found] == [], "published no more: out of the catalogue"


def test_the_catalogue_follows_prometheus_naming() -> None:
    shown = [c for c in CATALOGUE if c.prometheus is not None]
    assert len({c.name for c in CATALOGUE}) == len(CATALOGUE)
    assert len({c.prometheus for c in shown}) == len(shown)
    for c in shown:
        assert c.prometheus and PROMETHEUS_NAME.fullmatch(c.prometheus), c.name
        assert c.prometheus.endswith("_total") == (c.kind == "counter"), c.name  # and a gauge never does
        assert not NOT_BASE_UNITS.search(c.prometheus), f"{c.prometheus}: not in base units"
        assert c.help[0].isupper() or c.help[0].isdigit(), c.name
        assert c.help.endswith(".") and "tat metric" not in c.help, c.name
        assert c.label is None or c.label not in ("run", "component", "id"), c.name
    for name in ("process/rss_mb", "process/disk_mb"):  # bus/lifecycle.py divides bytes by 2**20
        entry = lookup(name)
        assert entry is not None and entry[0].scale == MIB and entry[0].prometheus.endswith("_bytes")  # type: ignore[union-attr]
    assert lookup("replay/rejected/oversized") == (lookup("replay/rejected/x")[0], "oversized")  # type: ignore[index]
    assert lookup("replay/rejected/a/b") is None and lookup("replay/rejected/") is None


def test_the_readme_lists_the_catalogue() -> None:
    readme = (ROOT / "dashboard" / "README.md").read_text()
    assert markdown_table() in readme, "python -m tat.dashboard.metric_names prints the table dashboard/README.md needs"
