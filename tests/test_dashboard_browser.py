"""The dashboard in a real browser over a real run.

A small run (router, replay, learner with --network tiny and --dashboard on a free port,
evaluator, one actor with --games 2 --nodes 8), every one a `tat` process as `tat smoke`
starts them, and headless Chromium (Debian's `chromium`) on the learner's page. The tests
read the live DOM over the DevTools protocol (`support/cdp.py`): the evaluation chart has points,
the actors table lists the actors that are running, the board shows the main building at
[6, 11], the buttons step through the episode; then a second actor starts and stops and the
same page, never reloaded, lists it and marks it stale. One screenshot per run is kept as
artifacts/dashboard.png. Skipped only when Chromium is not installed.
"""
from __future__ import annotations

import json
import re
import sqlite3
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from support.dashboard import ARTIFACTS, dump_dom, find_chromium, get_json
from tat.bus.monitor import STALE_S
from tat.run import dashboard_url, report_dead, start_system
from tat.run_config import RunConfig
from tat.supervise import Child, Supervisor, free_port

CHROMIUM = find_chromium()
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(CHROMIUM is None, reason="chromium not found: `make deps-system` (as root) installs "
                                                          "Debian's chromium, or set CHROMIUM=/path/to/chrome")]
READY_S = 240.0
"""Seconds the run gets to have an evaluation, a live actor and a finished episode."""


@dataclass
class LiveRun:
    sup: Supervisor
    config: RunConfig
    url: str

    def api(self, path: str):  # type: ignore[no-untyped-def]
        return get_json(self.url + "api/" + path)

    def start_actor(self, name: str) -> Child:
        c = self.config
        return self.sup.start(name, "actor", "--agent", c.agent, "--games", str(c.games), "--nodes", str(c.nodes),
                              "--id", name, "--spool", str(c.root / "spool"), "--max-time", str(c.max_time),
                              "--connect", c.endpoint, "--run", c.run)


def _ready(run: LiveRun) -> bool:
    problem = report_dead(run.sup)
    assert problem is None, problem
    try:
        own = run.api("eval")["lines"][0]["points"]
        actors = [r["id"] for r in run.api("actors")["actors"] if not r["stale"]]
        episode = run.api("episode")["episode"]
    except (OSError, AssertionError, json.JSONDecodeError):
        return False
    return bool(own) and "actor-0" in actors and episode is not None


@pytest.fixture(scope="module")
def live_run(tmp_path_factory: pytest.TempPathFactory, server_binary: Path) -> Iterator[LiveRun]:
    root = tmp_path_factory.mktemp("dashboard-run")
    c = RunConfig(agent="expire", actors=1, games=2, nodes=8, network="tiny", run="dash", directory=root,
                  port=free_port(), schedule="thesis", episodes_per_update=2, eval_episodes=4, eval_every=1,
                  max_time=60.0, seed=1, dashboard=f"127.0.0.1:{free_port()}",
                  secure=False)  # actor-9 joins mid-run: a password per actor is made for those known at the start
    with Supervisor(root / "logs", grace_s=20) as sup:
        start_system(sup, c)
        run = LiveRun(sup, c, dashboard_url(c.dashboard))
        deadline = time.monotonic() + READY_S
        while not _ready(run):
            if time.monotonic() > deadline:
                logs = "\n".join(f"--- {ch.name}\n{ch.tail(15)}" for ch in sup.children)
                pytest.fail(f"no evaluation, live actor and episode on {run.url} within {READY_S:.0f} s\n{logs}")
            time.sleep(1.0)
        yield run


@pytest.fixture(scope="module")
def browser(live_run: LiveRun) -> Iterator:  # type: ignore[no-untyped-def]
    from support.cdp import Browser
    with Browser(CHROMIUM, width=1480, height=1300) as b:  # type: ignore[arg-type]
        b.open(live_run.url)
        b.wait("document.readyState === 'complete'", 20)
        b.eval("window.__loadedOnce = true")  # gone if the page ever reloads
        yield b


MAIN = "document.querySelector('#board .cell[data-x=\"6\"][data-y=\"11\"]')"


