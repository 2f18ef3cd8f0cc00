"""`tat compare` (issue "The thesis's comparison, repeatable").

The numbers: durations, settings and their refusal on resume, the pooled confidence interval,
one table row from known evaluations, the plot, and the dashboard history that the next leg
reads. Then the real thing, tiny: `tat compare` as a process on loopback with two agents one
after the other (its dashboard draws both legs; every file written and consistent with the
legs' stores; run again, it only rewrites the results), and two legs side by side, stopped
by Ctrl-C half-way and resumed to the end of their budget.
"""
from __future__ import annotations

import json
import math
import platform
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tat.bus.access import access_control
from tat.bus.stats import t975
from tat.compare import REBEST_SEED
from tat.compare_config import (
    SETTINGS_FILE,
    CompareConfig,
    check_resume,
    parse_duration,
    parse_variant,
    saved_config,
)
from tat.compare_legs import seed_history
from tat.compare_results import (
    LEG_FILE,
    RESULTS_JSON,
    RESULTS_PLOT,
    RESULTS_TABLE,
    Leg,
    LegResult,
    agent_row,
    eval_records,
    format_rows,
    pooled,
    report_text,
)
from tat.dashboard.evals import EvalBoard
from tat.evaluator.curve import SelfPlay, plot_seeds
from tat.evaluator.results import EvalRecord, ResultStore
from tat.learner.checkpoint import published_version
from tat.machine import code_provenance
from tat.run_config import RunConfig, RunSettingsError
from tat.supervise import free_port

TINY = ["--network", "tiny", "--games", "2", "--nodes", "8", "--max-time", "30", "--eval-episodes", "4",
        "--publish-every", "5", "--drain", "60", "--rebest-episodes", "6"]


def record(run: str, version: int, mean: float, minutes: float, std: float = 2.0, episodes: int = 50) -> EvalRecord:
    return EvalRecord(run, version, mean, std, mean - 3, mean + 3, episodes, 100, minutes * 60.0, 5.0, 0.0)


# --- the numbers ------------------------------------------------------------------------

def test_durations_take_units_and_refuse_the_rest() -> None:
    assert parse_duration("90s") == 90.0
    assert parse_duration("30m") == 1800.0
    assert parse_duration("2h") == 7200.0
    assert parse_duration("1h30m") == 5400.0
    assert parse_duration("1.5m") == 90.0
    for bad in ("", "30", "m", "30x", "-5m", "5m3h"):
        with pytest.raises(ValueError, match="not a duration"):
            parse_duration(bad)


def test_settings_are_checked_in_one_line_each() -> None:
    with pytest.raises(RunSettingsError) as exc:
        CompareConfig(budget_s=0, agents=("dqn", "alphazero", "dqn"), seeds=0, drain_s=-1)
    text = str(exc.value)
    for part in ("--budget must be positive", "--agents takes", "names an agent twice", "--seeds must be",
                 "--drain must be"):
        assert part in text


def test_legs_are_seed_by_seed_and_side_by_side_splits_the_actors(tmp_path: Path) -> None:
    c = CompareConfig(budget_s=60, agents=("dqn", "expire"), seeds=2, directory=tmp_path,
                      shared=RunConfig(actors=4, dashboard=None))
    assert [leg.name for leg in c.legs] == ["dqn-s1", "expire-s1", "dqn-s2", "expire-s2"]
    leg = c.legs[3]
    run = c.leg_config(leg, dashboard=None)
    assert (run.agent, run.run, run.directory, run.seed, run.actors) == ("expire", "expire-s2", tmp_path / "expire-s2",
                                                                         2, 4)
    side = CompareConfig(budget_s=60, agents=("dqn", "expire"), seeds=2, directory=tmp_path, side_by_side=True,
                         shared=RunConfig(actors=4, dashboard=None))
    assert side.leg_config(leg, dashboard=None).actors == 1


