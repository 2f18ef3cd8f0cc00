"""The `tat` command line: every command listed, options from TAT_* variables."""
from __future__ import annotations

import re
import subprocess
import sys

import pytest

from tat.cli import COMMANDS, apply_environment, build_parser
from tat.supervise import free_port


def test_help_lists_every_command() -> None:
    out = subprocess.run([sys.executable, "-m", "tat.cli", "--help"], capture_output=True, text=True,
                         timeout=60, check=True).stdout
    subparsers = build_parser()._subparsers._group_actions[0]  # type: ignore[union-attr]
    assert len(subparsers.choices) >= len(COMMANDS)  # a module may register several
    assert {"actor", "baseline", "eval", "learner", "play", "replay", "router", "run",
            "smoke"} <= set(subparsers.choices)
    for name in subparsers.choices:  # a long name has its help on the next line
        assert re.search(rf"^    {name}(\s|$)", out, re.M), name


def test_environment_supplies_defaults_and_the_command_line_wins() -> None:
    parser = build_parser({})
    apply_environment(parser, {"TAT_EPISODES": "7", "TAT_POLICY": "idle", "TAT_SIM": "127.0.0.1:9"})
    args = parser.parse_args(["baseline"])
    assert (args.episodes, args.policy, args.sim) == (7, "idle", "127.0.0.1:9")
    args = parser.parse_args(["baseline", "--episodes", "3"])
    assert args.episodes == 3


def test_required_option_can_come_from_the_environment() -> None:
    parser = build_parser({})
    apply_environment(parser, {"TAT_STORE": "/tmp/store", "TAT_CONNECT": "tcp/10.0.0.1:7447, tcp/127.0.0.1:7447"})
    args = parser.parse_args(["replay"])
    assert str(args.store) == "/tmp/store"
    assert args.connect == ["tcp/10.0.0.1:7447", "tcp/127.0.0.1:7447"]


def test_bad_environment_value_is_a_clear_error() -> None:
    out = subprocess.run([sys.executable, "-m", "tat.cli", "baseline"], capture_output=True, text=True,
                         timeout=60, env={"TAT_EPISODES": "many", "PATH": ""})
    assert out.returncode == 2
    assert "argument --episodes: 'many' is not a whole number" in out.stderr
    listed = subprocess.run([sys.executable, "-m", "tat.cli", "actor"], capture_output=True, text=True, timeout=60,
                            env={"TAT_CONNECT": "garbage", "PATH": ""})
    assert listed.returncode == 2 and listed.stderr.strip().splitlines() == [
        "tat: TAT_CONNECT='garbage': 'garbage' is not tcp/<host>:<port> or tls/<host>:<port> "
        "(e.g. tcp/127.0.0.1:7447)"]


def test_user_errors_are_one_line_without_a_traceback(tmp_path) -> None:
    for argv, expected in ((["baseline", "--dt", "0"], "argument --dt: must be > 0, not 0"),
                           (["actor", "--connect", "garbage"], "'garbage' is not tcp/<host>:<port>"),
                           (["replay", "--store", "/proc/forbidden"],
                            "tat replay: cannot write the store /proc/forbidden"),
                           (["play"], "tat play: needs a terminal"),
                           (["run", "--nodes", "-5", "--dir", str(tmp_path / "r")], "--nodes must be at least 1")):
        done = subprocess.run([sys.executable, "-m", "tat.cli", *argv], capture_output=True, text=True, timeout=60,
                              stdin=subprocess.DEVNULL)
        assert done.returncode != 0 and expected in done.stderr and "Traceback" not in done.stderr, (argv, done.stderr)


@pytest.mark.slow
def test_no_router_is_one_clear_line_without_tensorflow_noise(tmp_path) -> None:
    """A service that cannot reach its router says so in one line (no zenoh trace, no
    TensorFlow start-up lines) and exits non-zero; a taken port likewise for the router."""
    import socket

    port = free_port()  # closed again: nobody listens there
    nowhere = ["--connect", f"tcp/127.0.0.1:{port}"]
    for command in (["actor", "--spool", str(tmp_path / "spool")], ["learner", "--dashboard", "off"],
                    ["eval", "--store", str(tmp_path / "evals")], ["replay", "--store", str(tmp_path / "replay")]):
        done = subprocess.run([sys.executable, "-m", "tat.cli", *command, *nowhere], capture_output=True,
                              text=True, timeout=120)
        lines = done.stderr.strip().splitlines()
        assert done.returncode != 0 and len(lines) == 1, done.stderr
        assert lines[0].startswith(f"tat {command[0]}: ") and "tat router" in lines[0], lines
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        done = subprocess.run([sys.executable, "-m", "tat.cli", "router", "--listen", f"tcp/127.0.0.1:{busy}"],
                              capture_output=True, text=True, timeout=60)
    assert done.returncode != 0 and done.stderr.count("\n") == 1 and "--listen" in done.stderr, done.stderr
