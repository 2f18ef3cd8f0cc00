"""The distributed training loop, whole (issue "The distributed training loop").

A router, the replay, the learner (tiny network), the evaluator and two actors of two
games each, every one a `tat` process on loopback (`tat.run.start_system`). While it runs:

1. the loop closes: episodes are stored, the learner publishes versions, both actors play
   with a new one, the evaluator reports a number for two versions or more;
2. a malformed and an oversized message on a trajectory key are rejected, counted
   (replay/rejected/<reason>) and logged, and episodes keep being stored;
3. kill -9 of the replay, a restart on the same store: the spools drain while the actors run;
4. the learner stopped by SIGTERM, then killed -9 after a periodic checkpoint: each time it
   comes back at its last checkpoint's version, not at zero;
5. at the end (actors stopped by SIGTERM): for every actor and boot, the ids in the store
   and in its spool together are exactly <actor>.<boot>.1 .. n, and none is stored twice.

`pytest -s tests/test_system.py` prints what happened.
"""
from __future__ import annotations

import re
import signal
import sqlite3
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from tat.bus.schemas import Weights, decode
from tat.bus.session import Keys, authenticate, make_config, payload_of, reliable_publisher
from tat.bus.wire import MAX_PAYLOAD
from tat.evaluator.results import ResultStore
from tat.learner import checkpoint
from tat.replay.store import FILENAME
from tat.run import open_monitor, start_system
from tat.run_config import RunConfig
from tat.supervise import Child, Supervisor, free_port, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

WAIT = 90.0
"""Seconds any one condition may take (TensorFlow imports on two busy cores)."""
ACTORS = ("actor-0", "actor-1")


def say(text: str) -> None:
    print(f"  [system] {text}", flush=True)


class System:
    """The run's processes by name (the current one after a restart) and what the bus shows."""

    def __init__(self, sup: Supervisor, c: RunConfig, session: zenoh.Session, monitor: Any) -> None:
        self.sup, self.c, self.session, self.monitor = sup, c, session, monitor
        self.procs: dict[str, Child] = {ch.name: ch for ch in sup.children}
        self.keys = Keys(c.run)
        self._lock = threading.Lock()
        self.published: list[tuple[float, int]] = []
        """(arrival time, version) of every Weights message seen on the bus."""
        self._sub = session.declare_subscriber(self.keys.weights, self._on_weights)

    def _on_weights(self, sample: zenoh.Sample) -> None:
        version = decode(payload_of(sample), Weights).version
        with self._lock:
            self.published.append((time.time(), version))

    def versions_since(self, t: float) -> list[int]:
        with self._lock:
            return [v for at, v in self.published if at >= t]

    # --- processes ----------------------------------------------------------------------

    def check_alive(self) -> None:
        for child in self.procs.values():
            if not child.alive and child.proc.returncode not in (0, -signal.SIGKILL):
                raise AssertionError(f"{child.name} exited with {child.proc.returncode}:\n{child.tail(40)}")

    def wait(self, condition: Callable[[], Any], what: str, timeout: float = WAIT) -> Any:
        """Poll `condition` until truthy; fails if it takes too long or a process died."""
        return wait_for(condition, timeout, what, poll_s=0.2, check=self.check_alive)

    def restart(self, name: str, *extra: str) -> Child:
        """Start `name` again with its arguments (and `extra`), logging to the same file."""
        old = self.procs[name]
        assert not old.alive
        self.procs[name] = self.sup.start(name, *old.argv[3:], *extra)  # argv: python -m tat.cli ...
        return self.procs[name]

    def log(self, name: str, offset: int = 0) -> str:
        return self.procs[name].log_path.read_text(errors="replace")[offset:]

    def log_size(self, name: str) -> int:
        return len(self.log(name))

    # --- the stores -------------------------------------------------------------------

    def sql(self, query: str, *params: Any) -> list[tuple]:
        path = self.c.root / "replay" / FILENAME
        if not path.exists():
            return []
        try:
            with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=10) as db:
                return db.execute(query, params).fetchall()
        except sqlite3.OperationalError as exc:
            if "no such table" in str(exc):  # the replay has created the file, not its schema yet
                return []
            raise

    def stored(self) -> int:
        rows = self.sql("SELECT COUNT(*) FROM episodes")
        return rows[0][0] if rows else 0

    def stored_ids(self, actor: str) -> list[str]:
        return [r[0] for r in self.sql("SELECT id FROM episodes WHERE actor = ?", actor)]

    def spooled(self, actor: str) -> set[str]:
        return {p.name[: -len(".episode")] for p in (self.c.root / "spool" / actor).glob("*.episode")}

    def replay_metric(self, name: str) -> float:
        seen = self.monitor.components("replay").get("0")
        return seen.metrics.values.get(name, 0.0) if seen else 0.0

    def close(self) -> None:
        self._sub.undeclare()


