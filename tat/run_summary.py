"""What `tat run` leaves when it stops: the run's learning curve as <dir>/curve.png and a
one-screen summary of where it got to, where its files are and what to do next.

Both read the evaluator's results file (<dir>/eval, `tat.evaluator.results`), which holds
every evaluation of the run, the ones made before a resume included; the curve and the
numbers are `tat.evaluator.curve`'s, the same as `tat eval --report --plot` gives."""
from __future__ import annotations

import logging
import shlex
import sqlite3
from collections.abc import Sequence
from pathlib import Path

from tat.bus.monitor import hms
from tat.evaluator.curve import format_summary, plot, summarise
from tat.evaluator.results import EvalRecord, ResultStore

log = logging.getLogger(__name__)

CURVE_FILE = "curve.png"
EVAL_DIR = "eval"
"""The evaluator's store under a run's directory (`tat.run.start_services`)."""


def run_records(root: Path, run: str) -> list[EvalRecord]:
    """Every evaluation of `run` stored under its directory `root`, by version; none when the
    evaluator has stored none (or its file cannot be read: the summary says so, nothing fails)."""
    try:
        store = ResultStore(root / EVAL_DIR, readonly=True)
    except (FileNotFoundError, sqlite3.Error):
        return []
    try:
        return store.records(run)
    except sqlite3.Error as exc:
        log.warning("cannot read the evaluations in %s: %s", store.path, exc)
        return []
    finally:
        store.close()


def write_curve(records: Sequence[EvalRecord], path: Path, run: str) -> Path | None:
    """The curve of `records` as a PNG at `path`; None if there are none or it cannot be drawn
    (a summary at the end of a run must not fail on a plot)."""
    if not records:
        return None
    try:
        return plot({run: records}, path, title=f"run {run!r}: evaluation return per weights version "
                                                "(95% band over the episodes)")
    except (ImportError, OSError, RuntimeError, ValueError) as exc:
        log.warning("the learning curve could not be written to %s: %s", path, exc)
        return None


def stop_summary(run: str, root: Path, records: Sequence[EvalRecord], curve: Path | None,
                 elapsed_s: float) -> str:
    """The lines `tat run` prints when it stops: how far the run got (versions, best, the last
    three, when it first reached and held 30 and 37 s), where its files are and the commands to
    export its best weights, open TensorBoard and resume."""
    own_dir = root != Path("runs") / run  # then the commands must name it too
    records = sorted(records, key=lambda r: r.version)
    lines = [f"run {run!r} stopped after {hms(elapsed_s)} of wall time (this start)"]
    if records:
        lines.append(format_summary("evaluations", summarise(records)))
        lines.append("the last three: " + ", ".join(f"v{r.version} {r.mean_return:.1f} s" for r in records[-3:]))
    else:
        lines.append("no evaluations yet (the evaluator scores each published version): no curve written")
    files = [("curve", curve), ("settings", root / "run.json"), ("evaluations", root / EVAL_DIR),
             ("logs", root / "logs"), ("tensorboard", root / "tensorboard")]
    lines += [f"  {name + ':':<13}{path}" for name, path in files if path is not None]
    # Every command that reads a run takes tat run's --run and --dir (`tat.bus.runfiles`).
    names = f"--run {run}" + (f" --dir {shlex.quote(str(root))}" if own_dir else "")
    commands = []
    if records:
        commands.append(("export the best weights", f"tat export {names} --version best --out exported-{run}"))
        commands.append(("every evaluation", f"tat eval --report {names}"))
    commands.append(("TensorBoard", f"tat tensorboard {names}"))
    commands.append(("resume", f"tat run --dir {shlex.quote(str(root))}"))
    lines += [f"  {what + ':':<25}{command}" for what, command in commands]
    return "\n".join(lines)


def finish(run: str, root: Path, elapsed_s: float) -> str:
    """Write the run's curve (if it has evaluations) and return its stop summary."""
    records = run_records(root, run)
    return stop_summary(run, root, records, write_curve(records, root / CURVE_FILE, run), elapsed_s)
