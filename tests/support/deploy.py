"""What the deployment tests share: the CLI contract, and docker-compose.yml and the
Dockerfile as data (tests/test_deploy.py, tests/test_deploy_k8s.py)."""
from __future__ import annotations

import argparse
import functools
import re
from pathlib import Path

import yaml

from tat.cli import build_parser

REPO = Path(__file__).resolve().parents[2]
COMPOSE = REPO / "docker-compose.yml"
DEPLOY = REPO / "deploy"

# The services' flags as the issue "Deployment" gives them; a command registered in
# tat.cli is checked against its real parser instead, so drift shows up here.
CONTRACT: dict[str, set[str]] = {
    "router": {"--listen"},
    "replay": {"--store", "--connect", "--run"},
    "learner": {"--connect", "--checkpoint-dir", "--log-dir", "--dashboard", "--agent", "--run"},
    "eval": {"--connect", "--run"},
    "actor": {"--agent", "--games", "--connect", "--run", "--id"},
}
SERVICES = {"router": "router", "replay": "replay", "learner": "learner", "evaluator": "eval", "actor": "actor"}
"""Compose service (and Kubernetes workload) name -> `tat` command."""


@functools.cache
def subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


def registered_commands() -> set[str]:
    return set(subparsers())


@functools.cache
def cli_flags(command: str) -> frozenset[str]:
    """Long options of `tat <command>`: its real parser once registered, else the contract."""
    if command not in subparsers():
        return frozenset(CONTRACT[command])
    return frozenset(o for a in subparsers()[command]._actions for o in a.option_strings if o.startswith("--"))


def env_name(flag: str) -> str:
    """--checkpoint-dir -> TAT_CHECKPOINT_DIR."""
    return "TAT_" + flag.lstrip("-").upper().replace("-", "_")


def allowed_env(command: str) -> set[str]:
    return {env_name(f) for f in cli_flags(command)}


INTERPOLATION = re.compile(r"\$\{(\w+)(?::?-([^}]*))?\}")


def defaults(value):
    """The file as deployed with no host variables set: ${VAR:-default} -> default."""
    if isinstance(value, dict):
        return {k: defaults(v) for k, v in value.items()}
    if isinstance(value, list):
        return [defaults(v) for v in value]
    if isinstance(value, str):
        return INTERPOLATION.sub(lambda m: m.group(2) or "", value)
    return value


def load_compose() -> dict:
    return defaults(yaml.safe_load(COMPOSE.read_text()))


def instructions(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with comments dropped and continuation lines joined."""
    text = re.sub(r"^\s*#.*\n", "", path.read_text(), flags=re.M).replace("\\\n", " ")
    return [(line.split(None, 1)[0].upper(), line.split(None, 1)[1].strip())
            for line in text.splitlines() if line.strip()]


def dockerfile_stages() -> list[list[tuple[str, str]]]:
    """The Dockerfile's instructions, one list per stage (FROM first, ARGs resolved)."""
    args: dict[str, str] = {}
    out: list[list[tuple[str, str]]] = []
    for ins, rest in instructions(DEPLOY / "Dockerfile"):
        if ins == "ARG" and not out and "=" in rest:
            key, value = rest.split("=", 1)
            args[key] = value
        if ins == "FROM":
            rest = re.sub(r"\$\{?(\w+)\}?", lambda m: args.get(m.group(1), m.group(0)), rest)
            out.append([])
        if out:
            out[-1].append((ins, rest))
    return out


def image_uid(stages) -> int:
    users = [rest for ins, rest in stages[-1] if ins == "USER"]
    return int(users[-1].split(":")[0])
