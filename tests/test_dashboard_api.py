"""The dashboard's JSON API without a browser: a real HTTP server over metrics recorded on a
real zenoh session, an episode played on the real tat-server, and the pieces on their own
(bounded series, stale actors, the eval history file, the vendored chart library)."""
from __future__ import annotations

import hashlib
import http.client
import json
import math
import re
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest
import zenoh

from support.dashboard import actor_values, get_json, request, serve_recorded
from support.learn import play_uniform
from tat.bus.monitor import Seen
from tat.bus.schemas import EvalResult, Metrics, encode
from tat.bus.session import Keys, make_config, put_lossy, put_reliable
from tat.cli import build_parser
from tat.dashboard.board import EpisodeShelf, NoSuchEpisode
from tat.dashboard.bottleneck import BottleneckWatch
from tat.dashboard.data import (
    EVAL_QUIET_S,
    FORGET_S,
    DashboardData,
    actor_row,
    eval_health,
    evaluation_every,
    evaluator_health,
    health,
)
from tat.dashboard.evals import EvalBoard, EvalPoint
from tat.dashboard.files import render_docs
from tat.dashboard.series import Series, downsample, finite
from tat.dashboard.summary import Summary
from tat.learner.main import config_from_args
from tat.supervise import free_port

STATIC = Path(__file__).resolve().parent.parent / "dashboard" / "static"


@pytest.fixture(scope="module")
def episode(server_binary: Path):  # type: ignore[no-untyped-def]
    from tat.sim.launcher import TatServer
    with TatServer(binary=server_binary, seed=3) as server:
        return play_uniform(server.address, "actor-0", 1, 40, np.random.default_rng(2))


@pytest.fixture(scope="module")
def served(episode, tmp_path_factory) -> Iterator:  # type: ignore[no-untyped-def]
    with zenoh.open(make_config([], [], "peer")) as session:
        rec = serve_recorded(session, Keys("api"), tmp_path_factory.mktemp("dash") / "evals.jsonl", episode)
        try:
            yield rec
        finally:
            rec.close()


# === Endpoints =========================================================================

def test_every_endpoint_answers_json_of_its_shape(served) -> None:  # type: ignore[no-untyped-def]
    u = served.url
    index = get_json(u + "api")
    assert set(index["endpoints"]) == {"/api", "/api/summary", "/api/eval", "/api/learner", "/api/actors",
                                       "/api/replay", "/api/episode", "/metrics"}
    with urllib.request.build_opener(urllib.request.ProxyHandler({})).open(u + index["docs"].lstrip("/")) as resp:
        docs = resp.read().decode()
        assert resp.headers["Content-Type"].startswith("text/html") and docs.startswith("<!doctype html>")
        assert "/api/summary" in docs  # the documentation of this API, the page's footer link

    s = get_json(u + "api/summary")
    assert (s["run"], s["agent"]) == ("api", "expire")
    assert s["learner_state"]["version"] == 4 and s["learner_state"]["train_time_s"] == 2400.0
    assert s["actors"]["live"] == 2 and s["actors"]["sims_per_s"] == 800.0
    assert s["eval"]["latest"] == {"version": 4, "mean_return": 29.5, "train_hours": pytest.approx(2 / 3, abs=1e-5)}
    assert {h["level"] for h in s["health"]} <= {"ok", "warn", "bad"}
    assert any("rejected" in h["text"] for h in s["health"])

    ev = get_json(u + "api/eval")
    own = ev["lines"][0]
    assert (own["run"], own["agent"], own["own"]) == ("api", "expire", True)
    assert [p["version"] for p in own["points"]] == [1, 2, 3, 4]
    assert set(own["points"][0]) == {"version", "train_hours", "mean_return", "episodes", "wall_time_s", "half_width"}
    assert own["points"][0]["half_width"] == pytest.approx(1.96 * 3.0 / math.sqrt(50))  # the evaluator's std
    assert own["selfplay"] == []  # no replay behind this dashboard to ask
    assert {(r["agent"], r["mean_return"]) for r in ev["references"]} == {("dqn", 27.0), ("expi", 30.0),
                                                                          ("expire", 37.0)}
    assert [b["mean_return"] for b in ev["baselines"]] == [25.72, 26.27]

    le = get_json(u + "api/learner")
    assert le["latest"]["losses/value"] == 8.0 and le["newest_version"] == 4
    assert (len(le["series"]["losses/total"]) == 5
            and le["series"]["versions"][-1] == [pytest.approx(2 / 3, abs=1e-5), 4.0])

    ac = get_json(u + "api/actors")
    assert [r["id"] for r in ac["actors"]] == ["actor-0", "actor-1"]
    row = ac["actors"][1]
    assert ((row["agent"], row["games"], row["weights_version"], row["weights_lag"], row["stale"])
            == ("expire", 2, 3, 1, False))
    assert row["last_return"] is None  # NaN on the bus, null in JSON
    assert ac["total"] == {"live": 2, "stale": 0, "gone": 0, "games": 4, "episodes": 14, "sims_per_s": 800.0}

    rp = get_json(u + "api/replay")
    assert rp["latest"]["positions"] == 360.0 and rp["latest"]["stored_positions_per_s"] == 12.0
    assert rp["rejected"] == {"inconsistent": 2}
    t, positions = rp["series"]["replay/positions"][-1]
    assert positions == 360.0 and abs(t - time.time()) < 60  # x is Unix time, not rounded away


