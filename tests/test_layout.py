"""The folders are the architecture: every import goes down the layers of the README's
"What is where", and no module imports itself back through others (no cycles).

Read from the source with `ast` (imports inside functions included), so the check needs
nothing installed and sees what a structure tool sees."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from support.packages import package_folders, setuptools_table

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = package_folders()
"""Folder -> package: pyproject.toml's package-dir, the one mapping rule."""
LAYERS = [["tat.sim"], ["tat.bus"], ["tat.net"], ["tat.actor", "tat.replay"], ["tat.dashboard", "tat.evaluator"],
          ["tat.learner"], ["tat"], ["tat.bench"]]
"""Bottom up; a package may import its own layer's packages only if it is itself (services
do not import each other sideways) and any package of a lower layer."""
LEVEL = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


def modules() -> dict[str, Path]:
    out = {}
    for folder, pkg in FOLDERS.items():
        for path in sorted((ROOT / folder).glob("*.py")):
            out[pkg if path.stem == "__init__" else f"{pkg}.{path.stem}"] = path
    return out


def package_of(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 and ".".join(parts[:2]) in LEVEL else "tat"


def imports(path: Path, known: dict[str, Path]) -> set[str]:
    """The project's modules `path` imports (a `from pkg import module` counts as the module)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("tat"):
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                found.add(sub if sub in known else node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("tat")}
    return {m for m in found if m in known}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    known = modules()
    return {m: imports(p, known) - {m} for m, p in known.items()}


def test_every_folder_is_a_layer(graph) -> None:
    assert {package_of(m) for m in graph} == set(LEVEL)


def test_imports_only_go_down_the_layers(graph) -> None:
    backward = sorted(f"{a} -> {b}" for a, targets in graph.items() for b in targets
                      if package_of(a) != package_of(b) and LEVEL[package_of(b)] >= LEVEL[package_of(a)])
    assert backward == []


def test_no_module_imports_itself_back(graph) -> None:
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append(" -> ".join(path[path.index(n):] + [n]))
            elif n not in state:
                visit(n, path + [n])
        state[m] = 2
    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == []


HEAVY = ("tensorflow", "keras", "zenoh", "matplotlib")
"""Libraries that take seconds to load or open sockets: only a command's `run` loads them."""


def test_the_command_line_loads_no_heavy_library() -> None:
    """`tat --help` builds every command's parser from the services' light config modules
    (`tat.bus.options`), so it must not load what a service needs to run."""
    code = ("import sys; from tat.cli import build_parser; build_parser({}); "
            f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "", f"`tat --help` loads {out.stdout.strip()}"


def imported(node: ast.Import | ast.ImportFrom, known: dict[str, Path]) -> set[str]:
    """What one import statement loads: top-level library names and the project's modules."""
    if isinstance(node, ast.Import):
        return {a.name if a.name in known else a.name.split(".")[0] for a in node.names}
    module = node.module or ""
    if not module.startswith("tat"):
        return {module.split(".")[0]}
    return {f"{module}.{a.name}" if f"{module}.{a.name}" in known else module for a in node.names}


def test_imports_inside_functions_are_only_the_heavy_ones() -> None:
    """Every import is at the top of its module, except those of a HEAVY library or of a
    module that loads one at its top (found here): they wait for the function that needs
    them, so that `tat --help` and the light modules stay light."""
    known = modules()
    trees = {m: ast.parse(p.read_text()) for m, p in known.items()}
    top = {m: set().union(*[imported(n, known) for n in t.body if isinstance(n, (ast.Import, ast.ImportFrom))])
           for m, t in trees.items()}
    heavy = set(HEAVY)
    while True:  # a module is heavy if its top imports something heavy
        grown = heavy | {m for m, names in top.items() if names & heavy}
        if grown == heavy:
            break
        heavy = grown
    light_inside = sorted(
        f"{known[m].relative_to(ROOT)}:{n.lineno} {ast.unparse(n)}"
        for m, t in trees.items() for f in ast.walk(t) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
        for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom)) and not imported(n, known) & heavy)
    assert light_inside == [], "move these imports to the top of their module"


def test_one_list_of_the_packages():
    """pyproject.toml's package list is its package-dir's keys; every package is a layer; the
    Makefile reads the same table for lint and the type check (no list of its own)."""
    table = setuptools_table()
    assert table["packages"] == list(table["package-dir"])
    assert set(FOLDERS.values()) == set(LEVEL)
    makefile = (ROOT / "Makefile").read_text()
    assert '["tool"]["setuptools"]["package-dir"]' in makefile
    assert "ruff check $(FOLDERS) tests" in makefile
    assert "bus net" not in makefile, "a folder list written out in the Makefile"
