"""What `--help` tells and what the command line offers around it (issue 31, conventions):
`tat run` and `tat compare` in sections with examples that parse, every command's help
ending with its TAT_* form, `tat completion` scripts the shell accepts, and the services'
JSON log lines. Nothing here starts a service: each test is the parser, or one small process."""
from __future__ import annotations

import argparse
import json
import re
import shlex
import shutil
import subprocess
import sys

import pytest

from tat.bus.errors import UserError
from tat.bus.lifecycle import LOG_FORMAT_VARIABLE, configure_logging
from tat.bus.options import HelpFormatter, without_code_references
from tat.cli import TOP_EPILOG, build_parser, env_name
from tat.completion import script
from tat.run_cli import OPTION_GROUPS

PLAIN_GROUPS = ("options", "optional arguments", "positional arguments")
"""argparse's own sections (3.10+ says "options"), where an option no section names lands."""


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    return build_parser({})


def subcommand(parser: argparse.ArgumentParser, *path: str) -> argparse.ArgumentParser:
    for name in path:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[name]
    return parser


def every_subcommand(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*path, name), sub
                yield from every_subcommand(sub, (*path, name))


def sections(parser: argparse.ArgumentParser) -> dict[str, list[str]]:
    """Section title -> the first flag of each option in it, in --help's order."""
    return {g.title or "": [a.option_strings[0] for a in g._group_actions if a.option_strings]
            for g in parser._action_groups}


def examples(epilog: str) -> list[list[str]]:
    """The argv (after `tat`) of every indented `tat ...` line of an epilog, comments cut."""
    lines = [line.strip() for line in epilog.splitlines() if line.startswith("  ")]
    return [shlex.split(line, comments=True)[1:] for line in lines if line.startswith("tat ")]


@pytest.mark.parametrize("command", ["run", "compare", "smoke"])
def test_every_run_option_is_in_a_named_section(parser, command) -> None:
    found = sections(subcommand(parser, command))
    loose = [flag for title, flags in found.items() if title in PLAIN_GROUPS for flag in flags
             if flag not in ("-h", "--timeout")]  # tat smoke's --timeout is its own, alone
    assert loose == [], f"tat {command}: options in no section; name them in tat.run_cli.OPTION_GROUPS"
    if command != "smoke":
        titles = [t for t in found if t not in PLAIN_GROUPS]
        run_titles = [title for title, _ in OPTION_GROUPS]
        assert [t for t in titles if t in run_titles] == [t for t in run_titles if t in titles]  # the table's order


def test_run_sections_read_as_the_table_says(parser) -> None:
    found = sections(subcommand(parser, "run"))
    assert found["the run"][:2] == ["--run", "--dir"] and "--from" in found["the run"]
    assert {"--agent", "--nodes", "--graph-search"} <= set(found["the agent and its search"])
    assert {"--schedule", "--replay-ratio", "--window"} <= set(found["training"])
    assert found["evaluation"] == ["--eval-episodes"]
    assert {"--port", "--dashboard", "--secure"} <= set(found["the bus and the dashboard"])
    compare = sections(subcommand(parser, "compare"))
    assert {"--port", "--dashboard"} <= set(compare["the bus and the dashboard"])  # its own, in the run's section
    assert "--budget" in compare["the comparison"] and "--drain" in compare["after the budget"]


def test_no_section_lists_an_option_twice() -> None:
    names = [name for _, group in OPTION_GROUPS for name in group]
    assert len(names) == len(set(names))


@pytest.mark.parametrize("command", ["run", "compare", "smoke"])
def test_the_examples_are_commands_that_parse(parser, command) -> None:
    epilog = subcommand(parser, command).epilog or ""
    assert epilog.startswith("Examples:")
    argvs = examples(epilog)
    assert len(argvs) >= 2
    for argv in argvs:
        assert argv[0] == command
        parser.parse_args(argv)  # argparse exits (SystemExit 2) on any it does not know
    help_text = subcommand(parser, command).format_help()
    assert "\n  tat " in help_text  # the examples keep their lines, not wrapped into prose


def test_compare_examples_name_the_ablation_and_the_report(parser) -> None:
    argvs = examples(subcommand(parser, "compare").epilog or "")
    assert ["compare", "--budget", "30m", "--agents", "expire", "--variant", "m16=--nodes 16", "--variant",
            "base="] in argvs
    assert ["compare", "--report", "--dir", "runs/compare"] in argvs


def test_every_command_with_options_ends_its_help_with_the_environment(parser) -> None:
    top = parser.format_help()
    assert "TAT_<OPTION>" in top and "TAT_NODES=16" in top and "TAT_LOG_FORMAT=json" in top
    assert 'eval "$(tat completion bash)"' in TOP_EPILOG
    for path, sub in every_subcommand(parser):
        options = {env_name(a): a for a in sub._actions if env_name(a) is not None}
        text = " ".join(sub.format_help().split())
        if not options:
            assert "TAT_<OPTION>" not in text, path
            continue
        assert "Every option can also be given as TAT_<OPTION>" in text, path
        example = re.search(r"dashes as underscores\), e\.g\. (TAT_\w+)=", text)
        assert example and example[1] in options, (path, text[-200:])  # one of the command's own options
    assert "e.g. TAT_NODES=16 for --nodes 16" in " ".join(subcommand(parser, "run").format_help().split())


def test_the_environment_example_works(parser) -> None:
    args = build_parser({"TAT_NODES": "16", "TAT_VERBOSE": "2"}).parse_args(["run"])
    assert args.nodes == 16
    assert build_parser({"TAT_VERBOSE": "2"}).parse_args(["router"]).verbose == 2  # a count: -vv
    assert build_parser({"TAT_VERBOSE": "yes"}).parse_args(["router", "-v"]).verbose == 2