# === The phases ========================================================================

def the_loop_closes(s: System) -> None:
    def closed() -> bool:
        heartbeats = s.monitor.components("actor")
        playing = [heartbeats[a].metrics.values.get("actor/weights_version", -1) if a in heartbeats else -1
                   for a in ACTORS]
        return (s.stored() >= 4 and len(set(s.versions_since(0))) >= 2 and min(playing) >= 1
                and len(s.monitor.evals()) >= 2)
    t0 = time.monotonic()
    s.wait(closed, "episodes stored, 2 versions, both actors on a new one, 2 evaluations", timeout=150)
    by_actor = dict(s.sql("SELECT actor, MAX(weights_version) FROM episodes GROUP BY actor"))
    assert set(by_actor) == set(ACTORS) and min(by_actor.values()) >= 1, by_actor
    results = ResultStore(s.c.root / "eval", readonly=True)
    try:
        evaluated = [(r.version, round(r.mean_return, 2)) for r in results.records(s.c.run)]
    finally:
        results.close()
    assert len(evaluated) >= 2
    say(f"loop closed after {time.monotonic() - t0:.0f} s: {s.stored()} episodes stored, versions published "
        f"{sorted(set(s.versions_since(0)))[:3]}..{max(s.versions_since(0))}, newest version in each actor's "
        f"stored episodes {by_actor}")
    say(f"evaluations stored (version, mean return s): {evaluated}; on the bus: "
        f"{[(e.version, round(e.mean_return, 2)) for e in s.monitor.evals()]}")


def bad_messages_are_rejected(s: System) -> None:
    """An actor gone bad (logged in with actor-0's password: the run is secure) sends garbage
    and a payload past the limit on its own key; the replay counts both and goes on."""
    config = make_config([s.c.endpoint], [], mode="client")
    authenticate(config, s.c.access.secret(ACTORS[0]))
    with zenoh.open(config) as rogue:
        publisher = reliable_publisher(rogue, s.keys.trajectory(ACTORS[0]))
        try:
            publisher.put(b"\xc1 not msgpack at all")
            publisher.put(b"\0" * (MAX_PAYLOAD + 1))
        finally:
            publisher.undeclare()
    s.wait(lambda: s.replay_metric("replay/rejected/not_msgpack") >= 1
           and s.replay_metric("replay/rejected/oversized") >= 1, "replay/rejected/<reason> in the metrics")
    before = s.stored()
    s.wait(lambda: s.stored() >= before + 2, "episodes stored after the bad messages")
    log = s.log("replay")
    assert "rejected message #1 for not_msgpack" in log and "rejected message #1 for oversized" in log
    say(f"bad messages: replay/rejected/not_msgpack = {s.replay_metric('replay/rejected/not_msgpack'):.0f}, "
        f"replay/rejected/oversized = {s.replay_metric('replay/rejected/oversized'):.0f} "
        f"({MAX_PAYLOAD + 1:,} bytes); stored {before} -> {s.stored()} after")


def all_spooled(s: System) -> set[str]:
    return set().union(*map(s.spooled, ACTORS))


def the_replay_survives_kill_9(s: System) -> None:
    replay = s.procs["replay"]
    replay.proc.send_signal(signal.SIGKILL)
    replay.proc.wait(10)
    killed, at_kill = time.monotonic(), s.stored()
    s.wait(lambda: len(all_spooled(s)) >= 3, "episodes to pile up in the spools while the replay is down")
    spooled = all_spooled(s)
    s.restart("replay")
    t0 = time.monotonic()

    def drained() -> bool:
        stored = set(s.stored_ids(ACTORS[0])) | set(s.stored_ids(ACTORS[1]))
        return not all_spooled(s) & spooled and spooled <= stored
    s.wait(drained, "the spooled episodes to be stored and acknowledged", timeout=60)
    assert all(s.procs[a].alive for a in ACTORS)  # drained by acks while the actors run
    say(f"replay kill -9 with {at_kill} episodes stored; {t0 - killed:.1f} s later {len(spooled)} episodes were "
        f"waiting in the actors' spools; after the restart all of them were stored and their spool files deleted "
        f"within {time.monotonic() - t0:.1f} s (actors resend after 10 s); {s.stored()} stored now")


PUBLISHED = re.compile(r"published weights v(\d+)")
RESUMED = re.compile(r"resumed from (\S+): version (\d+)")
CHECKPOINT = re.compile(r"checkpoint (\S+) \(version (\d+)")


def first_published_after(s: System, offset: int, since: float) -> tuple[int, int]:
    """(first version in the learner's log after `offset`, first version on the bus after `since`)."""
    logged = s.wait(lambda: PUBLISHED.search(s.log("learner", offset)), "the restarted learner to publish")
    s.wait(lambda: s.versions_since(since), "the restarted learner's weights on the bus")
    return int(logged.group(1)), s.versions_since(since)[0]


