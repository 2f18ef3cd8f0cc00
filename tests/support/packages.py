"""The package's folders as pyproject.toml maps them (its package-dir): the one list that
setuptools, `make lint`, `make typecheck` and the tests read."""
from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent


def setuptools_table() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def package_folders() -> dict[str, str]:
    """Folder -> package (sim/python -> tat.sim, tat -> tat, ...), in pyproject's order."""
    return {folder: package for package, folder in setuptools_table()["package-dir"].items()}
