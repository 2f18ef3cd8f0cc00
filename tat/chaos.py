"""`tat chaos`: the whole system on loopback under a seeded schedule of faults, then its books.

It starts what `tat smoke` starts (router with access control, replay, learner, evaluator and
two actors, tiny network), waits until the loop runs, and then, at seeded random moments,
kills an actor mid-episode, an actor's tat-server, the replay, the learner, the evaluator or
the router (kill -9, each restarted by `tat run`'s keeper), freezes the learner for a while
(SIGSTOP: a slow consumer), freezes the replay for longer than the actors wait for an
acknowledgement (so they send copies, which it must drop), or freezes the router (a network
cut: every link goes silent, then comes back). Meanwhile a rogue peer with an actor's password
(`tat.rogue.RoguePeer`) sends bursts of hostile messages at seeded random moments: malformed,
oversized, past the episode cut, rewards past dt, on another actor's key, forged weights,
and other episodes under the ids of stored ones.

Progress is read from disk, not from the bus under test: the replay's SQLite store, the
actors' ledgers (`finished.ledger`, one line per episode spooled) and the learner's record of
the version it published. A fault has recovered when the part it hit makes progress again:
an episode of the killed actor's new process is stored, the replay stores a new episode, the
learner publishes a new version, the evaluator stores a new evaluation, both of the first
after a router fault.

The books, after a quiet settling time and a graceful stop of the actors: every episode an
actor finished is stored exactly once or still in its spool (lost must be 0); duplicates the
replay dropped (and there are some after a replay freeze); the published versions never went
backwards and came from one learner
identity; every actor ended on a recent version; the actors' memory stayed bounded while the
learner was frozen; no process was left running; nothing the rogue sent was stored or changed
a stored episode, took an actor to its forged version, restarted a process or showed as a
decoder's or handler's fault in a log. Written to <dir>/chaos.json.

Its schedule is `tat.chaos_schedule`'s; `tat.chaos_faults` carries it out, `tat.chaos_books`
reads the progress and `tat.chaos_report` closes the books; its command line is `tat.chaos_cli`.
"""
from __future__ import annotations

import json
import os
import signal
import threading
import time
from dataclasses import asdict
from typing import TYPE_CHECKING

from tat.bus.lifecycle import stop_on_signals
from tat.bus.session import Keys, authenticate, make_config
from tat.chaos_books import process_group
from tat.chaos_faults import POLL_S, Chaos
from tat.chaos_report import close_books, judge, print_report
from tat.chaos_schedule import ChaosConfig
from tat.rogue import RoguePeer
from tat.run import open_monitor, start_system
from tat.run_config import RunConfig
from tat.supervise import GiveUp, Keeper, RestartPolicy, Supervisor

if TYPE_CHECKING:
    import zenoh


def run_chaos(config: ChaosConfig, run: RunConfig) -> int:

    stop = stop_on_signals()
    chaos = Chaos(config, run)
    print(f"tat chaos: {run.root}; schedule (seconds after the warm-up):", flush=True)
    for f in chaos.faults:
        print(f"  {f.at_s:6.1f}  {f.kind:13} {f.target}", flush=True)
    problems: list[str] = []
    books: dict = {}
    groups: list[int] = []
    with Supervisor(run.root / "logs", grace_s=20) as sup:
        try:
            start_system(sup, run)
            session, monitor = open_monitor(run)
            chaos.verifier = monitor.verifier
            weights_sub = session.declare_subscriber(Keys(run.run).weights, chaos.on_weights)
            rogue_session = open_rogue(chaos) if config.rogue_bursts else None
            keeper = Keeper(sup, RestartPolicy(fast_s=5.0, max_fast_failures=10))
            try:
                def faults() -> None:
                    try:
                        problems.extend(chaos.run_faults(sup, keeper, monitor, stop))
                    except (RuntimeError, GiveUp) as exc:  # a warm-up that timed out, a child that keeps dying
                        problems.append(str(exc))

                worker = threading.Thread(target=faults, daemon=True)
                worker.start()
                while worker.is_alive() and not stop.is_set():
                    worker.join(POLL_S)
                worker.join(30)  # it sees `stop` within a poll: no fault after the stop begins
                if stop.is_set():
                    problems.append("interrupted")
                elif not problems or all("not recovered" in p for p in problems):
                    books = close_books(chaos, sup, monitor)
            finally:
                weights_sub.undeclare()
                monitor.close()
                session.close()
                if rogue_session is not None:
                    rogue_session.close()
        except (RuntimeError, GiveUp) as exc:
            problems.append(str(exc))
        finally:
            for child in sup.children:
                groups.append(child.proc.pid)
                if child.proc.poll() is None:
                    try:
                        os.kill(child.proc.pid, signal.SIGCONT)  # a frozen child must be able to stop
                    except ProcessLookupError:
                        pass
    time.sleep(1.0)
    left = [f"{name} (pid {pid}, group {g})" for g in groups for pid, name in process_group(g)]
    report = {"config": asdict(config), "run": str(run.root), "faults": [
        {**{k: v for k, v in asdict(f).items() if k != "baseline"}, "recovery_s": f.recovery_s} for f in chaos.faults],
        "books": books, "left_running": left, "problems": problems, "events": chaos.events}
    checks = judge(report, chaos) if books else {"the run reached its books": False}
    report["checks"] = checks
    (run.root / "chaos.json").write_text(json.dumps(report, indent=1) + "\n")
    print_report(report)
    return 0 if all(checks.values()) and not problems else 1


def open_rogue(chaos: Chaos) -> zenoh.Session:
    """The rogue's own session: actor-0 gone rogue, logged in with its password (the run is
    secure, a password per actor: what it sends on another actor's keys the router drops)."""
    import zenoh

    run, c = chaos.run, chaos.config
    rogue = run.actor_ids[0]
    config = make_config([run.endpoint], [], mode="client")
    if run.secure:
        authenticate(config, run.access.secret(rogue))
    session = zenoh.open(config)
    chaos.rogue = RoguePeer(session, Keys(run.run), chaos.books.store_path, c.rogue_bursts, c.duration_s, c.seed,
                            rogue=rogue, victim=run.actor_ids[-1], max_time=run.max_time)
    return session