def test_the_page_shows_the_eval_chart_actors_and_board(browser, live_run: LiveRun) -> None:  # type: ignore[no-untyped-def]
    points = int(browser.wait("Number(document.getElementById('eval-chart').dataset.points)", 20, "eval points"))
    assert points >= 1
    assert browser.eval("document.querySelectorAll('#eval-chart canvas').length") >= 1
    assert browser.wait("document.querySelector('#eval-table tbody tr td')?.textContent.startsWith('v')", 10)
    rows = browser.wait("[...document.querySelectorAll('#actors tbody tr[data-actor]')]"
                        ".map(r => [r.dataset.actor, r.classList.contains('stale')])", 20, "actor rows")
    assert ["actor-0", False] in rows
    memory = browser.wait("document.querySelector('#actors tr[data-actor=\"actor-0\"] td.memory')?.textContent"
                          ".endsWith(' MB') && document.querySelector('#actors tr[data-actor=\"actor-0\"] td.memory')"
                          ".textContent", 20, "the actor's memory")
    assert 50 < float(memory.removesuffix(" MB")) < 8000
    disk = browser.wait("document.querySelector('#actors tr[data-actor=\"actor-0\"] td.disk')?.textContent"
                        ".endsWith(' MB') && document.querySelector('#actors tr[data-actor=\"actor-0\"] td.disk')"
                        ".textContent", 20, "the actor's spool on disk")
    assert 0 <= float(disk.removesuffix(" MB")) < 1000
    store = browser.wait("[...document.querySelectorAll('#replay-facts dd')].map(d => d.textContent)"
                         ".find(t => / MB$/.test(t))", 20, "the replay's store on disk")
    assert float(store.removesuffix(" MB")) > 0  # the store holds the episodes stored so far
    ingest = browser.wait("[...document.querySelectorAll('#replay-facts dd')].map(d => d.textContent)"
                          ".find(t => / positions\\/s$/.test(t) && parseFloat(t) > 0)", 30, "an ingest rate above 0")
    assert float(ingest.removesuffix(" positions/s")) > 0  # over the last minute, not 0 between bursts
    checkpoints = browser.wait("[...document.querySelectorAll('#headline .chip')].map(c => c.textContent)"
                               ".find(t => t.startsWith('checkpoints'))", 30, "the learner's checkpoints on disk")
    assert checkpoints.endswith(" MB on disk")
    learner = browser.wait("[...document.querySelectorAll('#headline .chip')].map(c => c.textContent)"
                           ".find(t => t.startsWith('learner') && t.includes('busy'))", 30, "the learner's duty cycle")
    assert "samples/s, busy " in learner and learner.endswith("%")
    health = browser.wait("[...document.querySelectorAll('#health li')].map(li => [li.className, li.textContent])",
                          10, "the health list")
    assert health and all(level in ("ok", "warn", "bad") for level, _ in health)
    browser.wait(f"{MAIN}?.classList.contains('b-main')", 20, "the main building at [6, 11]")
    assert browser.eval(f"{MAIN}.textContent") == "M"
    assert browser.eval("document.querySelectorAll('#board .cell').length") == 169
    assert browser.eval("document.getElementById('run').textContent") == "run dash"
    assert browser.eval("document.getElementById('conn').className") == "conn ok"
    assert not [line for line in browser.console if line.startswith(("exception", "error"))], browser.console


