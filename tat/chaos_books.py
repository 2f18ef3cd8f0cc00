"""What the system under `tat chaos` has done, read from its files, not from the bus under test
(`Books`: the replay's store, the actors' ledgers and spools, the evaluator's store, the
learner's published version), and the processes of a process group, from /proc."""
from __future__ import annotations

import sqlite3
from pathlib import Path

from tat.actor.spool import LEDGER, SUFFIX
from tat.evaluator.results import FILENAME as EVALS_FILENAME
from tat.learner.checkpoint import published_version
from tat.run_config import RunConfig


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
