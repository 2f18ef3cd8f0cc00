"""Durability: every file a restart reads is replaced whole by `write_atomically`, so a crash
or a power cut leaves its old content or its new one, never a torn or empty one.

    the helper        a failed fsync or rename leaves the target as it was and no temporary
                      file; the file, then the folder, are fsynced (the rename is on disk too)
    the source        an `ast` walk: no code but the helper renames files, each file a restart
                      reads is written through it, and every other write is listed with why
                      a restart never reads it (a new write must take one side or the other)
    the checkpoints   the learner's published version and identity through the real code:
                      a write cut short keeps the old value, an empty file is a clear error
"""
from __future__ import annotations

import ast
import errno
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tat.actor.spool import Spool
from tat.bus.lifecycle import TMP_PREFIX, write_atomically
from tat.learner import checkpoint
from tat.learner.checkpoint import (
    IDENTITY_FILE,
    PUBLISHED_FILE,
    CheckpointError,
    published_version,
    record_published,
    start_identity,
)

pytestmark = pytest.mark.timeout(60)

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ["actor", "bench", "bus", "dashboard", "deploy", "evaluator", "learner", "net", "replay", "sim/python", "tat"]
"""The project's Python outside tests/ (docs/runs/ holds the scripts of past runs, kept as they ran)."""


class Crash(Exception):
    """The stand-in for a power cut: raised from inside the write."""


def temporaries(folder: Path) -> list[Path]:
    return sorted(folder.glob(TMP_PREFIX + "*"))


# === The helper ======================================================================

def test_writes_bytes_and_text_and_replaces_whole(tmp_path: Path) -> None:
    target = tmp_path / "new" / "state.json"  # the folder is made
    write_atomically(target, b"\x00old")
    assert target.read_bytes() == b"\x00old"
    write_atomically(target, "nouveau ✓\n")
    assert target.read_text() == "nouveau ✓\n" and temporaries(target.parent) == []


def test_mode_is_exact_and_a_secret_is_never_readable_by_others(tmp_path: Path, monkeypatch) -> None:
    target = tmp_path / "users"
    target.write_text("old")
    target.chmod(0o644)
    modes = []
    real_fsync = os.fsync

    def watch(fd: int) -> None:
        modes.append(stat.S_IMODE(os.fstat(fd).st_mode))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", watch)
    write_atomically(target, "role:pw\n", mode=0o600)
    assert stat.S_IMODE(target.stat().st_mode) == 0o600 and modes[0] == 0o600
    write_atomically(target, "role:pw\n", mode=0o644)  # for containers
    assert stat.S_IMODE(target.stat().st_mode) == 0o644


@pytest.mark.parametrize("fails", ["fsync", "replace", "encode"])
def test_a_write_cut_short_leaves_the_old_file_and_no_temporary(tmp_path: Path, monkeypatch, fails: str) -> None:
    target = tmp_path / PUBLISHED_FILE
    write_atomically(target, "7\n")

    def crash(*_args: object) -> None:
        raise Crash(fails)

    if fails != "encode":  # text that cannot be encoded fails inside the write itself
        monkeypatch.setattr(os, fails, crash)
    with pytest.raises((Crash, UnicodeEncodeError)):
        write_atomically(target, "8\n" * 1000 + ("\ud800" if fails == "encode" else ""))
    monkeypatch.undo()
    assert target.read_text() == "7\n"
    assert temporaries(tmp_path) == [], "a failed write must remove its temporary file"


