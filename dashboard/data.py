"""What the dashboard shows: bounded, JSON-ready snapshots, prepared off the training thread.

    data = DashboardData(run="r", agent="expire", summary=service.summary, monitor=monitor,
                         evals=EvalBoard(...), shelf=EpisodeShelf(), episodes=EpisodeSource(client))
    collector = Collector(data).start()     # data.refresh() every second, in its own thread
    data.section("actors")                  # the newest snapshot of one API section (a dict)

Sources: the learner's `Summary` (its metrics and published versions; two short lock holds
per refresh), a `RunMonitor` (actor, replay and evaluator metrics of this run from the bus),
an `EvalBoard` (`tat.dashboard.evals`) and the newest finished episode
(`tat.dashboard.board`). A refresh appends to `Series` only when a source has news,
so memory is bounded by the series' capacity however long the run goes; HTTP threads only
read what the last refresh built (and downsample series to the points they are asked for).
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from tat.bus.monitor import STALE_S, RunMonitor, Seen
from tat.bus.runfiles import RunFiles
from tat.bus.schemas import AGENTS
from tat.bus.session import DEFAULT_RUN
from tat.bus.stats import BASELINES
from tat.dashboard.board import EpisodeShelf, EpisodeSource
from tat.dashboard.bottleneck import BottleneckWatch
from tat.dashboard.evals import EvalBoard, EvalPoint, SelfPlayPoint
from tat.dashboard.series import Series, downsample, finite
from tat.dashboard.summary import Summary

log = logging.getLogger(__name__)

FORGET_S = 600.0
"""Actors silent for longer leave the table (they are counted as gone)."""
MAX_ACTOR_ROWS = 200
LEARNER_SERIES = ("losses/value", "losses/policy", "losses/q", "losses/total", "learner/samples_per_s",
                  "learner/replay_ratio", "learner/version")
REPLAY_SERIES = ("replay/positions", "replay/stored_positions_per_s", "replay/episodes")
LEARNER_QUIET_S = 120.0
"""No learner metrics for this long is worth a warning (it reports every 5 s)."""
SELFPLAY_EVERY_S = 10.0
"""Seconds between asks for the self-play returns per version (`tat.replay.returns`)."""
LAG_WARN = 5
"""Versions an actor may trail the newest before it is flagged."""


class DashboardData:
    """The snapshots behind every API section, rebuilt by `refresh()` (see the module doc)."""

    def __init__(self, run: str, agent: str, summary: Summary, monitor: RunMonitor, evals: EvalBoard,
                 shelf: EpisodeShelf | None = None, episodes: EpisodeSource | None = None,
                 learner_id: str = "0", episode_every: float = 5.0, clock: Callable[[], float] = time.time) -> None:
        self.run, self.agent, self.learner_id = run, agent, learner_id
        self.summary, self.monitor, self.evals = summary, monitor, evals
        self.shelf = shelf or EpisodeShelf()
        self.episodes = episodes
        self.episode_every = episode_every
        self.clock = clock
        self.started = clock()
        self._lock = threading.Lock()
        self._sections: dict[str, dict[str, Any]] = {}
        self._learner = {name: Series() for name in LEARNER_SERIES}
        self._versions = Series()
        self._newest_version = -1
        self._learner_updated = 0.0
        self._bottleneck = BottleneckWatch()
        self._replay = {name: Series() for name in REPLAY_SERIES}
        self._replay_seen = 0.0
        self._actor_sims = Series()
        self._actors_seen = 0.0
        self._next_episode = 0.0
        self._next_selfplay = 0.0
        self._version_times: dict[int, float] = {}
        """Version -> training seconds, of the versions this learner published."""
        self.refreshes = 0
        self.errors = 0

    # --- reading (any thread) ---------------------------------------------------------

    def section(self, name: str, points: int = 600) -> dict[str, Any]:
        """The newest snapshot of `name` (summary, eval, learner, actors, replay)."""
        if name == "eval":
            return self.evals.snapshot(points)
        with self._lock:
            doc = dict(self._sections.get(name) or {})
            series = doc.pop("_series", {})
        if series:
            doc["series"] = {k: s.points(points) for k, s in series.items()}
        return doc

    # --- refreshing (the collector's thread) ------------------------------------------

    def refresh(self) -> None:
        """Read every source once and rebuild the snapshots."""
        now = self.clock()
        learner = self._refresh_learner()
        actors = self._refresh_actors(now)
        replay = self._refresh_replay(now)
        replay_up = any(not r["stale"] for r in replay["replays"])
        if self.episodes is not None and replay_up and now >= self._next_episode:  # no query while it is away
            self._next_episode = now + self.episode_every
            self._refresh_episode(replay)
        if self.episodes is not None and replay_up and now >= self._next_selfplay:
            self._next_selfplay = now + SELFPLAY_EVERY_S
            self._refresh_selfplay()
        self.evals.save()
        summary = self._summary(now, learner, actors, replay)
        with self._lock:
            self._sections.update(summary=summary, learner=learner, actors=actors, replay=replay)
        self.refreshes += 1

    def _refresh_learner(self) -> dict[str, Any]:
        metrics, updated = self.summary.latest()
        hours = metrics.get("learner/train_time", 0.0) / 3600.0
        if updated > self._learner_updated:
            self._learner_updated = updated
            self._bottleneck.add(metrics, updated)
            for name, points in self._learner.items():
                if name in metrics:
                    points.add(hours, metrics[name])
        for record in self.summary.versions_since(self._newest_version):
            self._versions.add(record.train_time / 3600.0, record.version)
            self._version_times[record.version] = record.train_time
            self._newest_version = record.version
        series = {k: _Frozen(s) for k, s in self._learner.items() if len(s)}
        series["versions"] = _Frozen(self._versions)
        return {"id": self.learner_id, "agent": self.agent, "updated": updated or None, "x": "train_hours",
                "latest": {k: finite(v) for k, v in sorted(metrics.items())},
                "newest_version": self._newest_version, "_series": series,
                "bottleneck": self._bottleneck.verdict(metrics.get("learner/replay_ratio_target"))}

    def _refresh_actors(self, now: float) -> dict[str, Any]:
        seen = self.monitor.components("actor")
        newest = self._newest_version
        rows = [actor_row(i, s, newest, now) for i, s in seen.items() if now - s.received < FORGET_S]
        rows.sort(key=lambda r: (r["stale"], r["id"]))
        live = [r for r in rows if not r["stale"]]
        total = {"live": len(live), "stale": len(rows) - len(live), "gone": len(seen) - len(rows),
                 "games": sum(r["games"] or 0 for r in live), "episodes": sum(r["episodes"] or 0 for r in rows),
                 "sims_per_s": finite(sum(r["sims_per_s"] or 0.0 for r in live))}
        newest_beat = max((s.received for s in seen.values()), default=0.0)
        if newest_beat > self._actors_seen:
            self._actors_seen = newest_beat
            self._actor_sims.add(now, total["sims_per_s"] or 0.0)
        return {"actors": rows[:MAX_ACTOR_ROWS], "total": total, "newest_version": newest,
                "stale_after_s": STALE_S, "forget_after_s": FORGET_S, "x": "unix_time",
                "_series": {"selfplay/sims_per_s": _Frozen(self._actor_sims)}}

    def _refresh_replay(self, now: float) -> dict[str, Any]:
        seen = self.monitor.components("replay")
        live = {i: s for i, s in seen.items() if now - s.received < STALE_S}
        values: dict[str, float] = {}
        for s in live.values():
            for k, v in s.metrics.values.items():
                values[k] = values.get(k, 0.0) + v
        newest = max((s.received for s in seen.values()), default=0.0)
        if newest > self._replay_seen and live:
            self._replay_seen = newest
            for name, series in self._replay.items():
                series.add(now, values.get(name, 0.0))
        prefix = "replay/rejected/"
        rejected = {k[len(prefix):]: int(v) for k, v in sorted(values.items()) if k.startswith(prefix)}
        counters = 0.0 if live else None  # counters a live replay has not needed yet are 0
        latest = {name: finite(values.get(f"replay/{name}")) for name in
                  ("episodes", "positions", "window_positions", "newest_seq", "stored_per_s", "stored_positions_per_s",
                   "store_failing")}
        latest.update({name: finite(values.get(f"replay/{name}", counters)) for name in
                       ("duplicates", "rejected", "bad_queries")})
        latest["disk_mb"] = finite(values.get("process/disk_mb"))
        return {"latest": latest, "rejected": rejected, "x": "unix_time",
                "replays": [{"id": i, "last_seen_s": finite(now - s.received, 3), "stale": now - s.received >= STALE_S}
                            for i, s in sorted(seen.items())],
                "_series": {k: _Frozen(s) for k, s in self._replay.items()}}

    def _refresh_episode(self, replay: dict[str, Any]) -> None:
        assert self.episodes is not None  # refresh() calls this only with an episode source
        hint = replay["latest"].get("newest_seq")
        try:
            if self.shelf.refresh(self.episodes, None if hint is None else int(hint)):
                log.debug("dashboard: newest episode is now %s", self.shelf.ids()[-1])
        except Exception as exc:  # the replay may be away; the board keeps what it has
            log.debug("dashboard: no episode from the replay: %s", exc)

    def _refresh_selfplay(self) -> None:
        """The replay's self-play returns per version, placed at each version's training time
        (this learner's record, else the evaluation's: a restarted learner knows only its own)."""
        assert self.episodes is not None
        try:
            rows = self.episodes.client.returns()
        except Exception as exc:  # the replay may be away; the chart keeps what it has
            log.debug("dashboard: no self-play returns from the replay: %s", exc)
            return
        times = {**self.evals.train_times(self.run), **self._version_times}
        self.evals.set_selfplay([SelfPlayPoint(int(v), times[int(v)], int(n), float(m), float(sd))
                                 for v, n, m, sd in zip(rows.versions, rows.episodes, rows.mean, rows.std)
                                 if int(v) in times])

    def _summary(self, now: float, learner: dict, actors: dict, replay: dict) -> dict[str, Any]:
        m = learner["latest"]
        ev = self.evals.latest(self.run)
        evaluators = self.monitor.components("eval")
        return {
            "run": self.run, "agent": self.agent, "learner": self.learner_id, "now": now, "started": self.started,
            "learner_state": {"version": learner["newest_version"], "steps": m.get("learner/steps"),
                              "episodes": m.get("learner/episodes"), "train_time_s": m.get("learner/train_time"),
                              "samples_per_s": m.get("learner/samples_per_s"),
                              "busy_fraction": m.get("learner/busy_fraction"), "disk_mb": m.get("process/disk_mb"),
                              "updated": learner["updated"]},
            "actors": actors["total"],
            "replay": {k: replay["latest"][k] for k in ("episodes", "positions", "stored_positions_per_s")},
            "eval": {"count": self.evals.count(self.run),
                     "latest": None if ev is None else {"version": ev.version, "mean_return": finite(ev.mean_return),
                                                        "train_hours": finite(ev.train_time / 3600.0)}},
            "episode": next(iter(self.shelf.ids()[-1:]), None),
            "bottleneck": learner["bottleneck"],
            "health": health(now, learner, actors, replay, self.started,
                             evaluation=eval_health(ev, self.evals.best(self.run), learner["newest_version"],
                                                    evaluation_every(evaluators), self.run)
                             + evaluator_health(now, evaluators)),
            "dashboard": {"refreshes": self.refreshes, "errors": self.errors},
        }


class _Frozen:
    """A copy of a Series' points, taken under the refresh, downsampled on request."""

    def __init__(self, series: Series) -> None:
        self.xs, self.ys = list(series.xs), list(series.ys)

    def points(self, n: int) -> list:
        return downsample(self.xs, self.ys, n)