def test_the_eval_chart_marks_the_best_version_reads_out_on_hover_and_links_its_docs(  # type: ignore[no-untyped-def]
        browser, live_run: LiveRun) -> None:
    marked = browser.wait("document.getElementById('eval-chart').dataset.best", 20, "the best version's marker")
    version, value = marked.removeprefix("v").split()
    points = {p["version"]: p["mean_return"] for p in live_run.api("eval")["lines"][0]["points"]}
    assert points[int(version)] == float(value)  # the page polled earlier: the best of what it had then
    assert all(r < float(value) for v, r in points.items() if v < int(version))  # the first of the highest
    assert all(r <= float(value) for v, r in points.items() if v <= int(version))
    x = browser.eval("(() => { const a = charts.eval.plot.axes[0]; return [a.label, a._splits]; })()")
    steps = {round(b - a, 6) for a, b in zip(x[1], x[1][1:])}
    assert x[0] == "training minutes" and steps <= {0.25, 0.5, 1, 2, 5, 10, 15, 20, 30, 60}, x  # no 2.5-minute ticks
    assert browser.eval("charts.sims.plot.axes[0].label") == "wall-clock time"
    # the mouse over the run's newest evaluated point (a real event on the plot's overlay)
    browser.eval("(() => { const u = charts.eval.plot, r = u.over.getBoundingClientRect();"
                 " let i = u.data[1].length - 1; while (i > 0 && u.data[1][i] == null) i--;"
                 " u.over.dispatchEvent(new MouseEvent('mousemove', {clientX: r.left + u.valToPos(u.data[0][i], 'x'),"
                 " clientY: r.top + r.height / 2, bubbles: true})); })()")
    readout = browser.wait("[...document.querySelectorAll('#eval-chart .u-legend .u-series')].map(s => s.textContent)"
                           ".find(t => t.startsWith('EXPIRE (dash)') && / s$/.test(t))", 10, "a hover readout")
    assert re.search(r"\d+\.\d s$", readout), readout
    assert browser.eval("document.getElementById('docs-link').getAttribute('href')") == "/docs"
    with urllib.request.build_opener(urllib.request.ProxyHandler({})).open(live_run.url + "docs", timeout=5) as resp:
        assert resp.status == 200 and b"/api/summary" in resp.read()


def test_the_eval_chart_draws_self_play_beside_the_network_with_bands(  # type: ignore[no-untyped-def]
        browser, live_run: LiveRun) -> None:
    count = int(browser.wait("Number(document.getElementById('eval-chart').dataset.selfplay) > 0 && "
                             "Number(document.getElementById('eval-chart').dataset.selfplay)", 60, "self-play points"))
    own = live_run.api("eval")["lines"][0]
    assert len(own["selfplay"]) >= count
    store = sqlite3.connect(f"file:{live_run.config.root / 'replay' / 'replay.sqlite3'}?mode=ro", uri=True)
    try:
        stored = dict(store.execute("SELECT weights_version, COUNT(*) FROM episodes GROUP BY weights_version"))
    finally:
        store.close()
    for g in own["selfplay"]:  # counts the replay had when asked: never more than it has now
        assert 1 <= g["episodes"] <= stored[g["version"]] and g["half_width"] is not None and g["half_width"] >= 0
    assert all(p["half_width"] is not None and p["half_width"] >= 0 for p in own["points"])
    labels = browser.eval("charts.eval.plot.series.map(s => s.label)")
    assert "EXPIRE (dash): network alone" in labels and "EXPIRE (dash): self-play with search" in labels
    assert browser.eval("charts.eval.plot.hooks.drawAxes.length") == 1  # the bands, under the lines
    cells = browser.wait("[...document.querySelectorAll('#eval-table tbody tr')].map(r => "
                         "[...r.children].map(td => td.textContent))", 10, "the evaluation table")
    assert all(len(row) == 6 for row in cells) and " ± " in cells[0][2]
    # The table lists the newest versions, whose games the actor may still be playing (a tiny
    # learner publishes every two episodes): wait, bounded, for a row whose games are in.
    played = browser.wait("[...document.querySelectorAll('#eval-table tbody tr')].map(r => r.children[5].textContent)"
                          ".find(t => /^\\d+\\.\\d s \\(\\d+\\)$/.test(t))", 90, "a row with its self-play games")
    assert re.fullmatch(r"\d+\.\d s \(\d+\)", played), played  # "38.5 s (12)"


def test_the_buttons_step_through_the_episode(browser) -> None:  # type: ignore[no-untyped-def]
    browser.wait("document.getElementById('board').dataset.step !== undefined", 20, "a drawn state")
    browser.eval("document.getElementById('follow').checked = false")  # hold this episode
    states = int(browser.eval("Number(document.getElementById('scrub').max)")) + 1
    browser.eval("document.getElementById('first').click()")
    browser.wait("document.getElementById('board').dataset.step === '0'", 10, "state 0")
    browser.eval("document.getElementById('next').click()")
    browser.wait("document.getElementById('board').dataset.step === '1'", 10, "state 1 after next")
    assert browser.eval("document.querySelector('#step-info dd').textContent") == f"1 / {states - 1}"
    browser.eval("document.getElementById('prev').click()")
    browser.wait("document.getElementById('board').dataset.step === '0'", 10, "state 0 after prev")
    assert browser.eval("document.querySelectorAll('#policy .prow').length") == 10
    browser.eval("document.getElementById('play').click()")
    browser.wait(f"Number(document.getElementById('board').dataset.step) >= {min(3, states - 1)}", 15, "playing")
    browser.wait(f"document.getElementById('board').dataset.step === '{states - 1}'", 15 + states * 0.5, "the end")
    browser.wait("document.getElementById('play').textContent.endsWith('play')", 5, "play to stop at the end")
    assert browser.eval("document.getElementById('step-action').textContent").startswith("—")
    browser.eval("document.getElementById('follow').checked = true")


