"""The evaluator: greedy lockstep play on a real tat-server, then `tat eval` as a process that
evaluates each version published on the bus, and `tat eval --report` printing the table."""
from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh

from support.bus import endpoint, free_port, start_router, stop, tat_process, wait_until
from tat.bus.schemas import EvalResult, Metrics, Weights, decode, encode
from tat.bus.session import Keys, make_config, payload_of, reliable_publisher, serve_latest
from tat.evaluator.curve import format_summary, half_width, summarise
from tat.evaluator.kept import KeptWeights
from tat.evaluator.results import EvalRecord, ResultStore, format_table
from tat.evaluator.service import greedy_actions, play_greedy
from tat.learner.config import network_config
from tat.net.network import WeightsMismatch, build_model, get_weights
from tat.net.weights import Networks
from tat.sim.client import TatClient
from tat.sim.observation import to_batch

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]


def _weights(agent: str, version: int, seed: int, train_time: float = 0.0) -> Weights:
    import keras

    keras.utils.set_random_seed(seed)
    config = network_config("tiny", agent)
    w = get_weights(build_model(config), config, version)
    return Weights(w.version, w.fingerprint, w.arrays, episodes=version * 2, train_time=train_time)


@pytest.mark.parametrize("agent", ["expire", "dqn"])
def test_greedy_lockstep_episodes_on_a_real_server(agent: str, start_server) -> None:
    server = start_server(seed=2, max_time=12)
    name, inference = Networks(("tiny",)).load(_weights(agent, 0, seed=3))
    assert name == f"tiny/{'q' if agent == 'dqn' else 'policy_value'}"
    returns, moves = play_greedy(inference, server.address, 5)
    assert returns.shape == (5,) and np.all((returns > 0) & (returns <= 12.0 + 1e-6))
    assert moves >= 5
    with TatClient(*server.address) as client:  # the greedy choice is the best valid action
        obs = [client.reset()]
        valid = np.stack([o.valid for o in obs])
        a = greedy_actions(inference, to_batch(obs), valid)
        first, _ = inference(to_batch(obs), valid)
        assert valid[0, a[0]] and first[0, a[0]] == np.max(np.where(valid[0], first[0], -np.inf))


def test_unknown_architectures_are_refused() -> None:
    w = _weights("expire", 0, seed=1)
    with pytest.raises(WeightsMismatch, match="none of the presets"):
        Networks(("tiny",)).load(Weights(0, "0123456789abcdef", w.arrays))


def test_the_report_table(tmp_path: Path) -> None:
    store = ResultStore(tmp_path)
    store.add(EvalRecord("r", 3, 21.5, 2.0, 18.0, 25.0, 50, 1000, 3725.0, 30.0, 0.0))
    store.add(EvalRecord("r", 0, 17.25, 1.0, 15.0, 19.0, 50, 900, 0.0, 29.0, 0.0))
    store.add(EvalRecord("other", 1, 1.0, 0.0, 1.0, 1.0, 50, 10, 5.0, 1.0, 0.0))
    assert [r.version for r in store.records("r")] == [0, 3] and store.has("r", 3) and not store.has("r", 1)
    lines = format_table(store.records("r")).splitlines()
    assert lines[0].split()[:4] == ["run", "version", "train", "time"]
    assert lines[2].split()[:4] == ["r", "0", "0:00:00", "17.25"]
    assert lines[3].split()[:4] == ["r", "3", "1:02:05", "21.50"]


def _curve(store: ResultStore, run: str, returns: list[float]) -> None:
    for v, mean in enumerate(returns):
        store.add(EvalRecord(run, v, mean, 3.5, mean - 5, mean + 9, 50, 1500, 60.0 * 4 * v, 2.0, 0.0))


