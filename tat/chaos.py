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
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import sqlite3
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

from tat.actor.spool import LEDGER, SUFFIX
from tat.bus.lifecycle import rss_mb, stop_on_signals
from tat.bus.monitor import RunMonitor
from tat.bus.schemas import MAX_VERSION, SchemaError, Weights, decode
from tat.bus.session import Keys, authenticate, make_config, payload_of
from tat.evaluator.results import FILENAME as EVALS_FILENAME
from tat.learner.checkpoint import published_version
from tat.rogue import RoguePeer
from tat.run import open_monitor, start_system
from tat.run_config import RunConfig
from tat.smoke import SMOKE
from tat.supervise import GiveUp, Keeper, RestartPolicy, Supervisor, free_port, wait_for

if TYPE_CHECKING:
    import zenoh

    from tat.bus.signing import Verifier

KINDS = ("kill-actor", "kill-server", "kill-replay", "kill-learner", "kill-evaluator", "kill-router", "stall-learner",
         "stall-replay", "cut-router")
"""Every fault the schedule draws from; each appears at least once when there are enough faults."""

TARGETS = {"kill-replay": "replay", "stall-replay": "replay", "kill-evaluator": "eval", "kill-router": "router",
           "cut-router": "router"}
"""The child a fault hits, by kind (the actors' are drawn; the learner's is the rest)."""


def freeze_s(config: ChaosConfig, kind: str) -> float | None:
    """How long a freeze (SIGSTOP, then SIGCONT) holds its target; None for a kill."""
    return {"stall-learner": config.stall_s, "cut-router": config.cut_s,
            "stall-replay": config.replay_stall_s}.get(kind)


POLL_S = 0.5