def test_every_leg_logs_in_on_the_shared_router_with_one_acl_for_their_runs(tmp_path: Path) -> None:
    """Secure like `tat run`: one ACL for every leg's run, a password per role and actor id,
    each leg's access folder a link to it, the passwords kept by a resume; --no-secure none."""
    c = CompareConfig(budget_s=60, agents=("dqn", "expire"), seeds=2, directory=tmp_path, side_by_side=True,
                      shared=RunConfig(actors=4, dashboard=None))
    files = c.write_access()
    assert files is not None and files.directory == tmp_path / "access"
    acl = json.loads(files.acl.read_text())
    assert acl == access_control([leg.name for leg in c.legs], ["actor-0"])
    keys = {k for rule in acl["rules"] for k in rule["key_exprs"]}
    assert {k.split("/")[1] for k in keys} == {"dqn-s1", "expire-s1", "dqn-s2", "expire-s2"}
    for leg in c.legs:
        run = c.leg_config(leg, None)
        assert run.secure and run.access.directory.is_symlink()
        assert run.access.secret("learner").read_text() == files.secret("learner").read_text()
        assert run.credentials("actor-0") == ["--credentials", str(run.access.secret("actor-0"))]
    before = files.users.read_text()
    assert c.write_access() is not None and files.users.read_text() == before
    plain = CompareConfig(budget_s=60, agents=("dqn",), seeds=1, directory=tmp_path / "plain",
                          shared=RunConfig(actors=2, dashboard=None, secure=False))
    assert plain.write_access() is None and not (tmp_path / "plain" / "access").exists()


def test_variants_are_run_settings_with_a_name(tmp_path: Path) -> None:
    assert parse_variant("m16=--nodes 16 --rollout-weight 0") == ("m16", (("nodes", 16), ("rollout_weight", 0.0)))
    assert parse_variant("base=") == ("base", ())
    for bad, says in (("m16", "is not NAME=FLAGS"), ("m16=--nodes sixteen", "invalid int"),
                      ("m16=--agent dqn", "not a setting a variant may change"), ("m16=--port 1", "not a setting"),
                      ("a2=--actors 2", "not a setting")):
        with pytest.raises(ValueError, match=says):
            parse_variant(bad)
    c = CompareConfig(budget_s=60, agents=("expire",), directory=tmp_path, shared=RunConfig(dashboard=None),
                      variants=(parse_variant("m16=--nodes 16"), parse_variant("base=")))
    assert [(leg.name, leg.label) for leg in c.legs] == [("expire-m16-s1", "expire m16"),
                                                         ("expire-base-s1", "expire base")]
    assert [c.leg_config(leg, None).nodes for leg in c.legs] == [16, RunConfig().nodes]
    assert c.to_dict()["variants"] == {"m16": {"nodes": 16}, "base": {}}
    with pytest.raises(RunSettingsError) as exc:
        CompareConfig(budget_s=60, agents=("expire",), shared=RunConfig(dashboard=None),
                      variants=(("M 16", ()), ("a", (("nodes", 0),)), ("a", ())))
    assert "must match" in str(exc.value) and "one variant twice" in str(exc.value)
    assert "--variant a (expire): --nodes must be at least 1" in str(exc.value)
    graph = parse_variant("graph=--graph-search")  # EXPI's: a variant is checked with each agent of the comparison
    assert CompareConfig(budget_s=60, agents=("expi",), shared=RunConfig(dashboard=None), variants=(graph,)).legs
    with pytest.raises(RunSettingsError, match=r"--variant graph \(expire\): --graph-search is EXPI's"):
        CompareConfig(budget_s=60, agents=("expi", "expire"), shared=RunConfig(dashboard=None), variants=(graph,))