def test_metrics_serves_every_live_component_to_prometheus(served) -> None:  # type: ignore[no-untyped-def]
    from prometheus_client.parser import text_string_to_metric_families

    from tat.dashboard.metric_names import CATALOGUE

    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    with opener.open(served.url + "metrics", timeout=5) as resp:
        assert resp.status == 200 and resp.headers["Content-Type"].startswith("text/plain; version=0.0.4")
        text = resp.read().decode()
    families = {f.name: f for f in text_string_to_metric_families(text)}
    versions = {s.labels["id"]: s.value for s in families["tat_actor_weights_version"].samples}
    assert versions == {"actor-0": 3.0, "actor-1": 3.0}
    assert all(s.labels["run"] == "api" and s.labels["component"] == "actor"
               for s in families["tat_actor_weights_version"].samples)
    assert {s.labels["id"] for s in families["tat_component_up"].samples if s.value == 1.0} >= {"actor-0", "actor-1"}
    assert [s.value for s in families["tat_replay_positions"].samples] == [360.0]
    assert "tat_actor_last_return_seconds" not in families  # NaN (not measured yet) is left out
    # A count that only grows is a counter, its samples named _total (the parser names the family without).
    episodes = families["tat_actor_episodes"]
    assert episodes.type == "counter" and [(s.name, s.value) for s in episodes.samples] == [
        ("tat_actor_episodes_total", 7.0), ("tat_actor_episodes_total", 7.0)]
    assert [s.value for s in families["tat_actor_uptime_seconds"].samples] == [75.0, 75.0]  # actor/uptime_s
    assert not [name for name in families if re.search(r"_(s|ms|mb|per_s|fraction)$", name)]  # base units only
    # One family with the reason as a label; replay/rejected, the sum over reasons, is no series of it.
    assert [(s.name, s.labels["reason"], s.value) for s in families["tat_replay_rejected"].samples] == [
        ("tat_replay_rejected_total", "inconsistent", 2.0)]
    assert [s.labels["agent"] for s in families["tat_actor_agent_info"].samples] == ["expire", "expire"]
    # Every family's TYPE and HELP are the catalogue's (support.dashboard publishes only catalogued names).
    catalogued = {c.prometheus.removesuffix("_total") if c.kind == "counter" else c.prometheus: c
                  for c in CATALOGUE if c.prometheus}
    shown = {name: (f.type, f.documentation) for name, f in families.items() if name != "tat_component_up"}
    assert shown == {name: (catalogued[name].kind, catalogued[name].help) for name in shown}
    assert "/metrics" in get_json(served.url + "api")["endpoints"]
    with pytest.raises(urllib.error.HTTPError) as info:
        opener.open(served.url + "metrics?x=1", timeout=5)
    assert info.value.code == 400


