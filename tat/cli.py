"""The one command line: `tat <command>`.

Each command lives in its own module, which exposes `add_parser(subparsers)`: it adds one
subparser and sets `func` (called with the parsed namespace, returns the exit code). To add a
command, write that function and add the module's name to COMMANDS — one line, so parallel
work does not collide. Keep heavy imports (TensorFlow, zenoh) inside `func`, not at the
module's top, so that `tat --help` stays instant.

Every option can also come from the environment, as containers and Kubernetes prefer:
`--connect` from TAT_CONNECT, `--store` from TAT_STORE, and so on (TAT_ + the option's
name in upper case, dashes as underscores). The command line wins over the environment;
list options take whitespace- or comma-separated values. Every command's --help ends with
that rule (`environment_note`). Two variables are no option: TAT_LOG_FORMAT=json makes every
service log one JSON object per line (`tat.bus.lifecycle.configure_logging`), and
TAT_RESTART, which `tat.supervise` sets, tells a restarted child how many times it was
restarted (an actor derives new world seeds from it).

Errors. A mistake the user can fix (a missing or corrupt `.weights` file, weights of an
architecture this version does not build, an --out that cannot be written, a store that is
not there, a value out of range) is a `tat.bus.errors.UserError`: `main` prints it as one
line, `tat <command>: <what went wrong and what to do>`, on stderr and exits with its code
(1, or 2 for a bad value, as argparse's own errors). A SystemExit with a message, which some
commands still raise, is the same one line to Python. Any other exception is a bug and keeps
its whole traceback: hiding it would only make the report that fixes it longer to get.
"""
from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import textwrap
from collections.abc import Callable, Mapping
from typing import Any, cast

from tat.bus.errors import UserError
from tat.bus.options import HelpFormatter

COMMANDS: tuple[str, ...] = (
    # one module per line, alphabetical
    "tat.access",
    "tat.actor.main",
    "tat.bench.main",
    "tat.chaos_cli",
    "tat.compare_cli",
    "tat.completion",
    "tat.evaluator.export",
    "tat.evaluator.main",
    "tat.evaluator.play",
    "tat.keys",
    "tat.learner.main",
    "tat.replay.main",
    "tat.router",
    "tat.run_cli",
    "tat.sim.baseline",
    "tat.tensorboard",
)


def build_parser(environ: Mapping[str, str] | None = None) -> argparse.ArgumentParser:
    """The top-level parser with every command's subparser, its defaults taken from the TAT_*
    variables of `environ` (default: the process environment; pass {} for none)."""
    parser = argparse.ArgumentParser(
        prog="tat",
        description="Distributed self-play on TAT (They Are Trillions): EXPI, EXPIRE and DQN agents.",
        epilog=TOP_EPILOG,
        formatter_class=HelpFormatter,
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="<command>", title="commands")
    for name in COMMANDS:
        importlib.import_module(name).add_parser(subparsers)
    add_environment_notes(parser)  # before apply_environment: the examples are the built-in defaults
    apply_environment(parser, os.environ if environ is None else environ)
    return parser


TOP_EPILOG = """\
Run `tat <command> --help` for a command's options. Every option of every command can also
be given as TAT_<OPTION>, the option's name in upper case with dashes as underscores (e.g.
TAT_NODES=16 for --nodes 16): the command line wins, a list takes commas or spaces, and a
flag is on for 1, true, yes or on. TAT_LOG_FORMAT=json makes the services log one JSON
object per line.

Shell completion of the commands and their options:
  eval "$(tat completion bash)"       # in ~/.bashrc
  tat completion zsh > ~/.zfunc/_tat  # with fpath+=(~/.zfunc) before compinit
"""

ENV_PREFIX = "TAT_"
PREFERRED_EXAMPLE = ("--nodes", "16")
"""The environment example a command with this option shows (the README's, and a value one
would change), rather than its first option's."""


