"""`Chaos`: a `tat chaos` run's schedule carried out on the running system. Each fault is
injected once its target is ready, a freeze let go after its time, and its recovery waited for
(`Chaos.run_faults`); the rogue's bursts go out meanwhile, and the versions published, the
actors' memory and the copies the replay dropped are watched for the books."""
from __future__ import annotations

import math
import os
import signal
import threading
import time
from typing import TYPE_CHECKING

from tat.bus.lifecycle import rss_mb
from tat.bus.monitor import RunMonitor
from tat.bus.schemas import SchemaError, Weights, decode
from tat.bus.session import payload_of
from tat.chaos_books import Books, process_group
from tat.chaos_schedule import ChaosConfig, Fault, freeze_s, schedule
from tat.rogue import RoguePeer
from tat.run_config import RunConfig
from tat.supervise import Keeper, Supervisor, wait_for

if TYPE_CHECKING:
    import zenoh

    from tat.bus.signing import Verifier

POLL_S = 0.5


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