def test_metrics_are_in_base_units_and_a_name_not_catalogued_still_shows() -> None:
    from prometheus_client.parser import text_string_to_metric_families

    from tat.dashboard.prometheus import exposition

    values = {"process/rss_mb": 1.5, "process/disk_mb": 2.0, "process/cpu_s": 12.5, "learner/busy_fraction": 0.25,
              "losses/total": 0.75, "learner/newfangled": 4.0}
    heard = {("learner", "0"): Seen(Metrics("learner", "0", values, time.time())),
             ("actor", "gone"): Seen(Metrics("actor", "gone", {"actor/episodes": 3.0}, time.time()), time.time() - 60)}

    class Monitor:  # what exposition reads of a RunMonitor
        def everything(self) -> dict[tuple[str, str], Seen]:
            return heard

    text = exposition(Monitor(), "unit").decode()  # type: ignore[arg-type]
    families = {f.name: f for f in text_string_to_metric_families(text)}
    value = {name: f.samples[0].value for name, f in families.items() if name != "tat_component_up"}
    assert value == {"tat_process_resident_memory_bytes": 1.5 * 2**20, "tat_process_disk_bytes": 2.0 * 2**20,
                     "tat_process_cpu_seconds": 12.5, "tat_learner_busy_ratio": 0.25, "tat_losses_combined": 0.75,
                     "tat_learner_newfangled": 4.0}
    assert families["tat_process_cpu_seconds"].samples[0].name == "tat_process_cpu_seconds_total"
    assert families["tat_losses_combined"].type == "gauge"  # losses/total: a mean, so no _total
    new = families["tat_learner_newfangled"]
    assert new.type == "gauge" and "not in the catalogue" in new.documentation
    assert {s.labels["id"]: s.value for s in families["tat_component_up"].samples} == {"0": 1.0, "gone": 0.0}


def test_the_episode_endpoint_steps_through_the_board(served, episode) -> None:  # type: ignore[no-untyped-def]
    u = served.url
    doc = get_json(u + "api/episode")
    head = doc["episode"]
    assert doc["step"] is None
    assert (head["id"], head["moves"], head["states"]) == (episode.id, episode.moves, episode.moves + 1)
    assert head["actions"] == episode.actions.tolist()

    first = get_json(u + f"api/episode?step=0&id={episode.id}")["step"]
    assert {"x": 6, "y": 11, "type": "main", "health16": 16} in first["buildings"]
    assert first["board"][11][6] == "M" and len(first["board"]) == 13
    assert (first["target"], first["gold"], first["time_s"]) == ([6, 6], 30.0, 0.0)
    assert first["action"] == int(episode.actions[0]) and len(first["policy"]) == 10
    assert abs(sum(first["policy"]) - 1) < 1e-3

    last = get_json(u + f"api/episode?step={episode.moves}")["step"]
    assert (last["action"], last["policy"], last["reward"]) == (None, None, None)
    assert last["time_s"] == pytest.approx(episode.total_return, rel=1e-5)
    assert last["infected_total"] == sum(i["count"] for i in last["infected"])

    status, _, body = request(u + "api/episode?step=0&id=someone-else.1")
    assert status == 404 and "not kept" in json.loads(body)["error"]


@pytest.mark.parametrize("path", ["nope", "api/nope", "api/", "static/nope.js", "static/../pyproject.toml",
                                  "static/%2e%2e/dashboard.py", "index.html", "api/summary/x"])
def test_unknown_paths_are_404(served, path: str) -> None:  # type: ignore[no-untyped-def]
    status, headers, body = request(served.url + path)
    assert status == 404, body
    assert headers["Content-Type"] == "application/json" and "error" in json.loads(body)


