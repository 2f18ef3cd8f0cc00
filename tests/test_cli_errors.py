"""A user's mistake is one line, `tat <command>: <what went wrong and what to do>`, and a
non-zero exit, never a traceback: a corrupt `.weights` file, weights of another architecture,
an --out that cannot be written, a store that is not there, a bad value. The real command
line in a subprocess (`tat.cli.main`, as the `tat` script runs it), which also says whether
TensorFlow was loaded: the cheap checks come before its seconds of start-up. An unexpected
exception keeps its traceback."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from support.runs import tiny_run, tiny_weights, write_weights
from tat import cli
from tat.bus.errors import UserError
from tat.bus.runfiles import RunFiles
from tat.evaluator.kept import KeptWeights

TIMEOUT = 120
MAIN = ("import json, sys\nfrom tat.cli import main\ncode = main(sys.argv[1:])\n"
        "print(json.dumps({'tensorflow': 'tensorflow' in sys.modules}))\nsys.exit(code)\n")
"""`tat` itself, then one JSON line on stdout: was TensorFlow imported?"""


def tat(cwd: Path, *argv: str) -> tuple[int, list[str], bool]:
    """(exit code, stderr's lines, TensorFlow loaded) of `tat argv...` run in `cwd`."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("TAT_")}
    done = subprocess.run([sys.executable, "-c", MAIN, *argv], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=TIMEOUT, stdin=subprocess.DEVNULL)
    loaded = json.loads(done.stdout.strip().splitlines()[-1])["tensorflow"] if done.stdout.strip() else True
    return done.returncode, done.stderr.strip().splitlines(), loaded


def one_line(result: tuple[int, list[str], bool], starts: str, code: int = 1, tensorflow: bool = False) -> str:
    """The one line of a refused command, checked: its exit code, no traceback, TensorFlow
    loaded only if `tensorflow`."""
    exit_code, lines, loaded = result
    assert exit_code == code and len(lines) == 1 and lines[0].startswith(starts), (exit_code, lines)
    assert loaded == tensorflow, f"TensorFlow {'not ' if tensorflow else ''}loaded: {lines}"
    return lines[0]


def test_a_missing_store_is_one_line_naming_the_run(tmp_path: Path) -> None:
    for argv, starts in ((["export", "--out", "x"], "tat export: no evaluator store at runs/default/eval"),
                         (["export", "--run", "r1", "--out", "x"], "tat export: no evaluator store at runs/r1/eval"),
                         (["eval", "--report"], "tat eval --report: no evaluation results at runs/default/eval"),
                         (["eval", "--weights", "best"], "tat eval --weights: no evaluator store at runs/default/eval"),
                         (["play", "--agent", "best"], "tat play --agent: no evaluator store at runs/default/eval"),
                         (["eval", "--weights", "3", "--store", "gone"],
                          "tat eval --weights: no evaluator store at gone"),
                         (["tensorboard", "--dir", "gone"], "tat tensorboard: no event files at gone/tensorboard")):
        line = one_line(tat(tmp_path, *argv), starts)
        assert "--run NAME or --dir DIR" in line, line
    assert not (tmp_path / "x").exists()


def test_a_version_not_kept_says_what_is(tmp_path: Path) -> None:
    tiny_run(tmp_path)
    line = one_line(tat(tmp_path, "export", "--version", "7", "--out", "x"), "tat export: no kept weights v000000007")
    assert "(kept: v000000000, v000000002)" in line


def test_a_corrupt_weights_file_is_one_line(tmp_path: Path) -> None:
    whole = write_weights(tmp_path / "v1.weights", tiny_weights(1))
    cut = tmp_path / "cut.weights"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])  # a copy that stopped half-way
    one_line(tat(tmp_path, "eval", "--weights", str(cut)), f"tat eval --weights: {cut} is not a readable weights file")
    (tmp_path / "text.weights").write_text("not weights at all\n")
    one_line(tat(tmp_path, "eval", "--weights", "text.weights"), "tat eval --weights: text.weights is not a readable")
    one_line(tat(tmp_path, "play", "--agent", "nowhere.weights"), "tat play --agent: no weights file nowhere.weights")
    store = tmp_path / RunFiles().eval_store  # a kept best whose file was damaged
    KeptWeights(store).consider(tiny_weights(1), 30.0)
    kept = KeptWeights(store).path("best")
    kept.write_bytes(kept.read_bytes()[:100])
    one_line(tat(tmp_path, "export", "--out", "x"), f"tat export: {RunFiles().eval_store}/weights/v000000001.weights "
                                                    "is not a readable weights file")
    assert not (tmp_path / "x").exists()


def test_an_out_that_cannot_be_written_is_one_line_before_tensorflow(tmp_path: Path) -> None:
    tiny_run(tmp_path)
    (tmp_path / "a-file").write_text("")
    one_line(tat(tmp_path, "export", "--out", "a-file"), "tat export --out: a-file is a file, not a folder")
    one_line(tat(tmp_path, "export", "--out", "a-file/below"), "tat export --out: cannot make the folder a-file/below")
    one_line(tat(tmp_path, "export", "--out", "/proc/forbidden"), "tat export --out: cannot make the folder "
                                                                  "/proc/forbidden")


def test_bad_values_are_one_line_with_exit_code_2(tmp_path: Path) -> None:
    one_line(tat(tmp_path, "eval", "--weights", "best", "--episodes", "0"),
             "tat eval --weights: --episodes must be at least 1", code=2)
    one_line(tat(tmp_path, "eval", "--with-search"), "tat eval: --with-search only with --weights", code=2)
    one_line(tat(tmp_path, "play"), "tat play: needs a terminal", code=2)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_weights_of_another_architecture_are_one_line(tmp_path: Path) -> None:
    """Found only once TensorFlow has built the known architectures: the line still comes
    alone, and the --out folder made for the export is gone again."""
    store = tmp_path / "eval"
    KeptWeights(store).consider(tiny_weights(1, fingerprint="0123456789abcdef"), 30.0)
    line = one_line(tat(tmp_path, "export", "--store", str(store), "--out", "new/x"),
                    "tat export: weights v1 have fingerprint 0123456789abcdef", tensorflow=True)
    assert "another version of the project" in line
    assert not (tmp_path / "new").exists()
    foreign = write_weights(tmp_path / "foreign.weights", tiny_weights(2, fingerprint="fedcba9876543210"))
    one_line(tat(tmp_path, "eval", "--weights", str(foreign)), "tat eval --weights: weights v2 have fingerprint",
             tensorflow=True)


def test_the_handler_prints_a_user_error_and_lets_a_bug_through(monkeypatch, capsys) -> None:
    def parser_running(func) -> argparse.ArgumentParser:
        parser = argparse.ArgumentParser(prog="tat")
        parser.add_subparsers(dest="command").add_parser("thing").set_defaults(func=func)
        return parser

    def refuse(args: argparse.Namespace) -> int:
        raise UserError("the widget is missing: make one with `tat widget`", option="--widget", code=3)

    monkeypatch.setattr(cli, "build_parser", lambda: parser_running(refuse))
    assert cli.main(["thing"]) == 3
    assert capsys.readouterr().err == "tat thing --widget: the widget is missing: make one with `tat widget`\n"

    def bug(args: argparse.Namespace) -> int:
        raise KeyError("a bug")

    monkeypatch.setattr(cli, "build_parser", lambda: parser_running(bug))
    with pytest.raises(KeyError, match="a bug"):  # its traceback is Python's to print
        cli.main(["thing"])