def test_every_bench_run_and_compare_option_has_help(parser) -> None:
    for command in ("bench", "run", "compare", "smoke"):
        bare = [a.option_strings for a in subcommand(parser, command)._actions if a.option_strings and not a.help]
        assert bare == [], command


def test_help_leaves_out_references_to_the_source() -> None:
    assert (without_code_references("its own seed drawn from it (`process_seeds`), so")
            == "its own seed drawn from it, so")
    assert without_code_references("(weights.pub, `tat.bus.signing`): refused") == "(weights.pub): refused"
    assert without_code_references("see `tat.bus.access` for roles") == "see `tat.bus.access` for roles"  # a clause
    assert without_code_references("(a transposition table; `SearchConfig.graph`)") == "(a transposition table)"
    assert without_code_references("(`tat access init DIR`)") == "(`tat access init DIR`)"  # a command stays


def test_the_help_formatter_wraps_prose_and_keeps_indented_lines() -> None:
    text = "A long sentence " * 8 + "\n\nExamples:\n  tat run --nodes 16   # keep me as I am\n"
    out = HelpFormatter("tat")._fill_text(text, 40, "")
    lines = out.splitlines()
    assert max(len(line) for line in lines if not line.startswith("  ")) <= 40
    assert "  tat run --nodes 16   # keep me as I am" in lines
    assert lines[lines.index("Examples:") - 1] == ""


# === tat completion ==================================================================

def test_the_bash_completion_names_the_commands_and_options_and_parses() -> None:
    text = script("bash")
    for word in ("run", "compare", "completion", "--graph-search", "--variant", "--budget", "--store"):
        assert word in text, word
    assert text.endswith("\n")
    checked = subprocess.run(["bash", "-n"], input=text, capture_output=True, text=True, timeout=30)
    assert checked.returncode == 0, checked.stderr


def test_the_bash_completion_completes() -> None:
    """Sourced into bash, its function offers `run` for `tat ru` and a choice's values."""
    probe = (f"{script('bash')}\n"
             'COMP_WORDS=(tat ru); COMP_CWORD=1; _shtab_tat tat ru tat; echo "${COMPREPLY[*]}"\n'
             'COMP_WORDS=(tat run --agent ""); COMP_CWORD=3; _shtab_tat tat "" --agent; echo "${COMPREPLY[*]}"\n')
    done = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-2:] == ["run", "expi expire dqn"]


def test_the_zsh_completion_is_a_compdef() -> None:
    text = script("zsh")
    assert text.startswith("#compdef tat") and "--graph-search" in text
    if shutil.which("zsh"):
        checked = subprocess.run(["zsh", "-n"], input=text, capture_output=True, text=True, timeout=30)
        assert checked.returncode == 0, checked.stderr


def test_tat_completion_prints_the_script() -> None:
    done = subprocess.run([sys.executable, "-m", "tat.cli", "completion", "bash"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0 and "_shtab_tat" in done.stdout and done.stderr == "", done.stderr


# === TAT_LOG_FORMAT ==================================================================

LOG_A_LINE = """
import logging
from tat.bus.lifecycle import configure_logging
configure_logging()
logging.getLogger("tat.replay.service").info("stored %d episodes", 3)
try:
    raise ValueError("line one\\nline two")
except ValueError:
    logging.getLogger("tat.learner").exception("a step failed")
"""


def log_lines(log_format: str | None) -> list[str]:
    env = {"PATH": "", **({LOG_FORMAT_VARIABLE: log_format} if log_format is not None else {})}
    done = subprocess.run([sys.executable, "-c", LOG_A_LINE], capture_output=True, text=True, timeout=60, env=env)
    assert done.returncode == 0, done.stderr
    return done.stderr.splitlines()


def test_json_logs_are_one_object_a_line() -> None:
    lines = log_lines("json")
    assert len(lines) == 2  # the traceback's lines inside its object, not after it
    info, error = (json.loads(line) for line in lines)
    assert info["level"] == "INFO" and info["logger"] == "tat.replay.service" and info["message"] == "stored 3 episodes"
    assert info["time"].endswith("Z") and "T" in info["time"] and isinstance(info["process"], int)
    assert "exc_info" not in info
    assert error["level"] == "ERROR" and error["message"] == "a step failed"
    assert error["exc_info"].startswith("Traceback") and "ValueError: line one\nline two" in error["exc_info"]


def test_text_logs_stay_the_default() -> None:
    for chosen in (None, "text"):
        lines = log_lines(chosen)
        assert " INFO tat.replay.service[" in lines[0] and lines[0].endswith("]: stored 3 episodes")
        assert "Traceback (most recent call last):" in lines


def test_an_unknown_log_format_is_a_user_error() -> None:
    with pytest.raises(UserError, match="TAT_LOG_FORMAT='xml' is not a log format"):
        configure_logging(log_format="xml")


def test_tat_smoke_says_what_it_waits_for_while_it_waits() -> None:
    from tat.smoke import SmokeVerdict

    waiting = SmokeVerdict({"episodes were stored": True, "an evaluation was published": False,
                            "the dashboard answered": False}, [])
    assert waiting.progress(20.4) == ("tat smoke: 20 s, 1 of 3 checks pass; waiting until an evaluation was "
                                      "published, the dashboard answered")
    assert SmokeVerdict({"episodes were stored": True}, []).progress(3) == "tat smoke: 3 s, 1 of 1 checks pass"
