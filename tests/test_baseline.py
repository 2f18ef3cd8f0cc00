"""`tat baseline` end to end: a real server, both policies, the printed table."""
from __future__ import annotations

import subprocess
import sys


def test_baseline_prints_survival_of_both_policies() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "tat.cli", "baseline", "--episodes", "5", "--seed", "3"],
        capture_output=True, text=True, timeout=120, check=True,
    )
    rows = {line.split()[0]: line.split() for line in out.stdout.splitlines()[1:]}
    assert set(rows) == {"idle", "random"}
    for policy, cells in rows.items():
        episodes, mean, p10, p90 = int(cells[1]), *map(float, cells[2:])
        assert episodes == 5
        # The horde arrives at ~15 s; nobody survives the first minute without defences.
        assert 10 < p10 <= mean <= p90 < 60, (policy, cells)
    assert "episode 5/5" in out.stderr


def test_baseline_rejects_bad_input() -> None:
    out = subprocess.run([sys.executable, "-m", "tat.cli", "baseline", "--episodes", "0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "argument --episodes: must be at least 1, not 0" in out.stderr
