"""The one command line: `tat <command>`.

Each command lives in its own module, which exposes `add_parser(subparsers)`: it adds one
subparser and sets `func` (called with the parsed namespace, returns the exit code). To add a
command, write that function and add the module's name to COMMANDS — one line, so parallel
work does not collide. Keep heavy imports (TensorFlow, zenoh) inside `func`, not at the
module's top, so that `tat --help` stays instant.
"""
from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS: tuple[str, ...] = (
    # one module per line, alphabetical
    "tat.replay.main",
    "tat.router",
    "tat.sim.baseline",
    "tat.sim.play",
)


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every command's subparser."""
    parser = argparse.ArgumentParser(
        prog="tat",
        description="Distributed self-play on TAT (They Are Trillions): EXPI, EXPIRE and DQN agents.",
        epilog="Run `tat <command> --help` for a command's options.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="<command>", title="commands")
    for name in COMMANDS:
        importlib.import_module(name).add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse `argv` and run the chosen command."""
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