def actor_row(actor_id: str, seen: Seen, newest_version: int, now: float) -> dict[str, Any]:
    """One row of the actors table from the actor's latest heartbeat."""
    v = seen.metrics.values
    version = v.get("actor/weights_version")
    lag = v.get("actor/weights_lag")
    if version is not None and version >= 0 and newest_version >= 0:
        lag = max(0.0, newest_version - version)  # behind the learner's newest, not the newest it heard of
    age = now - seen.received
    kinds = [a for a in AGENTS if v.get(f"actor/agent/{a}") == 1.0]

    def num(name: str) -> int | None:
        x = finite(v.get(name))
        return None if x is None else int(x)
    return {"id": actor_id, "agent": kinds[0] if kinds else None, "games": num("actor/games"),
            "sims_per_s": finite(v.get("selfplay/sims_per_s"), 4), "episodes": num("actor/episodes"),
            "moves": num("actor/moves"), "weights_version": num("actor/weights_version"),
            "weights_lag": None if lag is None else int(lag), "last_return": finite(v.get("actor/last_return"), 4),
            "spooled": num("actor/spooled"), "weights_refused": num("actor/weights_refused"),
            "weights_invalid": num("actor/weights_invalid"),
            "memory_mb": finite(v.get("process/rss_mb"), 4), "disk_mb": finite(v.get("process/disk_mb"), 4),
            "uptime_s": finite(v.get("actor/uptime_s"), 4),
            "last_seen_s": finite(age, 3), "stale": age >= STALE_S}


