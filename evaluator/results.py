"""The evaluator's results: one SQLite row per (run, version), and the report table.

The evaluator is the only writer; `tat eval --report` reads the same file (WAL lets it do so
while an evaluation is being stored).
"""
from __future__ import annotations

import sqlite3
import time
from dataclasses import astuple, dataclass, fields
from pathlib import Path

FILENAME = "evals.sqlite3"

SCHEMA = """
CREATE TABLE IF NOT EXISTS evals (
    run TEXT NOT NULL,
    version INTEGER NOT NULL,
    mean_return REAL NOT NULL,    -- seconds survived, averaged over the episodes
    std_return REAL NOT NULL,
    min_return REAL NOT NULL,
    max_return REAL NOT NULL,
    episodes INTEGER NOT NULL,
    moves INTEGER NOT NULL,       -- summed over the episodes
    train_time REAL NOT NULL,     -- the learner's training wall time at this version, seconds
    wall_time REAL NOT NULL,      -- seconds the evaluation took
    evaluated REAL NOT NULL,      -- unix time the evaluation finished
    PRIMARY KEY (run, version)
)
"""


@dataclass(frozen=True)
class EvalRecord:
    """One evaluated weights version (the columns of the table, in order)."""

    run: str
    version: int
    mean_return: float
    std_return: float
    min_return: float
    max_return: float
    episodes: int
    moves: int
    train_time: float
    wall_time: float
    evaluated: float


COLUMNS = tuple(f.name for f in fields(EvalRecord))


class ResultStore:
    """The results file under `directory` (created if missing)."""

    def __init__(self, directory: Path, readonly: bool = False) -> None:
        path = Path(directory) / FILENAME
        if readonly:
            if not path.is_file():
                raise FileNotFoundError(f"no evaluation results at {path}")
            self.db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(path)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute(SCHEMA)
            self.db.commit()
        self.path = path

    def add(self, record: EvalRecord) -> None:
        """Store `record`, replacing an earlier evaluation of the same version."""
        with self.db:
            self.db.execute(f"INSERT OR REPLACE INTO evals ({', '.join(COLUMNS)}) "
                            f"VALUES ({', '.join('?' * len(COLUMNS))})", astuple(record))

    def has(self, run: str, version: int) -> bool:
        return self.db.execute("SELECT 1 FROM evals WHERE run = ? AND version = ?",
                               (run, version)).fetchone() is not None

    def records(self, run: str | None = None) -> list[EvalRecord]:
        """Every stored evaluation (of `run`, if given), by run and version."""
        where, params = ("WHERE run = ?", (run,)) if run is not None else ("", ())
        rows = self.db.execute(f"SELECT {', '.join(COLUMNS)} FROM evals {where} ORDER BY run, version", params)
        return [EvalRecord(*row) for row in rows]

    def runs(self) -> list[str]:
        """The names of the runs this store holds, sorted."""
        return [row[0] for row in self.db.execute("SELECT DISTINCT run FROM evals ORDER BY run")]

    def close(self) -> None:
        self.db.close()


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def format_table(records: list[EvalRecord], selfplay: dict | None = None) -> str:
    """The records as an aligned text table, one line per version; with `selfplay` (version ->
    `tat.evaluator.curve.SelfPlay`), the mean return and count of that version's self-play games."""
    head: tuple[str, ...] = ("run", "version", "train time", "mean return", "std", "min", "max", "episodes", "eval s",
                             "evaluated (UTC)")
    rows: list[tuple[str, ...]] = [(r.run, str(r.version), _hms(r.train_time), f"{r.mean_return:.2f}",
             f"{r.std_return:.2f}", f"{r.min_return:.2f}", f"{r.max_return:.2f}", str(r.episodes), f"{r.wall_time:.1f}",
             time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(r.evaluated))) for r in records]
    if selfplay is not None:
        head = (*head, "self-play (games)")
        rows = [(*row, f"{selfplay[r.version].mean_return:.2f} ({selfplay[r.version].episodes})"
                 if r.version in selfplay else "-") for row, r in zip(rows, records)]
    widths = [max(len(x) for x in col) for col in zip(head, *rows)]
    left = {0, 9}  # text columns; numbers align right

    def line(cells: tuple[str, ...]) -> str:
        return "  ".join(c.ljust(w) if i in left else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return "\n".join([line(head), line(tuple("-" * w for w in widths)), *map(line, rows)])