def test_the_file_then_the_rename_are_fsynced(tmp_path: Path, monkeypatch) -> None:
    """The data is synced before the rename and the folder after it: without the folder's
    fsync, a power cut can undo the rename and leave the old file (or none) behind."""
    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(src: str | Path, dst: str | Path) -> None:
        events.append(("replace", str(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    target = tmp_path / "run.json"
    write_atomically(target, "{}\n")
    kinds = [kind for kind, _ in events]
    assert kinds == ["fsync", "replace", "fsync"], events
    assert Path(events[0][1]).name.startswith(TMP_PREFIX + "run.json")  # the temporary, in the same folder
    assert Path(events[0][1]).parent == tmp_path
    assert events[1][1] == str(target) and events[2][1] == str(tmp_path)


def test_the_spool_keeps_its_semantics_through_the_helper(tmp_path: Path, monkeypatch) -> None:
    """An episode is durable before it is published (the replay's ack deletes it), and a full
    disk still raises ENOSPC (the sender waits for room) leaving nothing half-written."""
    spool = Spool(tmp_path)
    synced: list[str] = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.readlink(f"/proc/self/fd/{fd}")), real_fsync(fd)))
    spool.write("a.b.0", b"episode")
    assert synced[-1] == str(tmp_path) and spool.read("a.b.0") == b"episode"

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError) as caught:
        spool.write("a.b.1", b"episode")
    assert caught.value.errno == errno.ENOSPC
    monkeypatch.undo()
    assert spool.ids() == ["a.b.0"] and temporaries(tmp_path) == [] and spool.finished() == ["a.b.0"]


# === The source: who writes what =====================================================

RENAMER = ("bus/lifecycle.py", "replace_durably")
"""The one function that renames files (os.replace); `write_atomically` goes through it."""

RESTART_READS = {
    ("learner/checkpoint.py", "save"): "the checkpoint folder (replace_durably: arrays.npz, meta.json inside)",
    ("learner/checkpoint.py", "start_identity"): "learner-identity",
    ("learner/checkpoint.py", "record_published"): "published-version",
    ("actor/spool.py", "Spool.write"): "<id>.episode, the actor's unacknowledged episodes",
    ("evaluator/kept.py", "KeptWeights.consider"): "the evaluator's kept weights and best.json",
    ("tat/run_settings.py", "save_settings"): "run.json, the settings a resumed run starts with",
    ("tat/compare_results.py", "Leg.record"): "a compare leg's leg.json (time spent, done)",
    ("tat/compare_legs.py", "seed_history"): "a leg's dashboard history, seeded from the finished legs",
    ("tat/compare.py", "play_best"): "a leg's searched.json or rebest.json, which a resumed compare skips",
    ("tat/compare_results.py", "write_results"): "results.json (and its table and plot)",
    ("tat/compare_cli.py", "_compare"): "compare's settings file, which a resume checks",
    ("bus/access.py", "_write"): "the router's acl.json and users, and each role's secret",
    ("bus/signing.py", "make_pair"): "weights.key, the learner's signing key",
    ("bus/signing.py", "write_public"): "weights.pub, what every consumer checks weights with",
}
"""(file, function) -> what it writes: each must write through write_atomically (or
replace_durably)."""

SYNCED_APPENDS = {
    ("dashboard/evals.py", "EvalBoard.save"): "the dashboard's evaluation history, reloaded at a restart",
}
"""Appends a restart reads: fsynced (a torn last line is skipped by its reader)."""