EVAL_BEHIND = 10
"""Versions the newest evaluation may trail the learner's newest before the evaluator counts as silent."""
FAR_BELOW_BEST = 0.7
"""The latest evaluation below this fraction of the best (30% or more under it) is worth a warning."""


def eval_health(latest: EvalPoint | None, best: EvalPoint | None, newest_version: int,
                every: int = 1, run: str = DEFAULT_RUN) -> list[tuple[int, str]]:
    """Warnings about the policy itself, from the newest and the best evaluation (EvalPoints);
    `every`: the evaluator scores every every-th version only (`tat eval --every`); `run`
    names the run in the command a warning suggests."""
    out: list[tuple[int, str]] = []
    behind = EVAL_BEHIND * max(1, every)
    if latest is None:
        if newest_version >= behind:
            out.append((1, f"no evaluation yet, the learner is at v{newest_version}: is the evaluator running?"))
        return out
    if newest_version - latest.version > behind:
        out.append((1, f"evaluator behind or silent: newest evaluation v{latest.version}, "
                       f"learner at v{newest_version}"))
    if all(latest.mean_return < value for _, value in BASELINES):
        out.append((1, f"latest evaluation (v{latest.version}) {latest.mean_return:.1f} s is below the "
                       + " and the ".join(f"{name} ({value:g} s)" for name, value in BASELINES) + " baselines"))
    if best is not None and best.version != latest.version and latest.mean_return < FAR_BELOW_BEST * best.mean_return:
        out.append((1, f"latest evaluation (v{latest.version}) {latest.mean_return:.1f} s is 30% or more below "
                       f"the best, {best.mean_return:.1f} s at v{best.version} (the evaluator kept it: "
                       f"`{export_command(run)}` writes it as a model)"))
    return out