def test_the_summary_of_a_curve() -> None:
    records = [EvalRecord("r", v, m, 3.5, 0, 99, 50, 1, 240.0 * v, 1, 0)
               for v, m in enumerate([25.0, 31.0, 29.0, 38.0, 35.5, 40.0, 39.0])]
    s = summarise(records[::-1])  # any order
    assert (s.versions, s.best_version, s.best_return, s.best_minutes) == (7, 5, 40.0, 20.0)
    assert s.last3_return == pytest.approx((35.5 + 40.0 + 39.0) / 3)
    later = [38.0, 35.5, 40.0, 39.0]  # from 12 of 24 training minutes
    assert s.second_half_versions == 4 and s.second_half_return == pytest.approx(np.mean(later))
    assert s.second_half_std == pytest.approx(np.std(later, ddof=1))
    assert s.first_at == {"30": 4.0, "37": 12.0} and s.lowest_after_first_37 == 35.5
    assert s.held_from == {"30": 12.0, "37": 20.0}  # 29 s at 8 min, 35.5 s at 16 min
    assert "first at 12 min, held from 20 min" in format_summary("r", s)
    never = summarise(records[:3])
    assert never.first_at["37"] is None and never.lowest_after_first_37 is None
    assert never.held_from == {"30": None, "37": None}  # the last, 29 s, is below 30 s
    assert "not reached" in format_summary("r", never)
    assert half_width(records[0]) == pytest.approx(1.96 * 3.5 / np.sqrt(50))


def test_the_report_as_json_csv_and_plot(tmp_path: Path) -> None:
    for name, returns in (("A", [25.0, 30.0, 38.0]), ("B", [26.0, 27.0])):
        store = ResultStore(tmp_path / name / "eval")
        _curve(store, "default", returns)
        store.close()
    stores = [str(tmp_path / "A" / "eval"), str(tmp_path / "B" / "eval")]
    cli = [sys.executable, "-m", "tat.cli", "eval", "--report", "--store", *stores]
    as_json = subprocess.run([*cli, "--json"], capture_output=True, text=True, timeout=60)
    assert as_json.returncode == 0, as_json.stderr
    doc = json.loads(as_json.stdout)
    assert [s["label"] for s in doc["stores"]] == ["A", "B"]
    assert doc["stores"][0]["summary"]["best_return"] == 38.0 and len(doc["stores"][1]["records"]) == 2
    as_csv = subprocess.run([*cli, "--csv"], capture_output=True, text=True, timeout=60)
    rows = list(csv.reader(io.StringIO(as_csv.stdout)))
    assert rows[0][:3] == ["store", "run", "version"] and [r[0] for r in rows[1:]] == ["A"] * 3 + ["B"] * 2
    png = tmp_path / "curve.png"
    drawn = subprocess.run([*cli, "--plot", str(png)], capture_output=True, text=True, timeout=120)
    assert drawn.returncode == 0, drawn.stderr
    assert "== A" in drawn.stdout and "== B" in drawn.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    early = subprocess.run([*cli, "--json", "--until", "4"], capture_output=True, text=True, timeout=60)
    assert [len(s["records"]) for s in json.loads(early.stdout)["stores"]] == [2, 2]  # versions at 0 and 4 min
    head = subprocess.run(f"{' '.join(cli)} | head -1", shell=True, capture_output=True, text=True, timeout=60)
    assert head.returncode == 0 and "Traceback" not in head.stderr and head.stdout.startswith("== A")