NOT_READ_AT_RESTART = {
    ("bus/lifecycle.py", "write_atomically", "os.open"): "the helper's own temporary file",
    ("learner/checkpoint.py", "save", "open"): "arrays.npz and meta.json in the temporary checkpoint folder, fsynced, "
                                               "made atomic by renaming the whole folder (replace_durably)",
    ("learner/checkpoint.py", "save", "savez"): "the weights and optimizer arrays into arrays.npz, as above",
    ("actor/spool.py", "Spool._note_finished", "os.open"): "finished.ledger, an append read by `tat chaos` and the "
                                                           "compose test, never by a restart",
    ("actor/spool.py", "_try_lock", "os.open"): "the spool's owner lock: held, never read",
    ("dashboard/evals.py", "EvalBoard.save", "open"): "an append, fsynced (SYNCED_APPENDS)",
    ("replay/main.py", "run", "write_bytes"): "an empty probe that the store's folder is writable, removed at once",
    ("tat/supervise.py", "Supervisor._spawn", "open"): "a service's log (appended)",
    ("tat/compare.py", "play_best", "open"): "searched.log or rebest.log, a log",
    ("tat/chaos.py", "run_chaos", "write_text"): "chaos.json, the report of a chaos run",
    ("evaluator/curve.py", "_save", "savefig"): "a learning-curve PNG for people (compare draws it under a temporary "
                                                "name and renames it with replace_durably)",
    ("evaluator/export.py", "write_models", "write_text"): "model.json beside an export (Keras's own model.save), "
                                                           "for people and other tools; no service reads it",
    ("bench/main.py", "run", "write_text"): "a benchmark's markdown report",
    ("tat/completion.py", "_completion", "os.open"): "/dev/null for stdout once a pipe's reader has gone",
    ("bench/capacity.py", "*", "*"): "the capacity ramp's scratch files in its own temporary folder (the result); "
                                     "a ramp is never resumed",
    ("bench/capacity_step.py", "*", "*"): "the capacity ramp's scratch files in its own temporary folder (worker "
                                          "specs, their logs); a ramp is never resumed",
    ("bench/capacity_worker.py", "*", "*"): "the capacity ramp's scratch files in its own temporary folder (a "
                                            "worker's ready file); a ramp is never resumed",
    ("bench/sampling.py", "measure", "shutil.copytree"): "a throwaway copy of a store for one measurement",
    ("bus/access.py", "write_tls", "write_text"): "the openssl extensions file, in a temporary folder",
    ("deploy/compose_test.py", "*", "*"): "the compose test's scratch files, logs and report",
}
"""(file, function, call) -> why a restart never reads what it writes. "*" matches any."""

WRITE_CALLS = {"write_text", "write_bytes", "savefig", "tofile"}
NUMPY_SAVES = {"save", "savez", "savez_compressed"}
WRITE_FLAGS = {"O_WRONLY", "O_RDWR", "O_CREAT", "O_TRUNC", "O_APPEND"}


class Calls(ast.NodeVisitor):
    """(function, call kind, line) of each file write and rename in one module."""

    def __init__(self) -> None:
        self.scope: list[str] = []
        self.depth = 0
        self.writes: list[tuple[str, str, int]] = []
        self.renames: list[tuple[str, str, int]] = []
        self.helpers: set[str] = set()
        self.fsyncs: set[str] = set()

    def where(self) -> str:
        return ".".join(self.scope) or "<module>"

    def visit_scope(self, node: ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        if self.depth:  # a function inside a function counts as the outer one
            self.generic_visit(node)
            return
        function = not isinstance(node, ast.ClassDef)
        self.scope.append(node.name)
        self.depth += function
        self.generic_visit(node)
        self.depth -= function
        self.scope.pop()

    visit_ClassDef = visit_FunctionDef = visit_AsyncFunctionDef = visit_scope

    def visit_Call(self, node: ast.Call) -> None:
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
        owner = f.value.id if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) else ""
        one_arg = len(node.args) == 1 and not node.keywords  # Path.rename(x) / Path.replace(x), not str.replace(a, b)
        if (owner == "os" and name in ("replace", "rename", "renames")) or (owner == "shutil" and name == "move") \
                or (owner != "os" and name in ("rename", "replace") and one_arg and isinstance(f, ast.Attribute)):
            self.renames.append((self.where(), f"{owner}.{name}" if owner else name, node.lineno))
        if name in ("write_atomically", "replace_durably"):
            self.helpers.add(self.where())
        if owner == "os" and name == "fsync":
            self.fsyncs.add(self.where())
        kind = self.write_kind(node, name, owner)
        if kind:
            self.writes.append((self.where(), kind, node.lineno))
        self.generic_visit(node)

    @staticmethod
    def write_kind(node: ast.Call, name: str, owner: str) -> str:
        if name in WRITE_CALLS or (owner in ("np", "numpy") and name in NUMPY_SAVES):
            return name
        if owner == "shutil" and name.startswith("copy"):
            return f"shutil.{name}"
        if owner == "os" and name == "open":
            flags = ({n.attr for n in ast.walk(node.args[1]) if isinstance(n, ast.Attribute)}
                     if len(node.args) > 1 else set())
            return "os.open" if flags & WRITE_FLAGS else ""
        if name == "open" and (owner == "" or owner not in ("os", "zenoh")):
            mode = node.args[1] if owner == "" and len(node.args) > 1 else node.args[0] if owner and node.args else None
            mode = next((k.value for k in node.keywords if k.arg == "mode"), mode)
            if isinstance(mode, ast.Constant) and isinstance(mode.value, str):
                return "open" if set(mode.value) & set("wax+") else ""
            return "open" if owner == "" and mode is not None else ""  # a mode computed at run time: say why
        return ""


