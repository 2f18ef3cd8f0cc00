"""`tat run`'s settings: checked before anything starts, saved in <dir>/run.json at the first
start, and the saved ones used on resume, where a contradicting flag is refused in one line;
and the weights' signing keys, made in <dir>/keys at the first start and kept by a resume."""
from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from tat.bus.schemas import Weights
from tat.bus.signing import Signer, Verifier
from tat.cli import build_parser
from tat.run import RUN_FILE, RunConfig, RunSettingsError, resolve, save_settings, start_services


def _resolve(*argv: str) -> tuple[RunConfig, bool]:
    return resolve(build_parser({}).parse_args(["run", *argv]), RunConfig())


def test_a_run_resumes_with_its_saved_settings(tmp_path: Path) -> None:
    d = tmp_path / "nc3"
    first, resumed = _resolve("--run", "nc3", "--network", "tiny", "--nodes", "40", "--dir", str(d))
    assert not resumed and (first.network, first.nodes, first.run) == ("tiny", 40, "nc3")
    save_settings(first)
    assert json.loads((d / RUN_FILE).read_text())["network"] == "tiny"
    again, resumed = _resolve("--dir", str(d))  # what the resume hint prints
    assert resumed and again == first
    more, _ = _resolve("--dir", str(d), "--actors", "3", "--nodes", "40")  # safe, and the same M
    assert more.actors == 3 and more.nodes == 40 and more.network == "tiny"


def test_a_run_from_before_a_setting_resumes_as_it_was_made(tmp_path: Path) -> None:
    """A run.json written before --root-selection existed (the search was UCT's then) resumes
    with the UCT root, not today's default, and a compare.json of that time is the same
    comparison; with the key, the saved value counts."""
    d = tmp_path / "old"
    save_settings(_resolve("--dir", str(d), "--nodes", "500")[0])
    doc = json.loads((d / RUN_FILE).read_text())
    assert doc.pop("root_selection") == RunConfig().root_selection == "gumbel"
    (d / RUN_FILE).write_text(json.dumps(doc))
    old, resumed = _resolve("--dir", str(d))
    assert resumed and (old.root_selection, old.nodes) == ("uct", 500)
    with pytest.raises(RunSettingsError, match="started with --root-selection uct"):
        _resolve("--dir", str(d), "--root-selection", "gumbel")
    doc["root_selection"] = "gumbel"
    (d / RUN_FILE).write_text(json.dumps(doc))
    assert _resolve("--dir", str(d))[0].root_selection == "gumbel"


def test_a_resume_keeps_the_runs_own_port_and_dashboard(tmp_path: Path) -> None:
    d = tmp_path / "elsewhere"
    save_settings(_resolve("--dir", str(d), "--port", "7500", "--dashboard", "127.0.0.1:8090")[0])
    again, _ = _resolve("--dir", str(d))
    assert (again.port, again.dashboard) == (7500, "127.0.0.1:8090")
    off, _ = _resolve("--dir", str(d), "--dashboard", "off")
    assert off.dashboard is None and off.port == 7500


def test_a_contradicting_flag_is_refused_naming_what_to_do(tmp_path: Path) -> None:
    d = tmp_path / "nc3"
    save_settings(_resolve("--run", "nc3", "--network", "tiny", "--dir", str(d))[0])
    with pytest.raises(RunSettingsError, match=r"started with --network tiny; this command asks for --network "
                                               r"default\. Resume it with `tat run --dir"):
        _resolve("--dir", str(d), "--network", "default")


def test_bad_settings_are_refused_before_anything_starts(tmp_path: Path) -> None:
    d = tmp_path / "bad"
    done = subprocess.run([sys.executable, "-m", "tat.cli", "run", "--dir", str(d), "--games", "0", "--actors", "0",
                           "--dashboard", "foo"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "--games must be at least 1" in done.stderr and "--actors" in done.stderr and "--dashboard" in done.stderr
    assert not d.exists()  # nothing started, nothing written


@pytest.mark.parametrize("field, value, flag", [
    ("eval_episodes", 0, "--eval-episodes"), ("eval_every", 0, "--eval-every"), ("value_mix", 2.0, "--value-mix"),
    ("network", "big", "--network"), ("schedule", "z", "--schedule"), ("max_time", 0.0, "--max-time"),
    ("weights_average", 1.0, "--weights-average"), ("nodes", 0, "--nodes"), ("rollout_weight", 2.0, "--rollout-weight"),
    ("root_selection", "puct", "--root-selection"), ("publish_every", 0, "--publish-every"),
    ("value_bootstrap", -1, "--value-bootstrap")])
def test_the_services_check_their_settings_and_the_run_says_its_own_flag(field: str, value: object, flag: str) -> None:
    with pytest.raises(RunSettingsError) as exc:  # the service config's own check, not a copy in RunConfig
        RunConfig(**{field: value})
    assert str(exc.value).startswith(flag + " "), str(exc.value)
    assert str(exc.value).count(flag) == 1  # said once even when two services check it (agent, max_time)


class Recorder:
    """A Supervisor that starts nothing: the command line of each service a run would start."""

    def __init__(self) -> None:
        self.started: dict[str, list[str]] = {}

    def start(self, name: str, command: str, *args: str) -> None:
        self.started[name] = [command, *args]


def test_the_first_start_makes_the_signing_keys_and_a_resume_keeps_them(tmp_path: Path) -> None:
    """Always, not only with --secure: the learner gets --signing-key, every consumer --weights-key."""
    c, _ = _resolve("--dir", str(tmp_path / "r"), "--actors", "2")
    first = Recorder()
    start_services(first, c)
    keys = c.signing
    assert keys.directory == tmp_path / "r" / "keys" and stat.S_IMODE(keys.private.stat().st_mode) == 0o600
    parse = build_parser({}).parse_args
    assert parse(first.started["learner"]).signing_key == keys.private
    for name in ("eval", "actor-0", "actor-1"):
        assert parse(first.started[name]).weights_key == keys.public, name
    pair = keys.private.read_bytes(), keys.public.read_bytes()
    start_services(Recorder(), c)  # the resume
    assert (keys.private.read_bytes(), keys.public.read_bytes()) == pair
    assert Verifier.load(keys.public).verify(Signer.load(keys.private).signed(Weights(1, "fp", ())))
