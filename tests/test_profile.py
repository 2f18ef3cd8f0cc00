"""The profile's side-by-side run of another revision's search code (`tat.actor.search_revision`)."""
from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

from tat.actor import mcts
from tat.actor.search_revision import _older_config, search_code

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Older:
    considered: int = 16


@dataclass(frozen=True)
class Newer:
    considered: int = 16
    spread_floor: float = 0.0


def test_a_setting_the_old_code_lacks_is_dropped_at_its_default_and_refused_otherwise():
    build = _older_config(Older, Newer)
    assert build(considered=8, spread_floor=0.0) == Older(considered=8)
    with pytest.raises(ValueError, match="no spread_floor"):
        build(considered=8, spread_floor=5.0)


def test_search_code_of_a_revision_builds_what_the_search_asks_for_and_restores_today_s():
    inside = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if inside.returncode != 0:
        pytest.skip("not a git checkout")
    today = (mcts.GumbelRoot, mcts.GumbelConfig, mcts.RedundancyIndex)
    with search_code(inside.stdout.strip()):
        config = mcts.GumbelConfig(considered=4, c_visit=50.0, c_scale=0.1, spread_floor=0.0)
        assert type(config).__module__.startswith("tat.actor._at_")
        assert mcts.GumbelRoot is not today[0]
    assert (mcts.GumbelRoot, mcts.GumbelConfig, mcts.RedundancyIndex) == today