def test_a_directory_with_another_comparison_is_refused(tmp_path: Path) -> None:
    c = CompareConfig(budget_s=60, agents=("dqn",), directory=tmp_path, shared=RunConfig(dashboard=None))
    assert check_resume(c) is False
    (tmp_path / SETTINGS_FILE).write_text(json.dumps(c.to_dict()))
    assert check_resume(c) is True
    other = CompareConfig(budget_s=120, agents=("dqn",), directory=tmp_path, shared=RunConfig(nodes=16, dashboard=None))
    with pytest.raises(RunSettingsError) as exc:
        check_resume(other)
    assert "budget_s: it has 60" in str(exc.value) and f"nodes: it has {RunConfig().nodes}" in str(exc.value)
    with_variants = CompareConfig(budget_s=60, agents=("dqn",), directory=tmp_path, shared=RunConfig(dashboard=None),
                                  variants=(parse_variant("m16=--nodes 16"),))
    with pytest.raises(RunSettingsError, match="variants: it has None"):
        check_resume(with_variants)  # a key only the new command has
    (tmp_path / SETTINGS_FILE).write_text(json.dumps(with_variants.to_dict()))
    with pytest.raises(RunSettingsError, match="variants: it has"):
        check_resume(c)  # and one only the saved comparison has
    older = c.to_dict()
    del older["shared"]["value_mix"]  # a comparison started before --value-mix existed
    (tmp_path / SETTINGS_FILE).write_text(json.dumps(older))
    assert check_resume(c) is True
    del older["shared"]["root_selection"]  # and before --root-selection: its search was UCT's
    (tmp_path / SETTINGS_FILE).write_text(json.dumps(older))
    with pytest.raises(RunSettingsError, match="root_selection: it has 'uct', this command asks for 'gumbel'"):
        check_resume(c)
    uct = CompareConfig(budget_s=60, agents=("dqn",), directory=tmp_path,
                        shared=RunConfig(root_selection="uct", dashboard=None))
    assert check_resume(uct) is True


def test_a_saved_comparison_reads_back_as_it_was_asked(tmp_path: Path) -> None:
    c = CompareConfig(budget_s=90, agents=("expi", "expire"), seeds=2, side_by_side=True, directory=tmp_path,
                      shared=RunConfig(nodes=64, games=4, dashboard=None),
                      variants=(parse_variant("u=--root-selection uct"), parse_variant("base=")))
    (tmp_path / SETTINGS_FILE).write_text(json.dumps(c.to_dict()))
    back = saved_config(tmp_path)
    assert back.to_dict() == c.to_dict() and [leg.name for leg in back.legs] == [leg.name for leg in c.legs]
    older = c.to_dict()
    del older["shared"]["root_selection"]  # one started before --root-selection existed searched with UCT
    (tmp_path / SETTINGS_FILE).write_text(json.dumps(older))
    assert saved_config(tmp_path).shared.root_selection == "uct"
    with pytest.raises(RunSettingsError, match="no comparison"):
        saved_config(tmp_path / "elsewhere")


def test_pooled_interval_of_seeds() -> None:
    mean, half = pooled([(30.0, 5.0, 50)])
    assert mean == 30.0 and half == pytest.approx(1.96 * 5.0 / math.sqrt(50))
    mean, half = pooled([(30.0, 5.0, 50), (34.0, 5.0, 50)])
    assert mean == 32.0 and half == pytest.approx(1.96 * 5.0 / math.sqrt(50) / math.sqrt(2))


