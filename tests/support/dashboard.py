"""Helpers of the dashboard tests: HTTP requests, headless Chromium, a dashboard fed by
metrics recorded on a real zenoh session.

Chromium is Debian's `chromium` (the Makefile's deps-system installs it); `CHROMIUM` overrides
the path. It runs with --headless and the flags below, which keep it off the network but for
the page it is pointed at.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tat.bus.monitor import RunMonitor
from tat.bus.schemas import Episode, EvalResult, Metrics, encode
from tat.bus.session import Keys, put_lossy, put_reliable
from tat.dashboard.board import EpisodeShelf
from tat.dashboard.data import DashboardData
from tat.dashboard.evals import EvalBoard
from tat.dashboard.files import load_static
from tat.dashboard.server import DashboardServer
from tat.dashboard.summary import Summary, VersionRecord

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-default-apps", "--disable-extensions", "--hide-scrollbars", "--mute-audio"]
ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"
_OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # loopback: never via $http_proxy


def find_chromium() -> str | None:
    for name in (os.environ.get("CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        if name and (path := shutil.which(name)):
            return path
    return None


def request(url: str, method: str = "GET", data: bytes | None = None) -> tuple[int, dict[str, str], bytes]:
    """(status, headers, body) of one request; HTTP errors are answers too."""
    req = urllib.request.Request(url, method=method, data=data)
    try:
        with _OPENER.open(req, timeout=10) as resp:
            return resp.status, dict(resp.headers), resp.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def get_json(url: str) -> Any:
    status, _, body = request(url)
    assert status == 200, (url, status, body[:300])
    return json.loads(body)


def chromium_run(url: str, *extra: str, budget_ms: int = 8000, width: int = 1480, height: int = 1300,
                 timeout: float = 90) -> subprocess.CompletedProcess:
    """One headless Chromium run on `url` with a fresh profile; its stdout is what it printed."""
    binary = find_chromium()
    assert binary, "chromium not found"
    with tempfile.TemporaryDirectory(prefix="tat-chromium-") as profile:
        argv = [binary, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
                f"--virtual-time-budget={budget_ms}", *extra, url]
        return subprocess.run(argv, capture_output=True, text=True, timeout=timeout,
                              env={**os.environ, "HOME": profile})


def dump_dom(url: str, budget_ms: int = 8000) -> str:
    """The page's DOM after `budget_ms` of virtual time (scripts ran, polls answered)."""
    proc = chromium_run(url, "--dump-dom", budget_ms=budget_ms)
    assert proc.returncode == 0 and "<html" in proc.stdout, proc.stderr[-3000:]
    return proc.stdout


def screenshot(url: str, path: Path, budget_ms: int = 8000, height: int = 1300) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    proc = chromium_run(url, f"--screenshot={path}", budget_ms=budget_ms, height=height)
    assert proc.returncode == 0 and path.exists(), proc.stderr[-3000:]
    return path


# === A dashboard over recorded metrics =============================================

def actor_values(agent: str = "expire", games: int = 2, sims: float = 420.0, episodes: int = 7,
                 version: int = 3, lag: int = 0) -> dict[str, float]:
    """An actor heartbeat's values, as tat.actor.service.ActorStats sends them."""
    return {"actor/episodes": episodes, "actor/moves": episodes * 30, "actor/simulations": 12345,
            "selfplay/sims_per_s": sims, "actor/weights_version": version, "actor/weights_lag": lag,
            "actor/games": games, "actor/spooled": 0, "actor/last_return": float("nan"),
            f"actor/agent/{agent}": 1.0, "actor/uptime_s": 75.0}


REPLAY_VALUES = {"replay/episodes": 12.0, "replay/positions": 360.0, "replay/newest_seq": 12.0,
                 "replay/window_positions": 360.0, "replay/stored": 12.0, "replay/stored_positions": 360.0,
                 "replay/rejected": 2.0, "replay/rejected/inconsistent": 2.0, "replay/duplicates": 1.0,
                 "replay/stored_per_s": 0.4, "replay/stored_positions_per_s": 12.0}


def learner_values(version: int, train_time: float) -> dict[str, float]:
    return {"losses/value": 40.0 / (1 + version), "losses/policy": 2.1 - 0.1 * version,
            "losses/total": 40.0 / (1 + version) + 2.1 - 0.1 * version, "learner/samples_per_s": 900.0,
            "learner/replay_ratio": 0.8, "learner/version": float(version), "learner/steps": 10.0 * version,
            "learner/episodes": 2.0 * version, "learner/train_time": train_time}


@dataclass
class Recorded:
    """A served dashboard and what it was fed."""

    server: DashboardServer
    data: DashboardData
    summary: Summary
    monitor: RunMonitor
    evals: EvalBoard
    keys: Keys

    @property
    def url(self) -> str:
        return self.server.url

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.evals.close()
        self.monitor.close()


def record_run(session, keys: Keys, summary: Summary, evals: int = 4,  # type: ignore[no-untyped-def]
               after_each=lambda: None) -> None:
    """Put a small run's worth of metrics and evaluations on the bus and in the summary
    (`after_each()` after each version, e.g. a dashboard refresh so that series grow)."""
    for v in range(evals + 1):
        t = 600.0 * v
        summary.record_metrics(learner_values(v, t), when=time.time() + v)
        summary.record_version(VersionRecord(v, time.time(), t, 10 * v, 2 * v))
        after_each()
        if v:
            put_reliable(session, keys.eval(v), encode(EvalResult(v, 25.5 + v, 50, 12.0, t, std_return=3.0)))
    for i, sims in enumerate((420.0, 380.0)):
        put_lossy(session, keys.metrics("actor", f"actor-{i}"),
                  encode(Metrics("actor", f"actor-{i}", actor_values(sims=sims, lag=i), time.time())))
    put_lossy(session, keys.metrics("replay", "0"), encode(Metrics("replay", "0", REPLAY_VALUES, time.time())))


def serve_recorded(session, keys: Keys, history: Path | None, episode: Episode | None,  # type: ignore[no-untyped-def]
                   agent: str = "expire") -> Recorded:
    """A dashboard on a free loopback port over `session` (a peer: its own puts reach it)."""
    summary = Summary()
    monitor = RunMonitor(session, keys)
    evals = EvalBoard(keys.run, agent, history).listen(session)
    shelf = EpisodeShelf()
    if episode is not None:
        shelf.put(1, episode)
    data = DashboardData(keys.run, agent, summary, monitor, evals, shelf)
    server = DashboardServer(("127.0.0.1", 0), data, load_static())
    threading.Thread(target=server.serve_forever, daemon=True).start()
    record_run(session, keys, summary, after_each=data.refresh)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        data.refresh()
        if evals.count(keys.run) >= 4 and len(monitor.components("actor")) >= 2 and monitor.components("replay"):
            break
        time.sleep(0.05)
    data.refresh()  # what arrived after the last refresh of the loop
    return Recorded(server, data, summary, monitor, evals, keys)