def export_command(run: str) -> str:
    """The `tat export` of a run's best version, as pasted after `tat run --run <run>` (the run
    in runs/<run>: the learner does not know another --dir)."""
    flags = RunFiles(run).options()
    return f"tat export {flags + ' ' if flags else ''}--version best --out exported-{run}"


EVAL_QUIET_S = 120.0
"""Seconds without the evaluator's Metrics (a heartbeat every 10 s, one per evaluation) before it counts as silent."""


def evaluation_every(evaluators: dict[str, Seen]) -> int:
    """The largest `--every` an evaluator reports (1 before any has): how far apart its versions are."""
    return max((int(s.metrics.values.get("eval/every") or 1) for s in evaluators.values()), default=1)


def evaluator_health(now: float, evaluators: dict[str, Seen]) -> list[tuple[int, str]]:
    """Warnings from the evaluators' own Metrics: silent, refusing or receiving invalid weights."""
    out: list[tuple[int, str]] = []
    for name, seen in sorted(evaluators.items()):
        v, age = seen.metrics.values, now - seen.received
        if age > EVAL_QUIET_S:
            out.append((1, f"evaluator {name} silent for {age:.0f} s"))
            continue
        if (v.get("eval/weights_refused") or 0) > 0:
            out.append((1, f"evaluator {name} refused {v['eval/weights_refused']:.0f} weights from another learner "
                           "identity (a second learner on this run?)"))
        if (v.get("eval/weights_invalid") or 0) > 0:
            out.append((1, f"evaluator {name} received {v['eval/weights_invalid']:.0f} invalid weights (bad checksum "
                           "or schema; see its log)"))
    return out


