"""A run's run.json: the settings it was started with and the provenance of every start, so
that a resume starts with the same settings, `tat run --from` copies them into a new run, and
the run can be repeated (`tat run --from <dir>/run.json --seed <its seed>`)."""
from __future__ import annotations

import json
import secrets
import time
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from tat.bus.lifecycle import write_atomically
from tat.machine import provenance
from tat.run_config import RunConfig, RunSettingsError

RUN_FILE = "run.json"
PROVENANCE = "provenance"
"""run.json's record of where and with what code the run ran: its first start's, and one per
resume under "resumes" (`save_settings`)."""
SAFE_ON_RESUME = frozenset({"actors", "port", "dashboard", "secure"})
"""Settings a resumed run may change; every other one is the run's, kept in run.json."""
NOT_COPIED = frozenset({"run", "directory", "seed"}) | SAFE_ON_RESUME
"""What `tat run --from` does not take from the other run: where it is (name, directory), its
seed (the new run draws its own unless --seed is given) and what a resume may change (the
machine's share: actors, port, dashboard, the bus's security)."""


BEFORE_THE_SETTING = {"root_selection": "uct"}
"""What a run made before a setting existed used instead, where that is not the setting's
default now (run.json and compare.json of older runs lack the key): the Gumbel root became the
default after its option was added."""


def as_made(saved: dict[str, Any]) -> dict[str, Any]:
    """Saved settings (a run.json, a compare.json's shared ones) completed with what the run did
    for the settings that did not exist when it was saved and whose default has changed since."""
    return {**BEFORE_THE_SETTING, **saved}


def load_saved(root: Path) -> RunConfig | None:
    """The settings a run was started with (its run.json), or None for a new run."""
    path = root / RUN_FILE
    if not path.is_file():
        return None
    return read_settings(path, "; fix or delete it to start the run afresh")


def read_settings(path: Path, advice: str = "") -> RunConfig:
    """The settings in run.json file `path` (its provenance aside), as the run made them
    (`as_made`); RunSettingsError, followed by `advice`, if they cannot be used."""
    try:
        doc = json.loads(path.read_text())
        known = {f.name for f in fields(RunConfig)}
        doc = {k: v for k, v in as_made(doc).items() if k in known}
        if doc.get("directory") is not None:
            doc["directory"] = Path(doc["directory"])
        return RunConfig(**doc)
    except (OSError, ValueError, TypeError, AttributeError) as exc:
        raise RunSettingsError(f"{path} cannot be used ({exc}){advice}") from None


def save_settings(c: RunConfig, copied_from: Path | None = None) -> Path:
    """Record a start of run `c` in <dir>/run.json. The first start writes the run's settings
    (what every resume starts with) and its provenance: `tat.machine.provenance`, the start
    time (UTC, ISO 8601) and, for `--from`, the run.json copied. A later start (a resume) leaves
    the settings and that record as they are and appends its own to the provenance's
    "resumes": when, with what code, on which host, and the SAFE_ON_RESUME settings it changed."""
    path = c.root / RUN_FILE
    settings: dict[str, Any] = {f.name: getattr(c, f.name) for f in fields(RunConfig)}
    settings["directory"] = str(c.root)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        doc = None  # a first start (tat run refuses an unreadable run.json before this)
    here = provenance()
    if not isinstance(doc, dict):
        source = None if copied_from is None else copied_from / RUN_FILE if copied_from.is_dir() else copied_from
        first = {**here, "started": utc_now(), **({"from": str(source.absolute())} if source else {}), "resumes": []}
        doc = {**settings, PROVENANCE: first}
    else:
        record = dict(doc.get(PROVENANCE) or {})  # a run.json from before provenance has none
        changed = {k: settings[k] for k in sorted(SAFE_ON_RESUME) if k in doc and doc[k] != settings[k]}
        resume = {"started": utc_now(), **{k: here[k] for k in ("commit", "dirty", "host")},
                  **({"changed": changed} if changed else {})}
        doc = {**doc, PROVENANCE: {**record, "resumes": [*record.get("resumes", []), resume]}}
    write_atomically(path, json.dumps(doc, indent=1) + "\n")
    return path


def utc_now() -> str:
    """The time now in UTC, ISO 8601 to the second (as tat compare's results say it)."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def drawn_seed(c: RunConfig) -> RunConfig:
    """`c`, with a seed drawn if it has none: a new run always has one, kept in its run.json,
    so that it can be repeated. 32 bits: short enough to type after --seed."""
    return c if c.seed is not None else replace(c, seed=secrets.randbits(32))


def copy_of(source: Path, base: RunConfig, asked: dict[str, Any]) -> RunConfig:
    """A new run with the settings of the run whose run.json (or directory) is `source`, but
    for NOT_COPIED (from `base`), and what was `asked`; refused where a run is already."""
    path = source / RUN_FILE if source.is_dir() else source
    if not path.is_file():
        raise RunSettingsError(f"--from {source}: there is no {RUN_FILE} there")
    other = read_settings(path)
    copied = {f.name: getattr(other, f.name) for f in fields(RunConfig) if f.name not in NOT_COPIED}
    fresh = replace(base, **{**copied, **asked})
    if (fresh.root / RUN_FILE).is_file():
        raise RunSettingsError(f"--from starts a new run, but {fresh.root} holds one already: name another "
                               f"with --run or --dir (or resume that one with `tat run --dir {fresh.root}`)")
    return drawn_seed(fresh)


def start_index(root: Path) -> int:
    """Which start of the run in `root` this is: 0 the first, n the n-th resume, as its run.json
    counts them (`save_settings` records each start before the processes start); 0 without one."""
    try:
        record = json.loads((root / RUN_FILE).read_text()).get(PROVENANCE, {})
        return len(record.get("resumes", []))
    except (OSError, ValueError, AttributeError):
        return 0
