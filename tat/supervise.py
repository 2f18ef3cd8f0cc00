"""Start, watch and stop the processes of a single-machine run (`tat run`, `tat smoke`).

Each child is `python -m tat.cli <command> ...` with its output in a log file of its own.
Stopping sends SIGTERM in the reverse order of starting (actors before the learner, the
learner before the replay, the router last), so every service can still reach the bus
while it flushes, checkpoints or acknowledges; what has not exited after a grace period is
killed. Nothing is left running, even when the caller fails."""
from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

log = logging.getLogger(__name__)


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen
    log_path: Path

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def tail(self, lines: int = 20) -> str:
        """The last lines of its log, for error reports."""
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


class Supervisor:
    """The children of one run, stopped together."""

    def __init__(self, log_dir: Path, grace_s: float = 30.0) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.grace_s = grace_s
        self.children: list[Child] = []

    def start(self, name: str, *args: str) -> Child:
        """Start `tat <args>` as child `name`."""
        argv = [sys.executable, "-m", "tat.cli", *args]
        log_path = self.log_dir / f"{name}.log"
        with open(log_path, "ab") as out:
            # Own process group: a Ctrl-C on the terminal reaches only us, and we stop the
            # children in order instead of all at once.
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True, env={"TF_CPP_MIN_LOG_LEVEL": "2", **os.environ, "PYTHONUNBUFFERED": "1"})
        child = Child(name, argv, proc, log_path)
        self.children.append(child)
        log.info("started %s (pid %d), log %s", name, proc.pid, log_path)
        return child

    def dead(self) -> list[Child]:
        """Children that have exited."""
        return [c for c in self.children if not c.alive]

    def stop(self, child: Child, sig: int = signal.SIGTERM) -> int | None:
        """Signal one child and wait up to the grace period; kill it if it is still there."""
        if child.alive:
            child.proc.send_signal(sig)
            try:
                child.proc.wait(timeout=self.grace_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s; killing it", child.name, self.grace_s)
                child.proc.kill()
                child.proc.wait(timeout=10)
        return child.proc.returncode

    def stop_all(self) -> None:
        for child in reversed(self.children):
            code = self.stop(child)
            log.info("stopped %s (exit %s)", child.name, code)

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop_all()


def wait_until(predicate, timeout_s: float, poll_s: float = 0.2) -> bool:  # type: ignore[no-untyped-def]
    """Poll `predicate()` until it is true or `timeout_s` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())