@dataclass(frozen=True)
class ChaosConfig:
    seed: int = 1
    """Seeds the schedule (which faults, when, on which actor) and the system."""
    faults: int = 14
    duration_s: float = 600.0
    """Seconds over which the faults are spread, after the warm-up."""
    min_gap_s: float = 20.0
    """At least this long between two faults."""
    stall_s: float = 20.0
    """How long the learner stays frozen (stall-learner)."""
    cut_s: float = 30.0
    """How long the router stays frozen (cut-router)."""
    replay_stall_s: float = 8.0
    """How long the replay stays frozen (stall-replay): less than the sessions' 10 s lease, so
    its session lives on and what was sent to it waits, and more than the run's resend time
    (`CHAOS_RUN.resend_after`), so the actors send again what it has not acknowledged: copies
    it must drop."""
    settle_s: float = 60.0
    """Quiet time after the last fault before the books are closed."""
    recovery_timeout_s: float = 180.0
    """A fault not recovered from within this long fails the run."""
    warmup_timeout_s: float = 180.0
    rogue_bursts: int = 20
    """Bursts of hostile messages a rogue peer with an actor's password sends at seeded random
    moments over the duration (`tat.rogue.RoguePeer`); 0: no rogue."""

    def __post_init__(self) -> None:
        if self.faults < 1:
            raise ValueError(f"--faults must be at least 1, not {self.faults}")
        if self.min_gap_s <= 0 or self.duration_s < self.min_gap_s * (self.faults - 1):
            raise ValueError(f"--duration {self.duration_s:g} s cannot hold {self.faults} faults "
                             f"{self.min_gap_s:g} s apart")
        if self.rogue_bursts < 0:
            raise ValueError(f"--rogue must be >= 0, not {self.rogue_bursts}")
        for name in ("stall_s", "cut_s", "replay_stall_s", "settle_s", "recovery_timeout_s", "warmup_timeout_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"--{name.removesuffix('_s').replace('_', '-')} must be > 0")


@dataclass
class Fault:
    at_s: float
    """Seconds after the warm-up."""
    kind: str
    target: str
    """The child it hits (actor-0, replay, …)."""
    injected_s: float | None = None
    resumed_s: float | None = None
    """For a freeze: when it was let go (recovery counts from here)."""
    recovered_s: float | None = None
    resendable: int | None = None
    """stall-replay: episodes the actors finished while the replay was frozen early enough to
    be sent again before it was let go (so copies must follow)."""
    copies: int | None = None
    """stall-replay: copies the replay dropped from its freeze until the next fault (or the books)."""
    note: str = ""
    baseline: dict = field(default_factory=dict)

    @property
    def injected(self) -> float:
        """When it was injected (asked only of injected faults)."""
        assert self.injected_s is not None, f"{self.kind} {self.target} was not injected"
        return self.injected_s

    @property
    def recovery_s(self) -> float | None:
        start = self.resumed_s if self.resumed_s is not None else self.injected_s
        return None if self.recovered_s is None or start is None else self.recovered_s - start


def schedule(config: ChaosConfig, actors: list[str]) -> list[Fault]:
    """The seeded faults: every kind once (as far as `faults` allows), the rest drawn at random,
    in random order, at random moments at least `min_gap_s` apart."""
    rng = random.Random(config.seed)
    if config.faults <= len(KINDS):
        kinds = rng.sample(KINDS, config.faults)
    else:
        kinds = list(KINDS) + [rng.choice(KINDS) for _ in range(config.faults - len(KINDS))]
    rng.shuffle(kinds)
    spare = config.duration_s - config.min_gap_s * (config.faults - 1)
    offsets = sorted(rng.uniform(0, spare) for _ in range(config.faults))
    faults = []
    for i, (kind, offset) in enumerate(zip(kinds, offsets)):
        target = TARGETS.get(kind, "learner")
        if kind in ("kill-actor", "kill-server"):
            target = rng.choice(actors)
        faults.append(Fault(round(offset + i * config.min_gap_s, 1), kind, target))
    return faults


# === Reading progress from disk =======================================================

class Books:
    """What the system has done, read from its files (the bus is what is under test)."""

    def __init__(self, run: RunConfig, actors: list[str]) -> None:
        self.run, self.actors = run, actors
        self.store_path = run.root / "replay" / "replay.sqlite3"
        self.checkpoints = run.root / "learner"
        self.evals_path = run.root / "eval" / EVALS_FILENAME

    def stored_ids(self) -> list[str]:
        if not self.store_path.exists():
            return []
        try:
            db = sqlite3.connect(f"file:{self.store_path}?mode=ro", uri=True, timeout=5)
            try:
                return [r[0] for r in db.execute("SELECT id FROM episodes")]
            finally:
                db.close()
        except sqlite3.Error:
            return []  # created but not initialised yet, or busy beyond the timeout: next poll

    def stored(self) -> int:
        return len(self.stored_ids())

    def finished_total(self) -> int:
        """Episodes every actor's ledger names."""
        return sum(len(self.finished(actor)) for actor in self.actors)

    def evaluated(self) -> int:
        """Evaluations the evaluator has stored (`evaluator.results`)."""
        if not self.evals_path.exists():
            return 0
        try:
            db = sqlite3.connect(f"file:{self.evals_path}?mode=ro", uri=True, timeout=5)
            try:
                return int(db.execute("SELECT COUNT(*) FROM evals").fetchone()[0])
            finally:
                db.close()
        except sqlite3.Error:
            return 0

    def finished(self, actor: str) -> list[str]:
        """The actor's ledger, read from outside (a `Spool` would clean up its half-written
        files, which belong to the live actor)."""
        try:
            return (self.run.root / "spool" / actor / LEDGER).read_text().split()
        except FileNotFoundError:
            return []

    def spooled(self, actor: str) -> set[str]:
        """Ids still waiting in the actor's spool for an acknowledgement."""
        return {p.name[: -len(SUFFIX)] for p in (self.run.root / "spool" / actor).glob("*" + SUFFIX)}

    def boots(self, actor: str, ids: list[str]) -> set[str]:
        """The boot tokens (one per process start) among an actor's episode ids."""
        prefix = actor + "."
        return {i.split(".")[-2] for i in ids if i.startswith(prefix)}

    def published(self) -> int:
        return published_version(self.checkpoints) if self.checkpoints.exists() else -1


def process_group(pgid: int) -> list[tuple[int, str]]:
    """(pid, command name) of every process in a process group."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1: stat.rindex(")")]
        fields_after = stat[stat.rindex(")") + 2:].split()
        if int(fields_after[2]) == pgid:  # state, ppid, pgrp
            found.append((int(entry.name), name))
    return found


# === The run ==========================================================================

class Chaos:
    def __init__(self, config: ChaosConfig, run: RunConfig) -> None:
        self.config, self.run = config, run
        self.actors = run.actor_ids
        self.books = Books(run, self.actors)
        self.faults = schedule(config, self.actors)
        self.events: list[str] = []
        self.versions: list[tuple[float, str, int, int]] = []
        """(seconds, learner identity, boot, version) of every weights message seen."""
        self.published: list[tuple[float, int]] = []
        """(seconds, the learner's published-version record) at every change."""
        self.rss: dict[str, list[tuple[float, float, bool]]] = {a: [] for a in self.actors}
        """actor -> (seconds, RSS MB, learner frozen?) samples."""
        self.duplicates = 0.0
        self._replay_dups = (0.0, 0.0)  # (sum over finished replay lives, current life's count)
        self._lock = threading.Lock()
        self.began = time.monotonic()
        self.verifier: Verifier | None = None
        """The run's public key, once the system has started: weights not signed by the
        learner are no version of the books."""
        self.rogue: RoguePeer | None = None
        """The rogue peer, once the system has started (with `rogue_bursts`)."""

    def now(self) -> float:
        return time.monotonic() - self.began

    def say(self, text: str) -> None:
        line = f"{self.now():7.1f} s  {text}"
        self.events.append(line)
        print(line, flush=True)

    # --- watching ---------------------------------------------------------------------

    def on_weights(self, sample: zenoh.Sample) -> None:
        try:
            w = decode(payload_of(sample), Weights)
        except SchemaError:
            return
        if self.verifier is not None and not self.verifier.verify(w):
            return
        with self._lock:
            self.versions.append((self.now(), w.learner, w.boot, w.version))
        if self.rogue is not None:
            self.rogue.learner, self.rogue.fingerprint = w.learner, w.fingerprint  # what it forges

    def watch(self, sup: Supervisor, monitor: RunMonitor, frozen: set[str]) -> None:
        version = self.books.published()
        if not self.published or self.published[-1][1] != version:
            self.published.append((self.now(), version))
        for child in sup.children:
            if child.name in self.rss and child.alive:
                mb = rss_mb(child.proc.pid)
                if math.isfinite(mb):
                    self.rss[child.name].append((self.now(), mb, "learner" in frozen))
        dups = monitor.value("replay", "replay/duplicates", -1.0)
        done, current = self._replay_dups
        if dups >= 0:
            if dups < current:  # a new replay life counts from 0
                done += current
            self._replay_dups = (done, dups)
        self.duplicates = sum(self._replay_dups)

    # --- faults -----------------------------------------------------------------------

    def inject(self, fault: Fault, sup: Supervisor) -> None:
        child = next(c for c in sup.children if c.name == fault.target)
        ids = self.books.stored_ids()
        self.count_copies()  # the previous freeze's copies end here
        fault.baseline = {"stored": len(ids), "published": self.books.published(), "evaluated": self.books.evaluated(),
                          "duplicates": self.duplicates, "finished": self.books.finished_total()}
        if fault.kind in ("kill-actor", "kill-server"):
            fault.baseline["boots"] = sorted(self.books.boots(fault.target, self.books.finished(fault.target)))
        if fault.kind == "kill-server":
            servers = [pid for pid, name in process_group(child.proc.pid) if name == "tat-server"]
            if not servers:
                fault.note = "no tat-server found; killed the actor instead (not counted as kill-server)"
                os.kill(child.proc.pid, signal.SIGKILL)
            else:
                os.kill(servers[0], signal.SIGKILL)
        elif fault.kind.startswith("kill-"):
            os.kill(child.proc.pid, signal.SIGKILL)
        else:  # a freeze: stall-learner, stall-replay, cut-router
            os.kill(child.proc.pid, signal.SIGSTOP)
        fault.injected_s = self.now()
        self.say(f"{fault.kind} {fault.target} (pid {child.proc.pid})")

    def count_copies(self) -> None:
        """Close the count of every replay freeze still open: the copies dropped since it began."""
        for fault in self.faults:
            if fault.kind == "stall-replay" and fault.injected_s is not None and fault.copies is None:
                fault.copies = int(self.duplicates - fault.baseline["duplicates"])

    def note_resendable(self, fault: Fault) -> None:
        """Once a frozen replay has been silent for the actors' resend time short of its
        release, what they finished meanwhile will be sent twice."""
        resend = self.run.resend_after
        if fault.kind == "stall-replay" and fault.resendable is None and \
                self.now() - fault.injected >= self.config.replay_stall_s - resend:
            fault.resendable = self.books.finished_total() - fault.baseline["finished"]

    def resume(self, fault: Fault, sup: Supervisor) -> None:
        child = next(c for c in sup.children if c.name == fault.target)
        os.kill(child.proc.pid, signal.SIGCONT)
        fault.resumed_s = self.now()
        fault.baseline["published"] = self.books.published()
        fault.baseline["stored"] = self.books.stored()
        self.say(f"{fault.kind} {fault.target}: let go after {fault.resumed_s - fault.injected:.0f} s")

    @staticmethod
    def ready(fault: Fault, sup: Supervisor, frozen: set[str], overdue: bool = False) -> bool:
        """A fault waits while its target is frozen, down or only just restarted, and a
        kill-server until its actor has a tat-server again (a loaded machine can take tens of
        seconds to restart an actor killed just before); once `overdue` (by the recovery
        timeout) only for a running, unfrozen target, and a kill-server then says in its note
        that it found no server."""
        child = next(c for c in sup.children if c.name == fault.target)
        if fault.target in frozen or not child.alive:
            return False
        if overdue:
            return True
        if time.monotonic() - child.started < 3.0:
            return False
        return fault.kind != "kill-server" or any(name == "tat-server" for _, name in process_group(child.proc.pid))

    def recovered(self, fault: Fault) -> bool:
        b = fault.baseline
        if fault.kind in ("kill-actor", "kill-server"):
            boots = self.books.boots(fault.target, self.books.stored_ids())
            return bool(boots - set(b["boots"]))
        if fault.kind in ("kill-replay", "stall-replay"):
            return self.books.stored() > b["stored"]
        if fault.kind == "kill-evaluator":
            return self.books.evaluated() > b["evaluated"]
        if fault.kind in ("kill-learner", "stall-learner"):
            return self.books.published() > b["published"]
        return self.books.stored() > b["stored"] and self.books.published() > b["published"]  # the router

    # --- the whole run ----------------------------------------------------------------

    def run_faults(self, sup: Supervisor, keeper: Keeper, monitor: RunMonitor,
                   stop: threading.Event) -> list[str]:
        """Warm up, inject, wait for recoveries and settle (or until `stop`); the problems found."""
        c = self.config
        problems: list[str] = []
        wait_for(lambda: self.books.stored() >= 2 and self.books.published() >= 1 or bool(sup.dead()),
                 c.warmup_timeout_s, "the loop to run (episodes stored, a version published)", poll_s=POLL_S)
        if sup.dead():
            return [f"{sup.dead()[0].name} died during the warm-up:\n{sup.dead()[0].tail()}"]
        self.say(f"the loop runs: {self.books.stored()} episodes stored, version {self.books.published()}; "
                 f"{len(self.faults)} faults over {c.duration_s:.0f} s (seed {c.seed})")
        start = self.now()
        pending = list(self.faults)
        frozen: set[str] = set()
        open_faults: list[Fault] = []
        last_fault_end = None
        while not stop.is_set():
            for event in keeper.check():
                self.say(event)
            self.watch(sup, monitor, frozen)
            t = self.now() - start
            if self.rogue is not None and self.rogue.due(t):
                self.rogue.send_burst()
            if pending and t >= pending[0].at_s and \
                    self.ready(pending[0], sup, frozen, overdue=t - pending[0].at_s > c.recovery_timeout_s):
                fault = pending.pop(0)
                self.inject(fault, sup)
                open_faults.append(fault)
                if freeze_s(c, fault.kind) is not None:
                    frozen.add(fault.target)
            for fault in open_faults:
                self.note_resendable(fault)
                hold = freeze_s(c, fault.kind)
                if hold is not None and fault.target in frozen and fault.resumed_s is None \
                        and self.now() - fault.injected >= hold:
                    self.resume(fault, sup)
                    frozen.discard(fault.target)
            for fault in list(open_faults):
                if freeze_s(c, fault.kind) is not None and fault.resumed_s is None:
                    continue
                if self.recovered(fault):
                    fault.recovered_s = self.now()
                    open_faults.remove(fault)
                    self.say(f"{fault.kind} {fault.target}: recovered in {fault.recovery_s:.1f} s")
                elif self.now() - (fault.resumed_s if fault.resumed_s is not None else fault.injected) \
                        > c.recovery_timeout_s:
                    open_faults.remove(fault)
                    problems.append(f"{fault.kind} {fault.target}: not recovered within {c.recovery_timeout_s:.0f} s")
                    self.say(problems[-1])
            if not pending and not open_faults:
                last_fault_end = last_fault_end or self.now()
                if self.now() - last_fault_end >= c.settle_s:
                    self.count_copies()
                    break
            time.sleep(POLL_S)
        return problems


def close_books(chaos: Chaos, sup: Supervisor, monitor: RunMonitor) -> dict:
    """Versions and actors first (while running), then stop the actors gracefully and count."""
    books, c = chaos.books, chaos.config
    latest = books.published()
    floor = max((v for t, v in chaos.published if t <= chaos.now() - 15.0), default=0)
    playing = {i: int(s.metrics.values.get("actor/weights_version", -1))
               for i, s in monitor.components("actor").items() if s.age_s < 15.0}
    for child in [ch for ch in sup.children if ch.name in chaos.actors]:
        sup.stop(child)  # SIGTERM: the actor says what it spooled and exits
    time.sleep(1.0)
    finished = {a: books.finished(a) for a in chaos.actors}
    spooled = {a: books.spooled(a) for a in chaos.actors}
    stored_list = books.stored_ids()
    stored = set(stored_list)
    every = [i for ids in finished.values() for i in ids]
    lost = sorted(set(every) - stored - set().union(*spooled.values()))
    with chaos._lock:
        versions = list(chaos.versions)
    identities = sorted({ident for _, ident, _, _ in versions})
    backwards = [(a, b) for (_, i1, _, a), (_, i2, _, b) in zip(versions, versions[1:]) if i1 == i2 and b < a]
    record_backwards = [(a, b) for (_, a), (_, b) in zip(chaos.published, chaos.published[1:]) if b < a]
    memory = {}
    for actor, samples in chaos.rss.items():
        calm = [mb for _, mb, frozen in samples if not frozen]
        stalled = [mb for _, mb, frozen in samples if frozen]
        memory[actor] = {"max_mb": round(max(calm + stalled, default=0.0), 1),
                         "max_calm_mb": round(max(calm, default=0.0), 1),
                         "max_while_learner_frozen_mb": round(max(stalled, default=0.0), 1)}
    return {
        "episodes_finished": len(every), "episodes_stored": len(stored_list),
        "stored_from_the_ledgers": len(set(every) & stored), "still_spooled": sum(map(len, spooled.values())),
        "lost": len(lost), "lost_ids": lost[:20], "stored_twice": len(stored_list) - len(stored),
        "duplicates_dropped_by_the_replay": int(chaos.duplicates),
        "ledger_repeats": len(every) - len(set(every)),
        "versions_published": latest, "weights_messages_seen": len(versions), "learner_identities": identities,
        "learner_starts": max((boot for _, _, boot, _ in versions), default=0),
        "versions_backwards": backwards + record_backwards,
        "recent_version_floor": floor, "actors_playing": playing, "memory": memory,
        "min_gap_s": c.min_gap_s, "rogue": rogue_books(chaos, sup, stored_list),
    }


def rogue_books(chaos: Chaos, sup: Supervisor, stored: list[str]) -> dict:
    """What the rogue sent and what came of it: nothing of it stored, every id it squatted
    still holding its contents, no restart that no fault explains, no decoder's or handler's
    fault in any log."""
    rogue = chaos.rogue
    if rogue is None:
        return {}
    faults = Counter(f.target for f in chaos.faults if f.injected_s is not None)
    router_faults = faults["router"]
    unexplained = {c.name: c.restarts for c in sup.children
                   if c.restarts > faults[c.name] + router_faults + (1 if c.name == "learner" else 0)}
    faulted = [str(log) for log in sorted(chaos.run.root.glob("logs/*.log"))
               if any(tag in log.read_text(errors="replace") for tag in ("decoder_fault", "handler_fault"))]
    return {"sent": dict(rogue.sent), "bursts_left": len(rogue.moments), "squatted": len(rogue.squatted),
            "squatted_altered": rogue.altered(), "rogue_episodes_stored": sum(".rogue." in i for i in stored),
            "restarts_no_fault_explains": unexplained, "logs_with_faults": faulted}


def judge(report: dict, chaos: Chaos) -> dict[str, bool]:
    b = report["books"]
    kinds_done = {f["kind"] for f in report["faults"] if f["injected_s"] is not None and not f["note"]}
    memory_ok = all(m["max_while_learner_frozen_mb"] <= 1.25 * m["max_calm_mb"] + 64
                    for m in b["memory"].values() if m["max_while_learner_frozen_mb"])
    return {
        "every fault was injected as planned": all(f["injected_s"] is not None and not f["note"]
                                                   for f in report["faults"]),
        "every fault was recovered from": all(f["recovered_s"] is not None for f in report["faults"]),
        "every kind of fault was injected": kinds_done == set(KINDS) or len(report["faults"]) < len(KINDS),
        "no episode was lost": b["lost"] == 0 and b["episodes_finished"] > 0,
        "no episode was stored twice": b["stored_twice"] == 0,
        "the replay dropped the copies each freeze provoked": all(
            f["copies"] is not None and f["copies"] > 0 for f in report["faults"]
            if f["kind"] == "stall-replay" and f["resendable"]),
        "versions never went backwards": not b["versions_backwards"],
        "one learner identity": len(b["learner_identities"]) == 1,
        "every actor ended on a recent version": len(b["actors_playing"]) == len(chaos.actors) and all(
            v >= b["recent_version_floor"] for v in b["actors_playing"].values()),
        "actors' memory stayed bounded while the learner was frozen": memory_ok,
        "no process was left running": not report["left_running"],
        **({} if not b.get("rogue") else {
            "nothing the rogue sent was stored, and no id it squatted changed":
                b["rogue"]["rogue_episodes_stored"] == 0 and not b["rogue"]["squatted_altered"],
            "no restart was caused by a message": not b["rogue"]["restarts_no_fault_explains"],
            "no decoder or handler fault was logged": not b["rogue"]["logs_with_faults"],
            "no actor took the forged version": all(v < MAX_VERSION for v in b["actors_playing"].values())}),
    }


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


def print_report(report: dict) -> None:
    print("\nfaults:")
    for f in report["faults"]:
        rec = "not recovered" if f["recovery_s"] is None else f"recovered in {f['recovery_s']:.1f} s"
        copies = f" ({f['resendable']} episodes finished early in the freeze; the replay dropped {f['copies']} " \
            "copies)" if f["kind"] == "stall-replay" and f["resendable"] is not None else ""
        print(f"  {f['kind']:13} {f['target']:8} at {f['injected_s'] or 0:6.1f} s: {rec}{copies} {f['note']}")
    b = report["books"]
    if b:
        print(f"books: {b['episodes_finished']} episodes finished, {b['stored_from_the_ledgers']} of them stored, "
              f"{b['still_spooled']} still spooled, lost {b['lost']}; {b['episodes_stored']} stored in all, "
              f"stored twice {b['stored_twice']}, duplicates dropped by the replay "
              f"{b['duplicates_dropped_by_the_replay']}")
        print(f"versions: {b['versions_published']} published by {len(b['learner_identities'])} learner identity "
              f"over {b['learner_starts']} starts, backwards {len(b['versions_backwards'])}; actors on "
              f"{b['actors_playing']} (recent: >= {b['recent_version_floor']})")
        print("memory: " + ", ".join(f"{a} max {m['max_calm_mb']:.0f} MB, {m['max_while_learner_frozen_mb']:.0f} MB "
                                     "while the learner was frozen" for a, m in b["memory"].items()))
        rogue = b.get("rogue") or {}
        if rogue:
            print(f"rogue: sent {sum(rogue['sent'].values())} messages "
                  f"({', '.join(f'{k} {v}' for k, v in sorted(rogue['sent'].items()))}); "
                  f"{rogue['rogue_episodes_stored']} of its episodes stored, {len(rogue['squatted_altered'])} of the "
                  f"{rogue['squatted']} ids it squatted changed, restarts no fault explains: "
                  f"{rogue['restarts_no_fault_explains'] or 'none'}")
    print(f"left running: {report['left_running'] or 'nothing'}")
    for problem in report["problems"]:
        print(f"  [FAILED] {problem}")
    for name, ok in report["checks"].items():
        print(f"  [{'ok' if ok else 'FAILED'}] {name}")
    print(f"tat chaos: {'passed' if all(report['checks'].values()) and not report['problems'] else 'FAILED'}")


# === CLI ==============================================================================

CHAOS_RUN = replace(SMOKE, run="chaos", eval_episodes=2, secure=True, resend_after=3.0)
"""The smoke run, with access control, and actors that resend after 3 s instead of 10 (see
`ChaosConfig.replay_stall_s`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    d = ChaosConfig()
    p = subparsers.add_parser("chaos", help="the whole system under a seeded schedule of faults, then its books",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=d.seed, help="seeds the schedule and the system (default %(default)s)")
    p.add_argument("--faults", type=int, default=d.faults, help="faults to inject (default %(default)s)")
    p.add_argument("--duration", type=float, default=d.duration_s, metavar="S",
                   help="seconds to spread them over, after the warm-up (default %(default)s)")
    p.add_argument("--min-gap", type=float, default=d.min_gap_s, metavar="S",
                   help="at least this long between two faults (default %(default)s)")
    p.add_argument("--stall", type=float, default=d.stall_s, metavar="S",
                   help="how long the learner stays frozen (default %(default)s)")
    p.add_argument("--cut", type=float, default=d.cut_s, metavar="S",
                   help="how long the router stays frozen (default %(default)s)")
    p.add_argument("--replay-stall", type=float, default=d.replay_stall_s, metavar="S",
                   help="how long the replay stays frozen (default %(default)s; keep it between the actors' "
                        f"resend time, {CHAOS_RUN.resend_after:g} s, and the sessions' 10 s lease)")
    p.add_argument("--settle", type=float, default=d.settle_s, metavar="S",
                   help="quiet seconds after the last fault before the books (default %(default)s)")
    p.add_argument("--rogue", type=int, default=d.rogue_bursts, metavar="N",
                   help="bursts of hostile messages a rogue peer with an actor's password sends meanwhile "
                        "(default %(default)s; 0: none)")
    p.add_argument("--dir", type=Path, default=None, help="where the run lives (default: a new temporary folder)")
    p.set_defaults(func=_chaos)


def _chaos(args: argparse.Namespace) -> int:
    try:
        config = ChaosConfig(seed=args.seed, faults=args.faults, duration_s=args.duration, min_gap_s=args.min_gap,
                             stall_s=args.stall, cut_s=args.cut,
                             replay_stall_s=args.replay_stall, settle_s=args.settle, rogue_bursts=args.rogue)
    except ValueError as exc:
        print(f"tat chaos: {exc}", file=sys.stderr)
        return 2
    directory = args.dir or Path(tempfile.mkdtemp(prefix="tat-chaos-"))
    run = replace(CHAOS_RUN, directory=directory, port=free_port(), dashboard=f"127.0.0.1:{free_port()}",
                  seed=args.seed)
    return run_chaos(config, run)