def scan() -> dict[str, Calls]:
    found = {}
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).glob("*.py")):
            calls = Calls()
            calls.visit(ast.parse(path.read_text(), filename=str(path)))
            found[str(path.relative_to(ROOT))] = calls
    return found


@pytest.fixture(scope="module")
def source() -> dict[str, Calls]:
    return scan()


def test_only_the_helper_renames_files(source) -> None:
    others = [f"{path}:{line} {where}: {call}" for path, calls in source.items()
              for where, call, line in calls.renames if (path, where) != RENAMER]
    assert others == [], ("rename files only through tat.bus.lifecycle.write_atomically (or replace_durably for a "
                          "finished folder), which fsyncs the file and the folder; found:\n" + "\n".join(others))
    assert any(where == RENAMER[1] for where, _, _ in source[RENAMER[0]].renames)


def test_every_file_a_restart_reads_is_written_through_the_helper(source) -> None:
    missing = [f"{path} {where} ({what})" for (path, where), what in RESTART_READS.items()
               if where not in source.get(path, Calls()).helpers]
    assert missing == [], ("these write a file a restart reads, but not with write_atomically (or the function was "
                           "renamed: update RESTART_READS):\n" + "\n".join(missing))
    unsynced = [f"{path} {where} ({what})" for (path, where), what in SYNCED_APPENDS.items()
                if where not in source.get(path, Calls()).fsyncs]
    assert unsynced == [], "these appends are read at a restart but not fsynced:\n" + "\n".join(unsynced)


def test_every_other_write_says_why_no_restart_reads_it(source) -> None:
    """A new write fails here until it goes through write_atomically (and RESTART_READS) or is
    listed in NOT_READ_AT_RESTART with the reason."""
    def listed(path: str, where: str, kind: str) -> tuple[str, str, str] | None:
        for key in ((path, where, kind), (path, "*", "*"), (path, where, "*")):
            if key in NOT_READ_AT_RESTART:
                return key
        return None

    unexplained, used = [], set()
    for path, calls in source.items():
        for where, kind, line in calls.writes:
            key = listed(path, where, kind)
            if key is None:
                unexplained.append(f"{path}:{line} {where}: {kind}")
            used.add(key)
    assert unexplained == [], (
        "these calls write files without tat.bus.lifecycle.write_atomically: if a restart reads the file, write it "
        "with write_atomically and add the function to RESTART_READS; if not, add it to NOT_READ_AT_RESTART with "
        "the reason:\n" + "\n".join(unexplained))
    stale = sorted(set(NOT_READ_AT_RESTART) - used)
    assert stale == [], f"NOT_READ_AT_RESTART names writes that are gone (remove them): {stale}"


def test_the_scan_sees_what_it_must_refuse(tmp_path: Path) -> None:
    code = ("import os\nfrom pathlib import Path\n"
            "def publish(p):\n    Path(p).write_text('1')\n    os.rename(p, p + '.old')\n"
            "    with open(p, 'wb') as f:\n        f.write(b'')\n    'a-b'.replace('-', '_')\n    Path(p).replace(p)\n")
    calls = Calls()
    calls.visit(ast.parse(code))
    assert [k for _, k, _ in calls.writes] == ["write_text", "open"]
    assert [k for _, k, _ in calls.renames] == ["os.rename", "replace"]


# === The learner's checkpoint files through the real code ============================