def test_a_row_from_known_evaluations() -> None:
    games = {v: SelfPlay(v, n, m, 2.0) for v, n, m in ((0, 40, 26.0), (1, 30, 33.0), (2, 20, 39.0), (3, 10, 41.0))}
    legs = [LegResult("expire", 1, "expire-s1", "expire", 600.0, 100,
                      [record("expire-s1", 0, 26.0, 0.0), record("expire-s1", 1, 31.0, 4.0),
                       record("expire-s1", 2, 38.0, 8.0), record("expire-s1", 3, 35.0, 9.0)], games,
                      {"version": 2, "network": {"mean": 37.0, "std": 4.0, "episodes": 50},
                       "searched": {"mean": 45.0, "std": 6.0, "episodes": 50}},
                      {"version": 2, "network": {"mean": 34.0, "std": 5.0, "episodes": 200}}),
            LegResult("expire", 2, "expire-s2", "expire", 600.0, 50,
                      [record("expire-s2", 0, 25.0, 0.0), record("expire-s2", 2, 29.0, 10.0)], {},
                      rebest={"version": 2, "network": {"mean": 28.0, "std": 5.0, "episodes": 200}})]
    row = agent_row("expire", legs)
    assert row["episodes"] == 150 and row["s_per_episode"] == pytest.approx(1200.0 / 150)
    assert row["train_s_per_version"] == pytest.approx((540.0 + 600.0) / (3 + 2))
    assert row["final"] == pytest.approx((35.0 + 29.0) / 2)        # each seed's newest version
    assert row["best"] == pytest.approx((38.0 + 29.0) / 2)         # each seed's best
    assert row["best_versions"] == [2, 2]
    # second halves: versions 2-3 (from 4.5 of 9 minutes: 38 and 35 s) and version 2 (29 s at 10 of 10)
    assert row["second_half"] == pytest.approx(((38.0 + 35.0) / 2 + 29.0) / 2)
    # over the seeds, by Student's t: at 2 seeds 12.7 times their standard error, not 1.96
    assert row["second_half_ci"] == pytest.approx(t975(1) * abs(36.5 - 29.0) / math.sqrt(2) / math.sqrt(2))
    assert row["final_across"]["half_width"] == pytest.approx(t975(1) * abs(35.0 - 29.0) / math.sqrt(2) / math.sqrt(2))
    assert row["final_ci"] == pytest.approx(1.96 * 2.0 / math.sqrt(50) / math.sqrt(2))  # over the episodes
    # the best versions again on fresh seeds: the figure to quote, below the biased best (38, 29)
    assert row["rebest"] == pytest.approx(31.0) and row["rebest_episodes"] == [200, 200]
    assert row["rebest_across"]["half_width"] == pytest.approx(t975(1) * 3.0 * math.sqrt(2) / math.sqrt(2))
    one = agent_row("expire", legs[:1])
    assert one["second_half"] == 36.5 and one["second_half_ci"] is None  # one seed: no band
    assert one["final_across"] is None and one["rebest"] == 34.0
    assert row["minutes_to_30"] == [4.0, None] and row["minutes_to_37"] == [8.0, None]
    assert row["minutes_held_30"] == [4.0, None] and row["minutes_held_37"] == [None, None]  # 35 s at 9 min
    # self-play: the 60 games of versions 1-3 of the one seed that has them
    assert row["selfplay"] == pytest.approx((30 * 33.0 + 20 * 39.0 + 10 * 41.0) / 60)
    spread = math.sqrt((30 * (4 + 33.0 ** 2) + 20 * (4 + 39.0 ** 2) + 10 * (4 + 41.0 ** 2)) / 60 - row["selfplay"] ** 2)
    assert row["selfplay_ci"] == pytest.approx(1.96 * spread / math.sqrt(60))
    # the best version with and without its search on the same seeds: only seed 1 was played so
    assert row["same_seeds_network"] == 37.0 and row["same_seeds_searched"] == 45.0
    assert row["same_seeds_searched_ci"] == pytest.approx(1.96 * 6.0 / math.sqrt(50))
    table = format_rows([row])
    assert "| expire | 2 | 150 | 8.0 |" in table and "4.0 min / not reached" in table
    assert "8.0 min (not held) / not reached" in table
    assert f"32.0 ± {row['final_across']['half_width']:.1f} runs (± 0.4 ep)" in table  # both, labelled
    assert "32.8 ± 47.6 runs (29.0-36.5)" in table and "31.0 ± " in table and "200 fresh seeds" in table
    assert "37.0 ± 1.1 ep / 45.0 ± 1.7 ep" in table and "\"runs\": Student's t over the seeds" in table
    assert "| 34.0 ± 0.7 ep |" in format_rows([one])
    empty = agent_row("dqn", [LegResult("dqn", 1, "dqn-s1", "dqn", 60.0, 0, [], {})])
    assert empty["final"] is None and empty["selfplay"] is None and "| dqn | 1 | 0 | - |" in format_rows([empty])
    unknown = agent_row("expire", [LegResult("expire", 1, "expire-s1", "expire", 60.0, None, [], {})])
    assert "| expire | 1 | - | - |" in format_rows([unknown])  # no replay store kept: not 0 episodes
    fast = agent_row("dqn", [LegResult("dqn", 1, "dqn-s1", "dqn", 1800.0, 74205, [], {})])
    assert "| dqn | 1 | 74205 | 0.024 |" in format_rows([fast])  # DQN's episodes: hundredths of a second