def test_the_evaluator_process_reports_every_version(tmp_path: Path, server_binary: Path) -> None:
    port = free_port()
    router = start_router(port, tmp_path / "router.log")
    log, store, keys = tmp_path / "eval.log", tmp_path / "evals", Keys("ev")
    proc = tat_process(["eval", "--connect", endpoint(port), "--run", "ev", "--store", str(store),
                        "--episodes", "4", "--max-time", "60", "--seed", "1", "--heartbeat", "1"], log)
    try:
        with zenoh.open(make_config([endpoint(port)], [], "client")) as session:
            results: list[EvalResult] = []
            sub = session.declare_subscriber(keys.evals, lambda s: results.append(decode(payload_of(s), EvalResult)))
            beats: list[Metrics] = []
            beat_sub = session.declare_subscriber(keys.metrics("eval", "0"),
                                                  lambda s: beats.append(decode(payload_of(s), Metrics)))
            wait_until(lambda: "waiting for weights" in log.read_text() or proc.poll() is not None, 40,
                       "the evaluator to wait for weights")
            assert proc.poll() is None, log.read_text()
            wait_until(lambda: beats, 15, "a heartbeat before any weights")  # the dashboard sees it alive
            idle = beats[-1].values
            assert idle["eval/version"] == -1 and idle["eval/weights_refused"] == 0 and idle["process/cpu_s"] > 0
            assert idle["eval/every"] == 1.0  # the dashboard's "behind" allows for --every
            latest: list[bytes] = []
            queryable = serve_latest(session, keys.weights_latest, lambda: latest[-1] if latest else None)
            pub = reliable_publisher(session, keys.weights)
            for version, seed, train_time in ((0, 1, 0.0), (1, 2, 65.0)):
                latest.append(encode(_weights("expire", version, seed, train_time)))
                pub.put(latest[-1])
                wait_until(lambda: any(r.version == version for r in results) or proc.poll() is not None, 30,
                           f"the evaluation of version {version}")
                assert proc.poll() is None, log.read_text()
            by_version = {r.version: r for r in results}
            kept = KeptWeights(store)
            best = max(sorted(results, key=lambda r: r.version), key=lambda r: r.mean_return)
            assert kept.best()["version"] == best.version and kept.load("best").version == best.version
            assert kept.load(0).version == 0  # every 10th version is kept too
            assert by_version[1].train_time == 65.0 and by_version[1].episodes == 4
            assert all(0 < r.mean_return <= 60.0 + 1e-6 for r in results)
            wait_until(lambda: any(b.values["eval/version"] == 1.0 and "eval/mean_return" in b.values for b in beats),
                       10, "the metrics of version 1's evaluation")
            pub.undeclare()
            queryable.undeclare()
            sub.undeclare()
            beat_sub.undeclare()
    finally:
        assert stop(proc) == 0, log.read_text()
        stop(router)
    report = subprocess.run([sys.executable, "-m", "tat.cli", "eval", "--report", "--store", str(store), "--run", "ev"],
                            capture_output=True, text=True, timeout=30)
    assert report.returncode == 0, report.stderr
    table, summary = report.stdout.split("\n\n", 1)
    rows = [line.split() for line in table.splitlines()[2:]]
    assert summary.startswith("evals: 2 versions")
    assert [(r[0], r[1], r[2]) for r in rows] == [("ev", "0", "0:00:00"), ("ev", "1", "0:01:05")]
    assert float(rows[1][3]) == pytest.approx(by_version[1].mean_return, abs=0.01)
    missing = subprocess.run([sys.executable, "-m", "tat.cli", "eval", "--report", "--store", str(tmp_path / "none")],
                             capture_output=True, text=True, timeout=30)
    assert missing.returncode == 1 and "no evaluation results" in missing.stderr


def test_a_store_of_one_other_run_is_reported_by_that_run(tmp_path: Path) -> None:
    """A comparison's leg stores each hold one run named after the leg: several of them (and a
    `tat run` store of run default) report side by side without --run; a run named with --run
    is that run or an error, as is a store of several runs without the asked one, both listing
    the runs the store holds."""
    for folder, runs in (("leg", ("expire-m64-s1",)), ("run", ("default",)), ("many", ("a", "b"))):
        store = ResultStore(tmp_path / folder / "eval")
        for run in runs:
            _curve(store, run, [25.0, 30.0])
        store.close()
    env = {k: v for k, v in os.environ.items() if not k.startswith("TAT_")}  # --run's default, not a TAT_RUN

    def report(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "tat.cli", "eval", "--report", "--json", *args],
                              capture_output=True, text=True, timeout=60, env=env)
    leg, run, many = (str(tmp_path / folder / "eval") for folder in ("leg", "run", "many"))
    both = report("--store", run, leg)
    assert both.returncode == 0, both.stderr
    stores = json.loads(both.stdout)["stores"]
    assert [(s["label"], s["run"]) for s in stores] == [("run", "default"), ("leg", "expire-m64-s1")]
    assert [r["run"] for r in stores[1]["records"]] == ["expire-m64-s1"] * 2
    assert "holds no run 'default'; reporting its only run, 'expire-m64-s1'" in both.stderr
    early = report("--store", leg, "--until", "-1")
    assert early.returncode != 0 and "no evaluation of run 'expire-m64-s1'" in early.stderr
    named = report("--store", leg, "--run", "expire-m16-s1")
    assert named.returncode != 0 and "(it holds expire-m64-s1: choose with --run)" in named.stderr
    assert report("--store", leg, "--run", "expire-m64-s1").returncode == 0
    several = report("--store", many)
    assert several.returncode != 0 and "(it holds a, b: choose with --run)" in several.stderr
