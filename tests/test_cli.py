"""The `tat` command line: every command listed, options from TAT_* variables."""
from __future__ import annotations

import subprocess
import sys

from tat.cli import COMMANDS, apply_environment, build_parser


def test_help_lists_every_command() -> None:
    out = subprocess.run([sys.executable, "-m", "tat.cli", "--help"], capture_output=True, text=True,
                         timeout=60, check=True).stdout
    subparsers = build_parser()._subparsers._group_actions[0]  # type: ignore[union-attr]
    assert len(subparsers.choices) >= len(COMMANDS)  # a module may register several
    assert {"actor", "baseline", "eval", "learner", "play", "replay", "router", "run", "smoke"} <= set(subparsers.choices)
    for name in subparsers.choices:
        assert f"    {name} " in out, name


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
    assert "invalid int value: 'many'" in out.stderr