def environment_note(parser: argparse.ArgumentParser) -> str | None:
    """The paragraph that ends a command's help: its options can come from TAT_* variables,
    shown with one of its own (None for a parser without options, such as `tat access`,
    whose subcommands have them)."""
    actions = [a for a in parser._actions if env_name(a) is not None]
    if not actions:
        return None
    rule = "Every option can also be given as TAT_<OPTION> (upper case, dashes as underscores)"
    takes_value = [a for a in actions if a.nargs != 0]
    flag, value = PREFERRED_EXAMPLE
    preferred = [a for a in takes_value if flag in a.option_strings]
    if preferred:
        example = preferred[0]
    elif takes_value:
        example = takes_value[0]
        flag, value = next(o for o in example.option_strings if o.startswith("--")), sample_value(example)
    else:  # flags alone (none so far)
        return textwrap.fill(f"{rule}, a flag on with {'/'.join(TRUE_WORDS)}; the command line wins.", 78)
    return textwrap.fill(f"{rule}, e.g. {env_name(example)}={value} for {flag} {value}; the command line wins.", 78)


def sample_value(action: argparse.Action) -> str:
    """A value to show for option `action` in an example: its default where it has a plain one
    (a real value reads better than a placeholder), else its first choice, else its metavar."""
    default = action.default
    if default not in (None, argparse.SUPPRESS) and not isinstance(default, (bool, list, tuple)):
        return str(default)
    if action.choices:
        return str(next(iter(action.choices)))
    return action.metavar if isinstance(action.metavar, str) else action.dest.upper()


def add_environment_notes(parser: argparse.ArgumentParser) -> None:
    """End the help of every subcommand (and theirs, for commands with subcommands) with its
    `environment_note`, after any epilog it has (a blank line between)."""
    for action in parser._actions:
        if not isinstance(action, argparse._SubParsersAction):
            continue
        for sub in set(action.choices.values()):
            note = environment_note(sub)
            if note is not None:
                sub.epilog = f"{sub.epilog.rstrip()}\n\n{note}" if sub.epilog else note
            add_environment_notes(sub)


def env_name(action: argparse.Action) -> str | None:
    """TAT_CONNECT for --connect; None for positionals and --help-like actions."""
    longs = [o for o in action.option_strings if o.startswith("--")]
    if not longs or action.dest in (argparse.SUPPRESS, "help"):
        return None
    return ENV_PREFIX + longs[0][2:].replace("-", "_").upper()


TRUE_WORDS = ("1", "true", "yes", "on")
"""What turns a flag on from the environment (TAT_SECURE=yes); any other word turns it off."""


def apply_environment(parser: argparse.ArgumentParser, environ: Mapping[str, str]) -> None:
    """Turn TAT_* variables into the defaults of every subcommand's options."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in set(action.choices.values()):
                apply_environment(sub, environ)
            continue
        name = env_name(action)
        if name is None or name not in environ:
            continue
        value = environ[name]
        truthy = value.strip().lower() in TRUE_WORDS
        if isinstance(action, argparse.BooleanOptionalAction):
            action.default = truthy
        elif isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            action.default = truthy if isinstance(action, argparse._StoreTrueAction) else not truthy
        elif isinstance(action, argparse._CountAction):  # -v: argparse adds 1 to the default, so a number
            action.default = int(value.strip()) if value.strip().isdigit() else int(truthy)  # TAT_VERBOSE=2: -vv
        elif action.nargs in ("*", "+") or isinstance(action, argparse._AppendAction):
            convert = cast(Callable[[str], Any], action.type or str)
            try:
                action.default = [convert(v) for v in re.split(r"[,\s]+", value.strip()) if v]
            except (argparse.ArgumentTypeError, ValueError) as exc:
                print(f"tat: {name}={value!r}: {exc}", file=sys.stderr)
                raise SystemExit(2) from None
        else:
            action.default = value  # argparse applies `type` to string defaults
        action.required = False


def main(argv: list[str] | None = None) -> int:
    """Parse `argv` and run the chosen command; a UserError is its one line on stderr and its
    exit code, anything else propagates with its traceback."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(exc.line(args.command), file=sys.stderr, flush=True)
        return exc.code


if __name__ == "__main__":
    sys.exit(main())