@pytest.mark.parametrize("query, says", [
    ("api/episode?step=abc", "step must be an integer"),
    ("api/episode?step=-1", "step must be in"),
    ("api/episode?step=100000", "is not in [0,"),
    ("api/episode?id=../../etc", "is not an episode id"),
    ("api/episode?step=1&step=2", "given 2 times"),
    ("api/learner?points=1", "points must be in [2,"),
    ("api/eval?points=lots", "points must be an integer"),
    ("api/summary?verbose=1", "takes no parameters"),
    ("api/actors?sort=id", "unknown parameter 'sort'"),
    ("api/replay?points", "malformed query string"),
])
def test_bad_parameters_are_400_with_a_message(served, query: str, says: str) -> None:  # type: ignore[no-untyped-def]
    status, _, body = request(served.url + query)
    assert status == 400, body
    assert says in json.loads(body)["error"]


@pytest.mark.parametrize("method", ["POST", "PUT", "DELETE", "PATCH"])
@pytest.mark.parametrize("path", ["", "api/summary", "api/episode", "static/app.js"])
def test_no_endpoint_accepts_writes(served, method: str, path: str) -> None:  # type: ignore[no-untyped-def]
    status, headers, body = request(served.url + path, method, data=b"{}")
    assert status == 405, body
    assert headers["Allow"] == "GET, HEAD"


def test_the_page_and_its_files_are_served_with_types(served) -> None:  # type: ignore[no-untyped-def]
    status, headers, body = request(served.url)
    assert status == 200 and headers["Content-Type"].startswith("text/html") and b'id="eval-chart"' in body
    assert "default-src 'self'" in headers["Content-Security-Policy"]
    for src in re.findall(rb'(?:src|href)="(/static/[^"]+)"', body):
        status, headers, _ = request(served.url + src.decode()[1:])
        assert status == 200, src
    assert request(served.url + "static/vendor/uPlot.iife.min.js")[1]["Content-Type"].startswith("text/javascript")
    status, headers, body = request(served.url + "api/summary", "HEAD")
    assert status == 200 and body == b"" and int(headers["Content-Length"]) > 0


def test_the_docs_are_a_page_whose_images_all_load(served) -> None:  # type: ignore[no-untyped-def]
    """/docs is dashboard/README.md as HTML: its headings, tables and code; every <img> and
    stylesheet it names answers 200; the Host check holds there as on every path."""
    status, headers, body = request(served.url + "docs")
    page = body.decode()
    assert status == 200 and headers["Content-Type"] == "text/html; charset=utf-8"
    assert "<title>The learner&#x27;s dashboard</title>" in page
    assert '<h1 id="the-learners-dashboard">The learner\'s dashboard</h1>' in page
    assert '<h2 id="the-json-api">The JSON API</h2>' in page and "<th>endpoint</th>" in page
    assert '<pre><code class="language-json">{&quot;run&quot;' in page  # a ```json block, escaped
    named = re.findall(r'<img\b[^>]*\bsrc="([^"]*)"', page) + re.findall(r'<link\b[^>]*\bhref="([^"]*)"', page)
    assert "/static/docs.css" in named
    for url in named:
        assert url.startswith("/") and request(served.url + url[1:])[0] == 200, url
    # The screenshot is the repository's (docs/), not package data: a note instead of a broken image.
    note = "The dashboard of make run at 12 training minutes: docs/dashboard.png in the project's repository"
    assert f"({note}, not served here)" in page
    address = urlsplit(served.url)
    conn = http.client.HTTPConnection(address.hostname, address.port, timeout=10)
    try:
        conn.request("GET", "/docs", headers={"Host": "evil.example"})
        assert conn.getresponse().status == 421
    finally:
        conn.close()


