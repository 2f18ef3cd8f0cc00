"""The chaos suite, short: `tat chaos` with one fault of every kind, on the real system.

`make chaos` runs the long schedule (docs/reliability.md); this is the bounded version that
`make test` runs: nine faults over two minutes, and the books must balance."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from support.bus import PYTHON
from tat.chaos_schedule import KINDS, ChaosConfig, schedule

pytestmark = pytest.mark.slow  # `make test-fast` leaves it out


def test_the_schedule_is_seeded_spaced_and_covers_every_kind() -> None:
    config = ChaosConfig(seed=3, faults=10, duration_s=300, min_gap_s=20)
    faults = schedule(config, ["actor-0", "actor-1"])
    assert [(f.at_s, f.kind, f.target) for f in faults] == \
        [(f.at_s, f.kind, f.target) for f in schedule(config, ["actor-0", "actor-1"])]
    assert {f.kind for f in faults} == set(KINDS) and len(faults) == 10
    times = [f.at_s for f in faults]
    assert times == sorted(times) and 0 <= times[0] and times[-1] <= 300
    assert all(b - a >= 20 - 0.1 for a, b in zip(times, times[1:]))
    assert {f.target for f in faults if f.kind in ("kill-actor", "kill-server")} <= {"actor-0", "actor-1"}
    assert schedule(ChaosConfig(seed=4, faults=10, duration_s=300), ["actor-0"]) != faults
    with pytest.raises(ValueError, match="cannot hold"):
        ChaosConfig(faults=10, duration_s=100, min_gap_s=20)


def test_the_system_survives_one_fault_of_every_kind_and_loses_nothing(tmp_path: Path) -> None:
    cmd = [PYTHON, "-m", "tat.cli", "chaos", "--faults", str(len(KINDS)), "--duration", "120", "--min-gap", "15",
           "--stall", "15", "--cut", "20", "--settle", "20", "--seed", "2", "--dir", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    report = json.loads((tmp_path / "chaos.json").read_text())
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert all(report["checks"].values()) and not report["problems"]
    assert sorted(f["kind"] for f in report["faults"]) == sorted(KINDS)
    assert all(f["recovery_s"] is not None and f["recovery_s"] >= 0 for f in report["faults"])
    books = report["books"]
    assert books["lost"] == 0 and books["stored_twice"] == 0 and books["episodes_finished"] > 10
    freeze = next(f for f in report["faults"] if f["kind"] == "stall-replay")
    assert freeze["resendable"] > 0 and freeze["copies"] > 0  # episodes sent during the freeze came twice, once kept
    assert books["duplicates_dropped_by_the_replay"] >= freeze["copies"]
    assert books["stored_from_the_ledgers"] + books["still_spooled"] >= books["episodes_finished"]
    assert len(books["learner_identities"]) == 1 and books["learner_starts"] >= 2  # killed once, so started twice
    assert not report["left_running"]
    rogue = books["rogue"]  # the rogue peer (tat.rogue) sent its bursts meanwhile, and none of it stuck
    assert sum(rogue["sent"].values()) >= 100 and rogue["squatted"] >= 1
    assert rogue["rogue_episodes_stored"] == 0 and not rogue["squatted_altered"]
    assert not rogue["restarts_no_fault_explains"] and not rogue["logs_with_faults"]
