"""`tat run`'s settings: checked before anything starts, saved in <dir>/run.json at the first
start, and the saved ones used on resume, where a contradicting flag is refused in one line;
and the weights' signing keys, made in <dir>/keys at the first start and kept by a resume."""
from __future__ import annotations

import json
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tat.bus.schemas import Weights
from tat.bus.signing import Signer, Verifier
from tat.cli import build_parser
from tat.machine import KEY_PACKAGES
from tat.run import process_seeds, start_services
from tat.run_cli import resolve
from tat.run_config import RunConfig, RunSettingsError
from tat.run_settings import PROVENANCE, RUN_FILE, save_settings, start_index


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


# === Reproducibility: the seed and the provenance in run.json ============================

def _saved(directory: Path) -> dict:
    return json.loads((directory / RUN_FILE).read_text())


def test_a_new_run_draws_a_seed_records_it_and_a_resume_keeps_it(tmp_path: Path) -> None:
    d = tmp_path / "drawn"
    first, _ = _resolve("--dir", str(d))
    assert first.seed is not None and 0 <= first.seed < 2**32
    save_settings(first)
    assert _saved(d)["seed"] == first.seed
    again, resumed = _resolve("--dir", str(d))
    assert resumed and again.seed == first.seed
    with pytest.raises(RunSettingsError, match=f"started with --seed {first.seed}"):
        _resolve("--dir", str(d), "--seed", str(first.seed + 1))
    asked, _ = _resolve("--dir", str(tmp_path / "asked"), "--seed", "7")
    assert asked.seed == 7  # an asked seed is the run's, not drawn
    with pytest.raises(RunSettingsError, match="--seed must be at least 0"):
        RunConfig(seed=-1)


def test_every_process_gets_its_own_seed_on_its_command_line(tmp_path: Path) -> None:
    """Derived from the run's seed, one stream per process, the same for the same seed; a
    resume starts every process on new streams, not on the first start's games again."""
    c, _ = _resolve("--dir", str(tmp_path / "r"), "--actors", "2", "--seed", "5")
    parse = build_parser({}).parse_args
    first = Recorder()
    start_services(first, c)
    seeds = {name: parse(command).seed for name, command in first.started.items()}
    assert set(seeds) == {"replay", "learner", "eval", "actor-0", "actor-1"}
    assert all(isinstance(s, int) for s in seeds.values()) and len(set(seeds.values())) == len(seeds), seeds
    assert seeds == process_seeds(c, 0) == process_seeds(RunConfig(actors=2, seed=5), 0)
    assert process_seeds(RunConfig(actors=2, seed=6), 0)["actor-0"] not in seeds.values()  # not seed + 1 + i
    save_settings(c)
    save_settings(c)  # the first start, then a resume
    assert start_index(c.root) == 1
    resumed = Recorder()
    start_services(resumed, c)
    again = {name: parse(command).seed for name, command in resumed.started.items()}
    assert again == process_seeds(c, 1) and not set(again.values()) & set(seeds.values())


def test_run_json_says_which_code_ran_where_and_when(tmp_path: Path) -> None:
    c, _ = _resolve("--dir", str(tmp_path / "p"))
    save_settings(c)
    record = _saved(c.root)[PROVENANCE]
    assert {"commit", "dirty", "host", "cpu", "cores", "python", "packages", "started", "resumes"} <= set(record)
    assert record["commit"] is None or record["dirty"] == record["commit"].endswith("-dirty")
    assert record["cores"] >= 1 and record["python"] == ".".join(map(str, sys.version_info[:3]))
    assert len(record["packages"]) == len(KEY_PACKAGES) and record["packages"]["numpy"]
    started = time.strptime(record["started"], "%Y-%m-%dT%H:%M:%SZ")
    assert abs(time.mktime(started) - time.mktime(time.gmtime())) < 120 and record["resumes"] == []


def test_a_resume_keeps_the_first_record_and_appends_its_own(tmp_path: Path) -> None:
    d = tmp_path / "long"
    save_settings(_resolve("--dir", str(d), "--actors", "2", "--nodes", "40")[0])
    before = _saved(d)
    resumed, _ = _resolve("--dir", str(d), "--actors", "3")
    save_settings(resumed)
    after = _saved(d)
    settings = {k: v for k, v in after.items() if k != PROVENANCE}
    assert settings == {k: v for k, v in before.items() if k != PROVENANCE}  # actors still 2: the run's
    first = {k: v for k, v in after[PROVENANCE].items() if k != "resumes"}
    assert first == {k: v for k, v in before[PROVENANCE].items() if k != "resumes"}
    (resume,) = after[PROVENANCE]["resumes"]
    assert resume["changed"] == {"actors": 3} and {"started", "commit", "dirty", "host"} <= set(resume)
    old = tmp_path / "old"  # a run.json from before the provenance: resumes are recorded from now on
    save_settings(_resolve("--dir", str(old))[0])
    doc = _saved(old)
    del doc[PROVENANCE]
    (old / RUN_FILE).write_text(json.dumps(doc))
    save_settings(_resolve("--dir", str(old))[0])
    assert len(_saved(old)[PROVENANCE]["resumes"]) == 1 and start_index(old) == 1


def test_from_starts_a_new_run_with_another_runs_settings(tmp_path: Path) -> None:
    """Every setting but the other run's name, directory, seed and what a resume may change;
    the flags given win; never into a directory that holds a run."""
    source, _ = _resolve("--run", "a", "--dir", str(tmp_path / "a"), "--network", "tiny", "--nodes", "40",
                         "--root-selection", "uct", "--seed", "7", "--actors", "1", "--port", "7500")
    save_settings(source)
    copy, resumed = _resolve("--from", str(tmp_path / "a" / RUN_FILE), "--dir", str(tmp_path / "b"), "--games", "4")
    assert not resumed and (copy.network, copy.nodes, copy.root_selection, copy.games) == ("tiny", 40, "uct", 4)
    assert (copy.run, copy.root, copy.actors, copy.port) == ("default", tmp_path / "b", RunConfig().actors, 7447)
    assert copy.seed is not None and copy.seed != source.seed  # its own, drawn (a clash: 1 in 2**32)
    assert _resolve("--from", str(tmp_path / "a"), "--run", "c", "--dir", str(tmp_path / "c"),
                    "--seed", "7")[0].seed == 7  # a directory names its run.json; a seed given is taken
    save_settings(copy, copied_from=tmp_path / "a" / RUN_FILE)
    assert _saved(tmp_path / "b")[PROVENANCE]["from"] == str(tmp_path / "a" / RUN_FILE)
    with pytest.raises(RunSettingsError, match="--from starts a new run, but .* holds one already"):
        _resolve("--from", str(tmp_path / "a"), "--dir", str(tmp_path / "b"))
    with pytest.raises(RunSettingsError, match="there is no run.json there"):
        _resolve("--from", str(tmp_path / "nowhere"))