def test_docs_images_point_at_the_static_files_or_become_a_note(tmp_path: Path) -> None:
    package = tmp_path / "dashboard"
    (package / "static").mkdir(parents=True)
    (package / "static" / "shot.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    readme = package / "README.md"
    readme.write_text("# Docs <of> it\n\n![a shot](static/shot.png) ![old](../docs/old.png) "
                      "![far](https://example.com/x.png) ![up](static/../README.md)\n")
    page = render_docs(readme, package / "static").decode()
    assert "<title>Docs &lt;of&gt; it</title>" in page
    assert re.findall(r"<img[^>]*>", page) == ['<img alt="a shot" src="/static/shot.png">']
    assert "(old: docs/old.png in the project's repository, not served here)" in page
    assert "(far: https://example.com/x.png, not served here)" in page  # the page loads nothing from elsewhere
    assert "(up: dashboard/README.md in the project's repository, not served here)" in page  # not a static file


def test_no_page_loads_anything_from_elsewhere() -> None:
    """No CDN: every script, style and image the page names is one of its own files."""
    for path in (STATIC / "index.html", *STATIC.glob("*.js"), STATIC / "style.css"):
        text = path.read_text()
        assert not re.search(r"(?:src|href)=\"(?:https?:)?//", text), path
        assert not re.search(r"(?:fetch|import)\(\s*[\"'`]https?:", text), path


# === The pieces ========================================================================

def test_series_stay_bounded_and_keep_their_whole_span() -> None:
    s = Series(capacity=64)
    for i in range(10_000):
        s.add(i, 2.0 * i)
    assert len(s) <= 64
    assert s.xs[0] < 200 and s.xs[-1] > 9_900  # the whole run, coarser for the past
    pts = s.points(10)
    assert len(pts) == 10 and all(y == pytest.approx(2 * x) for x, y in pts)
    assert downsample([0, 1], [float("nan"), 1.0], 5) == [[0.0, None], [1.0, 1.0]]
    assert (finite(float("inf")), finite(1 / 3, 3), finite(1.79e9 + 0.25, 12)) == (None, 0.333, 1790000000.25)


class FakeMonitor:
    """components() of a RunMonitor, with heartbeats of chosen ages."""

    def __init__(self, ages: dict[str, float]) -> None:
        now = time.time()
        self.seen = {i: Seen(Metrics("actor", i, actor_values(version=2), now - age), now - age)
                     for i, age in ages.items()}

    def components(self, component: str) -> dict[str, Seen]:
        return self.seen if component == "actor" else {}


def test_actors_come_and_go_stale_ones_are_marked_then_forgotten() -> None:
    monitor = FakeMonitor({"live": 1.0, "quiet": 45.0, "gone": FORGET_S + 5})
    summary = Summary()
    summary.record_metrics({"learner/version": 9.0})
    data = DashboardData("r", "expire", summary, monitor, EvalBoard("r", "expire"))  # type: ignore[arg-type]
    data._newest_version = 9
    data.refresh()
    doc = data.section("actors")
    assert [(r["id"], r["stale"], r["weights_lag"]) for r in doc["actors"]] == [("live", False, 7), ("quiet", True, 7)]
    assert doc["total"]["live"] == 1 and doc["total"]["stale"] == 1 and doc["total"]["gone"] == 1
    assert actor_row("x", monitor.seen["live"], -1, time.time())["weights_lag"] == 0  # no newest known: the actor's own
    texts = [h["text"] for h in data.section("summary")["health"]]
    assert "1 stale actor(s)" in texts


def test_health_says_what_is_wrong() -> None:
    learner = {"updated": time.time() - 500, "latest": {"losses/value": None, "losses/total": 3.0}}
    actors = {"total": {"live": 0, "stale": 2}, "actors": []}
    replay = {"replays": [], "latest": {"rejected": None}, "rejected": {}}
    texts = {h["level"] + ": " + h["text"].split(" for")[0] for h in health(time.time(), learner, actors, replay, 0.0)}
    assert texts >= {"bad: learner silent", "bad: a loss is NaN or infinite: losses/value",
                     "bad: no live actor (2 stale)", "bad: no replay metrics in the last 30 s"}


def test_health_includes_the_policy_and_the_evaluator() -> None:
    learner = {"updated": time.time(), "latest": {}}
    actors = {"total": {"live": 1, "stale": 0}, "actors": []}
    replay = {"replays": [{"stale": False}], "latest": {"rejected": None}, "rejected": {}}

    def point(version: int, mean: float) -> EvalPoint:
        return EvalPoint("r", version, mean, 50, 60.0 * version, 1.0)
    texts = [h["text"] for h in health(time.time(), learner, actors, replay, 0.0,
                                       eval_health(point(30, 23.1), point(6, 34.3), 31))]
    assert any("is below the idle (25.72 s) and the uniformly random (26.27 s) baselines" in t for t in texts)
    assert not eval_health(point(30, 26.0), point(30, 26.0), 31)  # above idle: not below both
    assert any("30% or more below the best, 34.3 s at v6" in t for t in texts)
    quiet = eval_health(point(3, 30.0), point(3, 30.0), 20)
    assert quiet and "evaluator behind or silent" in quiet[0][1]
    assert eval_health(point(40, 30.0), point(40, 30.0), 55, every=20) == []  # --every 20: v60 is its next
    assert eval_health(point(30, 33.0), point(20, 34.0), 31) == []
    assert health(time.time(), learner, actors, replay, 0.0, []) == [{"level": "ok", "text": "healthy"}]
    refusing = {"total": {"live": 1, "stale": 0},
                "actors": [{"id": "actor-3", "stale": False, "weights_lag": 0, "weights_refused": 2}]}
    (warning,) = health(time.time(), learner, refusing, replay, 0.0, [])
    assert warning["level"] == "warn" and "refused weights from another learner" in warning["text"]
    assert "actor-3" in warning["text"]


def test_health_reads_the_evaluators_own_heartbeat() -> None:
    now = time.time()

    def evaluator(age: float, **values: float) -> Seen:
        return Seen(Metrics("eval", "0", {"eval/version": 3.0, **values}, now - age), received=now - age)
    assert evaluator_health(now, {"0": evaluator(5.0, **{"eval/weights_refused": 0.0})}) == []
    (silent,) = evaluator_health(now, {"0": evaluator(EVAL_QUIET_S + 5)})
    assert silent[0] == 1 and silent[1].startswith("evaluator 0 silent for 125 s")
    found = evaluator_health(now, {"e1": evaluator(1.0, **{"eval/weights_refused": 2.0, "eval/weights_invalid": 1.0})})
    assert [level for level, _ in found] == [1, 1]
    assert "evaluator e1 refused 2 weights from another learner" in found[0][1]
    assert "evaluator e1 received 1 invalid weights" in found[1][1]
    assert evaluation_every({"0": evaluator(1.0, **{"eval/every": 20.0})}) == 20 and evaluation_every({}) == 1


def test_eval_history_survives_a_restart_and_other_runs_get_their_agent(tmp_path: Path) -> None:
    history = tmp_path / "evals.jsonl"
    with zenoh.open(make_config([], [], "peer")) as session:
        board = EvalBoard("mine", "expi", history).listen(session)
        put_lossy(session, Keys("theirs").metrics("actor", "a"),
                  encode(Metrics("actor", "a", actor_values(agent="dqn"), time.time())))
        time.sleep(0.2)
        put_reliable(session, Keys("mine").eval(1), encode(EvalResult(1, 26.0, 50, 3.0, 3600.0)))
        put_reliable(session, Keys("theirs").eval(5), encode(EvalResult(5, 27.5, 50, 3.0, 7200.0)))
        deadline = time.monotonic() + 5
        while (board.count("mine"), board.count("theirs")) != (1, 1) and time.monotonic() < deadline:
            time.sleep(0.02)
        board.close()
    history.open("a").write("not json\n")
    again = EvalBoard("mine", "expi", history)
    lines = {line["run"]: line for line in again.snapshot(100)["lines"]}
    assert lines["mine"]["agent"] == "expi" and lines["mine"]["points"][0]["train_hours"] == 1.0
    assert lines["theirs"]["agent"] == "dqn" and lines["theirs"]["points"][0]["mean_return"] == 27.5
    assert again.snapshot(100)["lines"][0]["run"] == "mine"


def test_the_shelf_keeps_the_last_episodes(episode) -> None:  # type: ignore[no-untyped-def]
    from dataclasses import replace
    shelf = EpisodeShelf(keep=2)
    assert shelf.document(None, None) == {"episode": None, "step": None, "kept": []}
    for seq in (1, 2, 3):
        shelf.put(seq, replace(episode, id=f"e.{seq}"))
    assert shelf.ids() == ["e.2", "e.3"] and shelf.seq == 3
    assert shelf.document("e.2", 0)["episode"]["seq"] == 2
    with pytest.raises(NoSuchEpisode):
        shelf.document("e.1", 0)


def test_the_vendored_chart_library_is_the_one_its_readme_names() -> None:
    readme = (STATIC / "vendor" / "README.md").read_text()
    for name, digest in re.findall(r"\| `([^`]+)` \|[^\n]*\| `([0-9a-f]{64})` \|", readme):
        assert hashlib.sha256((STATIC / "vendor" / name).read_bytes()).hexdigest() == digest, name
    assert (STATIC / "vendor" / "uPlot.LICENSE.txt").read_text().startswith("The MIT License")
    assert "(v1.6.32)" in (STATIC / "vendor" / "uPlot.iife.min.js").read_text()[:100]


def test_the_learner_serves_loopback_by_default_and_off_turns_it_off() -> None:
    parser = build_parser()
    assert config_from_args(parser.parse_args(["learner"])).dashboard == "127.0.0.1:8080"
    assert config_from_args(parser.parse_args(["learner", "--dashboard", "off"])).dashboard is None
    assert config_from_args(parser.parse_args(["learner", "--dashboard", "0.0.0.0:9000"])).dashboard == "0.0.0.0:9000"


def test_open_dashboard_serves_then_frees_its_port_and_a_taken_port_is_an_oserror(tmp_path: Path) -> None:
    from tat.dashboard.server import open_dashboard
    port = free_port()
    with zenoh.open(make_config([], [], "peer")) as session:
        dash = open_dashboard(f"127.0.0.1:{port}", session, Keys("open"), "dqn", Summary(), history_dir=tmp_path)
        try:
            assert dash.url == f"http://127.0.0.1:{port}/"
            deadline = time.monotonic() + 10
            while get_json(dash.url + "api/summary").get("run") != "open" and time.monotonic() < deadline:
                time.sleep(0.1)
            assert get_json(dash.url + "api/summary")["agent"] == "dqn"
            with pytest.raises(OSError):
                open_dashboard(f"127.0.0.1:{port}", session, Keys("open"), "dqn", Summary())
        finally:
            dash.close()
        again = open_dashboard(f"127.0.0.1:{port}", session, Keys("open"), "dqn", Summary())  # closed: free again
        again.close()


def test_a_non_editable_install_ships_the_page(tmp_path: Path) -> None:
    """The Docker image installs the wheel: the static files must be package data in it."""
    import subprocess
    import sys
    import zipfile

    repo = STATIC.parent.parent
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet",
                           "-w", str(tmp_path), str(repo)], capture_output=True, text=True, timeout=240)
    if proc.returncode != 0 and ("No module named" in proc.stderr or "BackendUnavailable" in proc.stderr):
        pytest.skip(f"cannot build a wheel here: {proc.stderr.strip().splitlines()[-1]}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = tmp_path.glob("tat-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    wanted = {"tat/dashboard/static/" + p.relative_to(STATIC).as_posix() for p in STATIC.rglob("*") if p.is_file()}
    wanted.add("tat/dashboard/README.md")  # served at /docs, the page's documentation link
    assert wanted and wanted <= names, sorted(wanted - names)


def learner_reports(watch_or_summary, seconds: int, positions_per_s: float, samples_per_s: float, busy: float,
                    start: float = 1000.0) -> None:
    """A learner's reports every 5 s, as its metrics carry them."""
    for i in range(seconds // 5 + 1):
        t = start + 5.0 * i
        metrics = {"learner/samples": samples_per_s * 5 * i, "learner/positions": positions_per_s * 5 * i,
                   "learner/busy_fraction": busy, "learner/replay_ratio_target": 8.0}
        if isinstance(watch_or_summary, Summary):
            watch_or_summary.record_metrics(metrics, when=t)
        else:
            watch_or_summary.add(metrics, t)


def test_the_bottleneck_is_named_from_the_learners_reports() -> None:
    """Busy and short of the ratio: the learner; at the ratio: the actors; idle and short: the
    replay's answers. Under a minute of reports, or a learner without a ratio: no verdict."""
    cases = {("learner", "warn"): (50.0, 200.0, 0.97), ("actors", "ok"): (50.0, 400.0, 0.44),
             ("replay", "warn"): (50.0, 100.0, 0.30)}
    for (part, level), (positions, samples, busy) in cases.items():
        watch = BottleneckWatch()
        learner_reports(watch, 120, positions, samples, busy)
        verdict = watch.verdict(8.0)
        assert (verdict["part"], verdict["level"]) == (part, level), verdict
        assert verdict["replay_ratio"] == pytest.approx(samples / positions)
        assert verdict["positions_per_s"] == pytest.approx(positions)
        if part == "learner":
            assert verdict["text"].endswith("add a learner accelerator or lower --replay-ratio")
            assert verdict["needed_samples_per_s"] == pytest.approx(8.0 * positions)
    short = BottleneckWatch()
    learner_reports(short, 40, 50.0, 200.0, 0.97)
    assert short.verdict(8.0) is None and watch.verdict(None) is None
    restarted = BottleneckWatch()
    learner_reports(restarted, 120, 50.0, 200.0, 0.97)
    learner_reports(restarted, 30, 50.0, 400.0, 0.44, start=2000.0)  # counters back at a checkpoint's: anew
    assert restarted.verdict(8.0) is None


def test_the_dashboard_shows_a_learner_bound_run() -> None:
    """Through the collector: the verdict in the summary (the header's "bound by" chip) and,
    for a learner that cannot keep the ratio, a warning with its duty cycle."""
    summary = Summary()
    data = DashboardData("r", "expire", summary, FakeMonitor({}), EvalBoard("r", "expire"))  # type: ignore[arg-type]
    for i in range(25):
        learner_reports(summary, 5 * i, 50.0, 200.0, 0.97)  # one report more at each refresh
        data.refresh()
    doc = data.section("summary")
    assert doc["bottleneck"]["part"] == "learner"
    (warning,) = [h for h in doc["health"] if "bottleneck" in h["text"]]
    assert warning["level"] == "warn" and warning["text"].startswith("the learner is the bottleneck")
    assert "in gradient steps 97% of the time" in warning["text"]
    assert "4.0 samples per new position of the 8 asked" in warning["text"]


def test_settings_with_several_runs_get_the_interval_across_their_runs() -> None:
    """The seeds of one `tat compare` setting (<agent>[-<variant>]-s<seed>) on one router: each
    run's second half (its evaluations from half its newest training time on), then their mean
    with Student's t across the runs; a setting of one run and a run that is no leg get none."""
    board = EvalBoard("dash", "expire")
    curves = {"expire-s1": [(600, 30.0), (1200, 50.0), (1800, 54.0)],   # second half: 52.0
              "expire-s2": [(600, 31.0), (1200, 56.0), (1800, 58.0)],   # 57.0
              "expire-s3": [(900, 40.0), (1800, 50.0)],                 # 900 s is half of 1,800: 45.0
              "expire-rr16-s1": [(1800, 60.0)],
              "dash": [(1800, 70.0)]}
    for run, points in curves.items():
        for version, (train, mean) in enumerate(points, 1):
            board.add(run, EvalResult(version, mean, 50, 3.0, float(train), 4.0))
    (row,) = board.snapshot(100)["across_runs"]
    assert row["setting"] == "expire" and row["runs"] == ["expire-s1", "expire-s2", "expire-s3"]
    assert row["second_half"] == [52.0, 57.0, 45.0]
    mean = (52.0 + 57.0 + 45.0) / 3
    std = math.sqrt(sum((x - mean) ** 2 for x in (52.0, 57.0, 45.0)) / 2)
    assert row["mean"] == pytest.approx(mean, abs=1e-4)  # finite() keeps four decimals
    assert row["half_width"] == pytest.approx(4.303 * std / math.sqrt(3), abs=1e-4)
    assert (row["lowest"], row["highest"]) == (45.0, 57.0)
    assert EvalBoard("dash", "expire").snapshot(100)["across_runs"] == []