def test_published_version_round_trip_and_a_cut_short_write(tmp_path: Path, monkeypatch) -> None:
    assert published_version(tmp_path) == 0  # a new run
    record_published(tmp_path, 7)
    assert published_version(tmp_path) == 7
    record_published(tmp_path, 12)
    assert published_version(tmp_path) == 12
    monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(Crash("power cut")))
    with pytest.raises(Crash):
        record_published(tmp_path, 13)
    monkeypatch.undo()
    assert published_version(tmp_path) == 12 and temporaries(tmp_path) == []


@pytest.mark.parametrize("content", ["", "\n", "12garbage", "-3", "\x00\x00\x00"])
def test_an_unreadable_published_version_stops_the_learner_naming_it(tmp_path: Path, content: str) -> None:
    """Never 0 in silence: a restart numbering from there would publish versions every
    receiver ignores."""
    (tmp_path / PUBLISHED_FILE).write_text(content)
    with pytest.raises(CheckpointError, match=PUBLISHED_FILE):
        published_version(tmp_path)


def test_identity_round_trip_a_cut_short_write_and_an_empty_file(tmp_path: Path, monkeypatch) -> None:
    identity, boots = start_identity(tmp_path, "learner")
    assert boots == 1 and identity.startswith("learner.")
    assert start_identity(tmp_path, "learner") == (identity, 2)
    monkeypatch.setattr(os, "replace", lambda *_: (_ for _ in ()).throw(Crash("power cut")))
    with pytest.raises(Crash):
        start_identity(tmp_path, "learner")
    monkeypatch.undo()
    assert json.loads((tmp_path / IDENTITY_FILE).read_text()) == {"identity": identity, "boots": 2}
    assert temporaries(tmp_path) == []
    assert start_identity(tmp_path, "learner") == (identity, 3)
    (tmp_path / IDENTITY_FILE).write_text("")  # what a rename without fsync could leave after a power cut
    with pytest.raises(CheckpointError, match=f"{IDENTITY_FILE} cannot be read \\(it is empty\\)"):
        start_identity(tmp_path, "learner")


def test_a_checkpoint_cut_short_keeps_the_previous_one(tmp_path: Path, monkeypatch) -> None:
    first = checkpoint.Checkpoint({"progress": {"version": 1}}, [np.ones(3)], [np.zeros(2)])
    checkpoint.save(tmp_path, first)
    synced: list[str] = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.readlink(f"/proc/self/fd/{fd}")), real_fsync(fd)))
    path = checkpoint.save(tmp_path, checkpoint.Checkpoint({"progress": {"version": 2}}, [np.ones(3)], [np.ones(2)]))
    assert synced[-1] == str(tmp_path) and path.name == "ckpt-000000000002"  # the rename is on disk
    monkeypatch.setattr(os, "replace", lambda *_: (_ for _ in ()).throw(Crash("power cut")))
    with pytest.raises(Crash):
        checkpoint.save(tmp_path, checkpoint.Checkpoint({"progress": {"version": 3}}, [np.ones(3)], [np.ones(2)]))
    monkeypatch.undo()
    found = checkpoint.load_latest(tmp_path)
    assert found is not None and found[1].meta["progress"] == {"version": 2}
    assert temporaries(tmp_path) == []  # the half-made folder is removed when the next learner loads


KILLED_WRITER = """
import itertools, sys
from pathlib import Path
from tat.learner.checkpoint import record_published
for v in itertools.count(1):
    record_published(Path(sys.argv[1]), v)
"""


def test_a_learner_killed_while_recording_leaves_a_version_it_recorded(tmp_path: Path) -> None:
    """kill -9 at arbitrary moments of a tight record loop: the file always reads as a number."""
    for attempt in range(3):
        proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(tmp_path)])
        deadline = time.monotonic() + 30
        while not (tmp_path / PUBLISHED_FILE).exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05 * (attempt + 1))
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        assert published_version(tmp_path) >= 1
    assert len(temporaries(tmp_path)) <= 3  # at most one per kill, which nothing reads
