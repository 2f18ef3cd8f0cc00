"""The search code of another git revision, run side by side with today's in one process: the
Gumbel root and EXPIRE index `tat.actor.mcts` builds, taken from that revision for as long as
`search_code` holds (`python -m tat.actor.profile --before REV`)."""
from __future__ import annotations

import subprocess
import sys
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import MISSING, fields
from pathlib import Path

from tat.actor import mcts

SEARCH_MODULES = ("gumbel", "redundancy")
"""The search code `search_code` can take from another revision: what `tat.actor.mcts` builds
its Gumbel root (`GumbelRoot`, `GumbelConfig`) and EXPIRE index (`RedundancyIndex`) from."""
_loaded: dict[tuple[str, str], types.ModuleType] = {}


def _module_at(revision: str, name: str) -> types.ModuleType:
    """tat.actor.<name> as it was at git `revision`, loaded under a name of its own."""
    key = (revision, name)
    if key not in _loaded:
        root = Path(__file__).resolve().parent.parent
        source = subprocess.run(["git", "-C", str(root), "show", f"{revision}:actor/{name}.py"], check=True,
                                capture_output=True, text=True).stdout
        module = types.ModuleType(f"tat.actor._at_{revision}_{name}")
        sys.modules[module.__name__] = module  # dataclasses look their module up
        exec(compile(source, f"{revision}:actor/{name}.py", "exec"), module.__dict__)
        _loaded[key] = module
    return _loaded[key]


def _older_config(older: type, newer: type) -> Callable[..., object]:
    """Builds `older` from the keywords today's code passes: a field `older` lacks is dropped when
    it holds `newer`'s default (the setting did not exist then, and its default is the old
    behaviour), and refused otherwise, so that a profile never runs a setting the old code ignores."""
    known = {f.name for f in fields(older)}
    defaults = {f.name: f.default for f in fields(newer)}

    def build(**keywords: object) -> object:
        for name in set(keywords) - known:
            if keywords[name] != defaults.get(name, MISSING):
                raise ValueError(f"{older.__module__} has no {name}; it runs only with {name} at its default")
        return older(**{k: v for k, v in keywords.items() if k in known})
    return build


@contextmanager
def search_code(revision: str | None) -> Iterator[None]:
    """Searches made inside use the Gumbel root and EXPIRE index of git `revision` (None: the
    ones installed), so that old and new code run side by side in one process."""
    if revision is None:
        yield
        return
    gumbel, redundancy = (_module_at(revision, name) for name in SEARCH_MODULES)
    taken = {"GumbelRoot": gumbel.GumbelRoot, "GumbelConfig": _older_config(gumbel.GumbelConfig, mcts.GumbelConfig),
             "RedundancyIndex": redundancy.RedundancyIndex}
    saved = {name: getattr(mcts, name) for name in taken}
    for name, value in taken.items():
        setattr(mcts, name, value)
    try:
        yield
    finally:
        for name, value in saved.items():
            setattr(mcts, name, value)