def test_a_report_on_a_kept_comparison_names_the_code_that_ran_it(tmp_path: Path) -> None:
    """Legs from before they recorded their code: the header is the one results.json recorded when
    the comparison ended, not the reader's checkout; and nothing is written."""
    config = CompareConfig(budget_s=60.0, agents=("expire",), directory=tmp_path)
    (tmp_path / SETTINGS_FILE).write_text(json.dumps(config.to_dict()))
    leg = config.legs[0]
    leg.directory.mkdir()
    (leg.directory / LEG_FILE).write_text(json.dumps({"elapsed_s": 60.0, "done": True}))
    ran = {"commit": "7e081dd", "python": "3.11.7", "cpu": "AMD EPYC", "cores": 2}
    (tmp_path / RESULTS_JSON).write_text(json.dumps({"provenance": {**ran, "written": "2026-12-18", "ran": []}}))
    before = sorted((p.name, p.read_bytes()) for p in tmp_path.rglob("*") if p.is_file())
    text = report_text(saved_config(tmp_path))
    assert "commit 7e081dd, Python 3.11.7, AMD EPYC, 2 cores" in text.splitlines()[0]
    assert "| expire | 1 | - |" in text  # no replay store kept: the episodes are unknown, not 0
    assert sorted((p.name, p.read_bytes()) for p in tmp_path.rglob("*") if p.is_file()) == before


def test_the_plot_draws_seeds_as_a_band(tmp_path: Path) -> None:
    seeds = [[record("expi-s1", v, 25 + v, 2.0 * v) for v in range(6)],
             [record("expi-s2", v, 24 + 1.5 * v, 2.5 * v) for v in range(5)]]
    one = [[record("dqn-s1", v, 26 + 0.2 * v, 3.0 * v) for v in range(4)]]
    games = {"dqn": [{v: SelfPlay(v, 10, 27.0 + v, 2.0) for v in range(4)}]}
    path = plot_seeds({"expi": seeds, "dqn": one, "expire": []}, tmp_path / "plot.png", selfplay=games)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_finished_legs_reach_the_next_legs_dashboard(tmp_path: Path) -> None:
    done = Leg("dqn", 1, tmp_path / "dqn-s1")
    store = ResultStore(done.directory / "eval")
    for v, mean in enumerate((24.0, 27.5, 29.0)):
        store.add(record("dqn-s1", v, mean, float(v)))
    store.close()
    nxt = Leg("expire", 1, tmp_path / "expire-s1")
    seed_history(nxt, [done])
    board = EvalBoard("expire-s1", "expire", nxt.directory / "learner" / "dashboard-evals.jsonl")
    doc = board.snapshot(100)
    lines = {line["run"]: line for line in doc["lines"]}
    assert lines["dqn-s1"]["agent"] == "dqn"
    assert [p["mean_return"] for p in lines["dqn-s1"]["points"]] == [24.0, 27.5, 29.0]
    assert lines["expire-s1"]["own"] and lines["expire-s1"]["points"] == []


# --- the real thing ---------------------------------------------------------------------

def tat(*args: str) -> list[str]:
    return [sys.executable, "-m", "tat.cli", *args]