def health(now: float, learner: dict, actors: dict, replay: dict, started: float,
           evaluation: list[tuple[int, str]] = ()) -> list[dict[str, str]]:  # type: ignore[assignment]
    """What a person should look at: [{"level": "ok"|"warn"|"bad", "text": ...}], worst first."""
    out: list[tuple[int, str]] = list(evaluation)
    warm = now - started > 60.0  # right after start, silence is normal
    updated = learner["updated"]
    if updated and now - updated > LEARNER_QUIET_S:
        out.append((2, f"learner silent for {now - updated:.0f} s"))
    losses = {k: v for k, v in learner["latest"].items() if k.startswith("losses/")}
    if any(v is None for v in losses.values()):
        out.append((2, "a loss is NaN or infinite: " + ", ".join(k for k, v in losses.items() if v is None)))
    bound = learner.get("bottleneck")
    if bound and bound["level"] == "warn":
        out.append((1, bound["text"]))
    t = actors["total"]
    if t["live"] == 0 and (warm or t["stale"]):
        out.append((2, f"no live actor ({t['stale']} stale)"))
    elif t["stale"]:
        out.append((1, f"{t['stale']} stale actor(s)"))
    lagging = [r["id"] for r in actors["actors"] if not r["stale"] and (r["weights_lag"] or 0) > LAG_WARN]
    if lagging:
        out.append((1, f"{len(lagging)} actor(s) more than {LAG_WARN} versions behind: {', '.join(lagging[:5])}"))
    refusing = [r["id"] for r in actors["actors"] if not r["stale"] and (r.get("weights_refused") or 0) > 0]
    if refusing:
        out.append((1, f"{len(refusing)} actor(s) refused weights from another learner identity (a second learner "
                       f"on this run?): {', '.join(refusing[:5])}"))
    corrupt = [r["id"] for r in actors["actors"] if not r["stale"] and (r.get("weights_invalid") or 0) > 0]
    if corrupt:
        out.append((1, f"{len(corrupt)} actor(s) received invalid weights (bad checksum or schema; see their logs): "
                       f"{', '.join(corrupt[:5])}"))
    if not any(not r["stale"] for r in replay["replays"]) and (warm or replay["replays"]):
        out.append((2, "no replay metrics in the last 30 s"))
    if replay["latest"].get("store_failing"):
        out.append((2, "the replay cannot write its store (disk full or read-only?): nothing is acknowledged, "
                       "actors keep their episodes and will pause when their spools fill"))
    rejected = replay["latest"].get("rejected")
    if rejected:
        out.append((1, f"{rejected:.0f} episodes rejected: "
                       + ", ".join(f"{k} {v}" for k, v in replay["rejected"].items())))
    out.sort(key=lambda item: -item[0])
    levels = ("ok", "warn", "bad")
    return [{"level": levels[lvl], "text": text} for lvl, text in out] or [{"level": "ok", "text": "healthy"}]


class Collector:
    """Calls `data.refresh()` every `interval` seconds in a daemon thread until `close()`."""

    def __init__(self, data: DashboardData, interval: float = 1.0) -> None:
        self.data, self.interval = data, interval
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="dashboard-collector", daemon=True)
        self._last_warning = 0.0

    def start(self) -> Collector:
        self._thread.start()
        return self

    def _loop(self) -> None:
        while True:
            try:
                self.data.refresh()
            except Exception:  # a dashboard must never take the learner down
                self.data.errors += 1
                if time.monotonic() - self._last_warning > 60:
                    self._last_warning = time.monotonic()
                    log.warning("dashboard refresh failed", exc_info=True)
            if self._stop.wait(self.interval):
                return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
