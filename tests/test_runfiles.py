"""One way to name a run's files: every command that reads a run finds it with `tat run`'s
--run and --dir (runs/<run>, its store <dir>/eval), and an explicit --store, or TAT_STORE,
still wins. Parsed by the real command line, nothing run."""
from __future__ import annotations

from pathlib import Path

import pytest

from tat.bus.runfiles import RunFiles, run_files, store_of
from tat.cli import build_parser
from tat.evaluator.config import EvalConfig
from tat.evaluator.main import stores_of
from tat.run_config import RunConfig

READERS = {"export": ["export", "--out", "x"], "eval --report": ["eval", "--report"],
           "eval --weights": ["eval", "--weights", "best"], "eval": ["eval"], "play": ["play", "--agent", "best"]}
"""Each command that reads (or, `tat eval`, writes) a run's evaluator store, as typed."""


def store(argv: list[str], environ: dict[str, str] | None = None) -> Path:
    args = build_parser(environ or {}).parse_args(argv)
    if args.command == "eval":
        (only,) = stores_of(args)
        return only
    return store_of(args)


@pytest.mark.parametrize("command", sorted(READERS))
def test_the_store_is_the_runs_as_tat_run_lays_it_out(command: str) -> None:
    argv = READERS[command]
    assert store(argv) == Path("runs/default/eval")
    assert store([*argv, "--run", "other"]) == Path("runs/other/eval")
    assert store([*argv, "--dir", "elsewhere/r1"]) == Path("elsewhere/r1/eval")
    assert store([*argv, "--run", "other", "--store", "s"]) == Path("s")  # --store wins
    assert store(argv, {"TAT_STORE": "from-env"}) == Path("from-env")
    assert store(argv, {"TAT_RUN": "other"}) == Path("runs/other/eval")


def test_tensorboard_reads_the_same_directory() -> None:
    parse = build_parser({}).parse_args
    assert run_files(parse(["tensorboard"])).tensorboard == Path("runs/default/tensorboard")
    assert run_files(parse(["tensorboard", "--run", "r", "--dir", "d"])).tensorboard == Path("d/tensorboard")


def test_tat_run_and_its_readers_agree_on_the_layout() -> None:
    for run, directory in (("default", None), ("other", None), ("x", Path("somewhere/else"))):
        assert RunConfig(run=run, directory=directory).root == RunFiles(run, directory).root
    assert EvalConfig().store == RunFiles().eval_store


def test_the_flags_that_name_a_run_are_only_those_it_needs() -> None:
    assert RunFiles().options() == ""
    assert RunFiles("r").options() == "--run r"
    assert RunFiles("r", Path("runs/r")).options() == "--run r"
    assert RunFiles("r", Path("my runs/r")).options() == "--run r --dir 'my runs/r'"