def api(port: int, path: str) -> dict | None:
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    try:
        with opener.open(f"http://127.0.0.1:{port}{path}", timeout=2) as resp:
            return json.loads(resp.read())
    except (OSError, ValueError):
        return None


def check_results(directory: Path, agents: tuple[str, ...], budget_s: float) -> dict:
    """Every file is there and each number agrees with the legs' own stores."""
    doc = json.loads((directory / RESULTS_JSON).read_text())
    assert (directory / RESULTS_PLOT).read_bytes()[:4] == b"\x89PNG"
    table = (directory / RESULTS_TABLE).read_text()
    assert [row["agent"] for row in doc["agents"]] == list(agents)
    assert doc["provenance"]["cores"] and doc["settings"]["budget_s"] == budget_s
    # the code that ran the legs, recorded by the legs (one commit and Python here), heads the table
    assert doc["provenance"]["ran"] == [code_provenance()]
    assert f"Python {platform.python_version()}" in table.splitlines()[0]
    for leg in doc["legs"]:
        run_dir = directory / leg["run"]
        assert json.loads((run_dir / LEG_FILE).read_text())["done"] is True
        assert json.loads((run_dir / LEG_FILE).read_text())["ran"] == [code_provenance()]
        assert budget_s <= leg["elapsed_s"] < budget_s + 5
        assert leg["episodes"] >= 1
        store = ResultStore(run_dir / "eval", readonly=True)
        stored = store.records(leg["run"])
        store.close()
        assert [e["version"] for e in leg["evaluations"]] == [r.version for r in stored]
        assert stored[-1].version == published_version(run_dir / "learner")  # the drain evaluated the last
        times = [r.train_time for r in stored]
        assert times == sorted(times) and times[-1] <= leg["elapsed_s"]
        assert leg["summary"]["best_return"] == max(r.mean_return for r in stored)
        if leg["agent"] != "dqn":  # the best version, with and without its search, on one seed
            same = leg["same_seeds"]
            assert same["version"] == leg["summary"]["best_version"] and same["seed"] == leg["seed"]
            assert same["network"]["episodes"] == same["searched"]["episodes"] == 4
            kept = [r for r in stored if r.version == same["version"]]
            assert kept and 0 < same["searched"]["mean"] <= 30.0 + 1e-6
        else:
            assert leg["same_seeds"] is None
        fresh = leg["rebest"]  # every leg's best version again, alone, on fresh seeds
        assert fresh["version"] == leg["summary"]["best_version"] and fresh["network"]["episodes"] == 6
        assert fresh["seed"] == REBEST_SEED + leg["seed"]
    for row in doc["agents"]:
        legs = [leg for leg in doc["legs"] if leg["label"] == row["agent"]]
        assert legs
        if row["agent"] != "dqn":
            assert row["same_seeds_searched"] == pytest.approx(
                sum(leg["same_seeds"]["searched"]["mean"] for leg in legs) / len(legs))
        finals = [leg["evaluations"][-1]["mean_return"] for leg in legs]
        assert row["final"] == pytest.approx(sum(finals) / len(finals))
        assert row["best"] >= row["final"] - 1e-9
        assert row["episodes"] == sum(leg["episodes"] for leg in legs)
        assert f"| {row['agent']} | {row['seeds']} | {row['episodes']} |" in table
    return doc


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_compare_two_agents_one_after_the_other(tmp_path: Path) -> None:
    directory, dash = tmp_path / "cmp", free_port()
    command = tat("compare", "--budget", "25s", "--agents", "dqn,expire", "--actors", "1", *TINY,
                  "--dir", str(directory), "--port", str(free_port()), "--dashboard", f"127.0.0.1:{dash}")
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    both = None
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        if both is None and (directory / "dqn-s1" / LEG_FILE).exists() and \
                json.loads((directory / "dqn-s1" / LEG_FILE).read_text())["done"]:
            doc = api(dash, "/api/eval")  # the second leg's learner, with the first leg drawn
            if doc is not None:
                lines = {line["run"]: line for line in doc["lines"]}
                if lines.get("dqn-s1", {}).get("points") and lines.get("expire-s1", {}).get("points"):
                    both = lines
        time.sleep(0.5)
    out = proc.communicate(timeout=60)[0]
    print(out)
    assert proc.returncode == 0, out
    assert both is not None, "the dashboard never drew both legs"
    assert both["dqn-s1"]["agent"] == "dqn" and both["expire-s1"]["agent"] == "expire" and both["expire-s1"]["own"]
    doc = check_results(directory, ("dqn", "expire"), 25.0)
    assert "| agent | seeds | episodes |" in out and str(directory / RESULTS_PLOT) in out

    again = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "resuming, done: dqn-s1, expire-s1" in again.stdout and "started" not in again.stdout
    redo = json.loads((directory / RESULTS_JSON).read_text())
    assert redo["legs"] == doc["legs"] and redo["agents"] == doc["agents"]

    written = {path: path.read_bytes() for path in (directory / RESULTS_JSON, directory / RESULTS_TABLE,
                                                     directory / RESULTS_PLOT)}
    shown = subprocess.run(tat("compare", "--report", "--dir", str(directory)), capture_output=True, text=True,
                           timeout=120)
    assert shown.returncode == 0 and "2 of 2 legs done" in shown.stdout, shown.stdout + shown.stderr
    assert "| dqn | 1 |" in shown.stdout and "fresh seeds" in shown.stdout
    assert {path: path.read_bytes() for path in written} == written  # a report writes nothing
    missing = subprocess.run(tat("compare", "--report", "--dir", str(tmp_path / "none")), capture_output=True,
                             text=True, timeout=60)
    assert missing.returncode == 2 and "no comparison in" in missing.stderr

    other = subprocess.run(tat("compare", "--budget", "30s", "--agents", "dqn,expire", "--dir", str(directory),
                               "--dashboard", "off"), capture_output=True, text=True, timeout=60)
    assert other.returncode == 2 and "holds another comparison" in other.stderr


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_compare_variants_side_by_side_stopped_and_resumed(tmp_path: Path) -> None:
    directory = tmp_path / "cmp"
    command = tat("compare", "--budget", "60s", "--agents", "expire", "--variant", "m4=--nodes 4 --root-selection uct",
                  "--variant", "m8=",
                  "--side-by-side", "--actors", "2", *TINY, "--dir", str(directory), "--port", str(free_port()),
                  "--dashboard", "off")
    names = ("expire-m4-s1", "expire-m8-s1")
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    legs = [directory / name / LEG_FILE for name in names]
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and proc.poll() is None:
        if all(p.exists() and json.loads(p.read_text())["elapsed_s"] >= 20 for p in legs):
            break
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 1, out
    assert "resumes" in out
    cut = [json.loads(p.read_text()) for p in legs]
    assert all(not c["done"] and 20 <= c["elapsed_s"] < 60 for c in cut), cut
    assert not (directory / RESULTS_JSON).exists()
    before = {name: max((r.version for r in eval_records(Leg("expire", 1, directory / name, name.split("-")[1]))),
                        default=-1) for name in names}

    resumed = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert all(f"{name}: resumed" in resumed.stdout for name in names), resumed.stdout
    doc = check_results(directory, ("expire m4", "expire m8"), 60.0)
    for leg in doc["legs"]:  # the learner went on from its checkpoint: versions never went back
        versions = [e["version"] for e in leg["evaluations"]]
        assert versions == sorted(set(versions)) and versions[-1] >= before[leg["run"]]
    settings = {name: json.loads((directory / name / "run.json").read_text()) for name in names}
    assert [(s["nodes"], s["actors"], s["agent"], s["root_selection"]) for s in settings.values()] == [
        (4, 1, "expire", "uct"), (8, 1, "expire", "gumbel")]  # the thesis's root and the default's