def the_learner_resumes(s: System) -> None:
    # SIGTERM: it checkpoints on the way out.
    offset = s.log_size("learner")
    assert s.sup.stop(s.procs["learner"]) == 0
    stopped = CHECKPOINT.findall(s.log("learner", offset))
    assert stopped, s.log("learner", offset)
    version = int(stopped[-1][1])
    assert version >= 1
    offset, t0 = s.log_size("learner"), time.time()
    s.restart("learner", "--checkpoint-every", "1")
    logged, on_bus = first_published_after(s, offset, t0)
    resumed = RESUMED.search(s.log("learner", offset))
    assert resumed and int(resumed.group(2)) == version == logged == on_bus, (version, logged, on_bus)
    say(f"learner SIGTERM at v{version} (checkpoint {Path(stopped[-1][0]).name}); restarted, it published "
        f"v{on_bus} first")
    # kill -9 after a periodic checkpoint newer than that one.
    def newer() -> int:
        found = [int(v) for _, v in CHECKPOINT.findall(s.log("learner", offset))]
        return max(found, default=0) > version
    s.wait(newer, "a periodic checkpoint newer than the restart's version")
    learner = s.procs["learner"]
    learner.proc.send_signal(signal.SIGKILL)
    learner.proc.wait(10)
    reached = max(s.versions_since(t0))
    path, ckpt = checkpoint.load_latest(s.c.root / "learner")
    saved = int(ckpt.meta["progress"]["version"])
    # The record is written before each put: never behind the bus, and one ahead of what the
    # bus saw when the kill came between the two.
    recorded = checkpoint.published_version(s.c.root / "learner")
    offset, t1 = s.log_size("learner"), time.time()
    s.restart("learner")
    logged, on_bus = first_published_after(s, offset, t1)
    # Versions up to `recorded` went out after that checkpoint: the restart numbers on above them.
    assert version < saved and reached <= recorded and logged == on_bus and \
        on_bus == (recorded + 1 if recorded > saved else saved), (version, saved, reached, recorded, logged, on_bus)
    s.wait(lambda: max(s.versions_since(t1)) > saved, "training to go on after the restart")
    say(f"learner kill -9 after publishing v{reached}; newest checkpoint {path.name} holds v{saved}; restarted, "
        f"it published v{on_bus} first, then up to v{max(s.versions_since(t1))} "
        f"({max(0, reached - saved)} versions of training were lost with the kill, not their numbers)")


STOPPED = re.compile(r"actor (\S+) stopped: boot (\w+) finished (\d+) episodes")


def every_episode_is_stored_once(s: System) -> None:
    for a in ACTORS:
        assert s.sup.stop(s.procs[a]) == 0, s.procs[a].tail(40)
    assert s.sup.stop(s.procs["replay"]) == 0  # everything it had is committed
    total, distinct = s.sql("SELECT COUNT(*), COUNT(DISTINCT id) FROM episodes")[0]
    assert total == distinct, f"{total - distinct} ids stored twice"
    for a in ACTORS:
        boots = [(boot, int(n)) for actor, boot, n in STOPPED.findall(s.log(a)) if actor == a]
        assert boots and all(n > 0 for _, n in boots), s.procs[a].tail(40)
        expected = {f"{a}.{boot}.{i}" for boot, n in boots for i in range(1, n + 1)}
        stored, spooled = set(s.stored_ids(a)), s.spooled(a)
        assert stored | spooled == expected, (sorted(expected - stored - spooled)[:5],
                                              sorted((stored | spooled) - expected)[:5])
        say(f"{a}: boots {boots}: {len(expected)} episodes finished = {len(stored)} in the store + "
            f"{len(spooled - stored)} only in the spool ({len(stored & spooled)} in both: acks in flight)")
    say(f"store: {total} rows, {distinct} distinct ids")


# === The test ==========================================================================

def test_the_loop_closes_and_survives_crashes_and_bad_input(tmp_path: Path) -> None:
    c = RunConfig(agent="expire", actors=len(ACTORS), games=2, nodes=8, network="tiny", run="system",
                  directory=tmp_path, port=free_port(), schedule="thesis", episodes_per_update=2, eval_episodes=4,
                  eval_every=1, max_time=60.0, seed=1, dashboard=f"127.0.0.1:{free_port()}")
    began = time.monotonic()
    with Supervisor(c.root / "logs", grace_s=20) as sup:
        start_system(sup, c)
        session, monitor = open_monitor(c)
        s = System(sup, c, session, monitor)
        try:
            the_loop_closes(s)
            bad_messages_are_rejected(s)
            the_replay_survives_kill_9(s)
            the_learner_resumes(s)
            every_episode_is_stored_once(s)
        finally:
            s.close()
            monitor.close()
            session.close()
    say(f"{time.monotonic() - began:.0f} s in all; logs in {c.root / 'logs'}")