def test_actors_come_and_go_on_the_same_page(browser, live_run: LiveRun) -> None:  # type: ignore[no-untyped-def]
    extra = live_run.start_actor("actor-9")
    row = "document.querySelector('#actors tbody tr[data-actor=\"actor-9\"]')"
    try:
        browser.wait(f"{row} && !{row}.classList.contains('stale')", 90, "actor-9 listed as live")
    finally:
        live_run.sup.stop(extra)
    browser.wait(f"{row}?.classList.contains('stale')", STALE_S + 30, "actor-9 marked stale")
    assert "stale" in browser.eval(f"{row}.lastElementChild.textContent")
    assert browser.eval("window.__loadedOnce") is True  # the same page all along
    live = browser.eval("[...document.querySelectorAll('#actors tbody tr:not(.stale)')].map(r => r.dataset.actor)")
    assert "actor-0" in live


def test_a_screenshot_of_the_run_is_kept(browser, live_run: LiveRun) -> None:  # type: ignore[no-untyped-def]
    states = live_run.api("episode")["episode"]["states"]
    browser.eval("document.getElementById('follow').checked = false")
    browser.eval(f"window.board?.go?.({states // 2})")  # a mid-game state reads better than the empty start
    time.sleep(1.0)
    path = browser.screenshot(ARTIFACTS / "dashboard.png")
    assert path.stat().st_size > 20_000 and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for chart in ("eval", "loss", "speed", "version", "sims", "replay"):
        assert browser.eval(f"document.querySelectorAll('#{chart}-chart canvas').length") == 1, chart
    assert not [line for line in browser.console if line.startswith(("exception", "error"))], browser.console


def test_the_page_also_renders_with_plain_dump_dom(live_run: LiveRun) -> None:
    """The simplest client: `chromium --headless --dump-dom` sees the same DOM."""
    dom = dump_dom(live_run.url, budget_ms=8000)
    assert 'data-x="6" data-y="11"' in dom and 'class="cell b-main"' in dom
    assert 'data-actor="actor-0"' in dom
    assert 'id="eval-chart"' in dom and 'data-points="0"' not in dom


def test_two_runs_of_one_setting_show_their_interval_across_runs(browser, live_run: LiveRun) -> None:  # type: ignore[no-untyped-def]
    """Two seeds of a `tat compare` setting publish their evaluations on the run's router (as
    the legs of `tat compare --side-by-side` do): the page, never reloaded, shows the table
    across runs with their mean and Student's t interval, which it hides while no setting
    has two runs."""
    import zenoh

    from tat.bus.schemas import EvalResult, encode
    from tat.bus.session import Keys, make_config, put_reliable
    from tat.bus.stats import across_runs

    assert browser.eval("document.getElementById('across-table').hidden") is True
    with zenoh.open(make_config([live_run.config.endpoint], [], "client")) as session:
        for run, means in (("expire-s1", (40.0, 50.0, 54.0)), ("expire-s2", (42.0, 56.0, 58.0))):
            for version, mean in enumerate(means, 1):
                put_reliable(session, Keys(run).eval(version), encode(EvalResult(version, mean, 50, 3.0,
                                                                                  600.0 * version, 4.0)))
        cells = browser.wait("!document.getElementById('across-table').hidden && [...document.querySelectorAll("
                             "'#across-table tbody td')].map(td => td.textContent)", 20, "the table across runs")
    spread = across_runs([52.0, 57.0])  # each run's evaluations from 900 s (half of 1,800 s) on
    assert cells == ["expire", "2", f"{spread.mean:.1f} ± {spread.half_width:.1f} s", "52.0-57.0 s"]
