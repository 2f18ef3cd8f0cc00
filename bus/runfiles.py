"""Where a run's files are on disk, as `tat run` lays a run out, for the commands that read one.

    runs/<run>/                 the run's directory (`tat run --dir DIR` puts it elsewhere)
    runs/<run>/eval/            the evaluator's store: evals.sqlite3 and weights/ (the kept versions)
    runs/<run>/tensorboard/     the learner's TensorBoard event files

Every command that reads a run (`tat eval --report`, `tat eval --weights`, `tat export`,
`tat play --agent`, `tat tensorboard`) takes the same `--run NAME` and `--dir DIR` as
`tat run` (`add_run_args`), so that a command pasted after `make run` finds that run's
files; an explicit `--store DIR` (or TAT_STORE), where a command has one, names an
evaluator store directly and wins (`store_of`). `tat run` itself (`tat.run_config.RunConfig.root`)
computes the same directory.
"""
from __future__ import annotations

import argparse
import re
import shlex
from dataclasses import dataclass
from pathlib import Path

from tat.bus.session import DEFAULT_RUN, run_name

LEG = re.compile(r"(?P<setting>.+)-s(?P<seed>[0-9]+)")
"""A `tat compare` leg's run name: <agent>[-<variant>]-s<seed> (`leg_name`)."""


def leg_name(agent: str, variant: str, seed: int) -> str:
    """The run name of one leg of `tat compare`: its agent, its variant (if any) and its seed."""
    return f"{agent}-{variant}-s{seed}" if variant else f"{agent}-s{seed}"


def leg_setting(run: str) -> str | None:
    """The setting a run is a seed of, <agent>[-<variant>], if its name is a compare leg's."""
    match = LEG.fullmatch(run)
    return match["setting"] if match else None


RUNS = Path("runs")
"""The folder every run's directory is in unless --dir says otherwise."""
EVAL = "eval"
TENSORBOARD = "tensorboard"


@dataclass(frozen=True)
class RunFiles:
    """The files of one run: `directory`, else runs/<run>."""

    run: str = DEFAULT_RUN
    directory: Path | None = None

    @property
    def root(self) -> Path:
        return self.directory if self.directory is not None else RUNS / self.run

    @property
    def eval_store(self) -> Path:
        """The evaluator's store (`tat eval --store`, `tat.evaluator.kept` under it)."""
        return self.root / EVAL

    @property
    def tensorboard(self) -> Path:
        return self.root / TENSORBOARD

    def options(self) -> str:
        """The flags that name this run to a command ("" for the default run in runs/default),
        for the commands this project prints for a user to paste."""
        flags = [f"--run {self.run}"] if self.run != DEFAULT_RUN else []
        if self.directory is not None and self.directory != RUNS / self.run:
            flags.append(f"--dir {shlex.quote(str(self.directory))}")
        return " ".join(flags)


def add_run_args(parser: argparse.ArgumentParser, *, with_run: bool = True) -> None:
    """--run NAME and --dir DIR, as `tat run` has them. `with_run=False` for a parser whose
    --run is already the bus's (`tat.bus.session.add_session_args`): the same name, which
    `tat run` gives its services."""
    if with_run:
        parser.add_argument("--run", default=DEFAULT_RUN, type=run_name,
                            help=f"the run's name, as `tat run --run` (default {DEFAULT_RUN})")
    parser.add_argument("--dir", dest="directory", type=Path, default=None, metavar="DIR",
                        help=f"the run's directory, as `tat run --dir` (default {RUNS}/<run>)")


def run_files(args: argparse.Namespace) -> RunFiles:
    """The run that `add_run_args`'s options name."""
    return RunFiles(args.run, args.directory)


def store_of(args: argparse.Namespace) -> Path:
    """The evaluator store a command reads: its --store if given (or TAT_STORE), else the
    run's <dir>/eval."""
    return Path(args.store) if args.store is not None else run_files(args).eval_store


def missing_store(store: Path, what: str = "no evaluator store") -> str:
    """The message for a store that is not there, saying how a command finds one."""
    return (f"{what} at {store}: `tat run` keeps a run's in <dir>/{EVAL} ({RUNS}/<run>/{EVAL}); name the run "
            "with --run NAME or --dir DIR, or the store with --store DIR")
