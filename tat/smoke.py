"""`tat smoke`: a tiny `tat run` for at most a few minutes, which passes only if the loop
really closed: episodes stored, two weights versions published and used by every actor, an
evaluation published, and the learner's dashboard answered (what `make test` runs)."""
from __future__ import annotations

import json
import tempfile
import time
import urllib.request
from dataclasses import dataclass, replace
from pathlib import Path

from tat.bus.monitor import RunMonitor
from tat.run import dashboard_url, open_monitor, report_dead, start_system
from tat.run_config import RunConfig
from tat.supervise import Supervisor, free_port

SMOKE = RunConfig(agent="expire", actors=2, games=2, nodes=8, network="tiny", run="smoke",
                  publish_every=5, episodes_per_update=2, eval_episodes=4, eval_every=1, max_time=60.0, seed=1,
                  secure=True)

PROGRESS_EVERY_S = 10.0


@dataclass
class SmokeVerdict:
    checks: dict[str, bool]
    details: list[str]

    @property
    def passed(self) -> bool:
        return all(self.checks.values())

    def progress(self, elapsed_s: float) -> str:
        """The line `tat smoke` prints while it waits: how many checks pass and which it waits for."""
        waiting = [name for name, ok in self.checks.items() if not ok]
        return (f"tat smoke: {elapsed_s:.0f} s, {len(self.checks) - len(waiting)} of {len(self.checks)} checks pass"
                + (f"; waiting until {', '.join(waiting)}" if waiting else ""))


def dashboard_answers(address: str, run: str) -> bool:
    """True if the dashboard's /api/summary answers for `run`."""
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    try:
        with opener.open(dashboard_url(address, "api/summary"), timeout=2) as resp:
            return resp.status == 200 and json.loads(resp.read()).get("run") == run
    except (OSError, ValueError):
        return False


def judge(monitor: RunMonitor, actors: int, dashboard: str | None = None, run: str = "",
          reanalyse: bool = False) -> SmokeVerdict:
    stored = monitor.value("replay", "replay/episodes")
    versions = monitor.versions()
    playing = {i: s.metrics.values.get("actor/weights_version", -1) for i, s in monitor.components("actor").items()}
    evals = monitor.evals()
    checks = {
        "episodes were stored": stored >= 1,
        "two or more weights versions were published": len(versions) >= 2,
        "every actor played with a new version": len(playing) >= actors and all(v >= 1 for v in playing.values()),
        "an evaluation was published": bool(evals),
    }
    if dashboard:
        checks["the dashboard answered"] = dashboard_answers(dashboard, run)
    reanalysed = monitor.value("replay", "replay/reanalysed")
    if reanalyse:
        checks["the replay took reanalysed targets"] = reanalysed >= 1
    details = [f"episodes stored: {stored:.0f}", f"reanalysed positions taken: {reanalysed:.0f}",
               f"weights versions seen: {versions}",
               f"actors' weights versions: {playing}",
               f"evaluations: {[(e.version, round(e.mean_return, 2)) for e in evals]}"]
    return SmokeVerdict(checks, details)


def smoke(c: RunConfig, timeout_s: float) -> int:
    directory = Path(tempfile.mkdtemp(prefix="tat-smoke-")) if c.directory is None else c.directory
    c = replace(c, directory=directory, port=free_port(), dashboard=f"127.0.0.1:{free_port()}")
    began = time.monotonic()
    verdict: SmokeVerdict | None = None
    problem = None
    with Supervisor(c.root / "logs", grace_s=20) as sup:
        try:
            start_system(sup, c)
            session, monitor = open_monitor(c)
            try:
                said = began
                while time.monotonic() - began < timeout_s:
                    problem = report_dead(sup)
                    verdict = judge(monitor, c.actors, c.dashboard, c.run, reanalyse=c.reanalyse > 0)
                    if problem or verdict.passed:
                        break
                    if time.monotonic() - said >= PROGRESS_EVERY_S:
                        said = time.monotonic()
                        print(verdict.progress(said - began), flush=True)
                    time.sleep(1.0)
            finally:
                monitor.close()
                session.close()
        except RuntimeError as exc:
            problem = str(exc)
    print(f"tat smoke: {time.monotonic() - began:.0f} s, logs in {c.root / 'logs'}")
    for line in verdict.details if verdict else []:
        print(f"  {line}")
    for name, ok in (verdict.checks.items() if verdict else []):
        print(f"  [{'ok' if ok else 'FAILED'}] {name}")
    if problem:
        print(f"  [FAILED] {problem}")
    if verdict is None or not verdict.passed or problem:
        print("tat smoke: FAILED" + ("" if problem or verdict is None else f" within {timeout_s:.0f} s"))
        return 1
    print("tat smoke: passed")
    return 0
