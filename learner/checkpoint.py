"""Learner checkpoints: written whole into a temporary directory, then renamed into place.

    <dir>/ckpt-000000000007/arrays.npz   model/NNNN, optimizer/NNNN, target/NNNN (DQN)
                           meta.json    progress, agent, network, fingerprint, time

A rename within one filesystem is atomic, so `ckpt-*` directories are always complete; a
crash mid-write leaves only a `.tmp-*` directory, removed at the next save or load. Files
and directories are fsynced before and after the rename, so a checkpoint that `save`
returned survives a power cut. The newest `KEEP` checkpoints are kept: if the last one
cannot be read, the one before it is used. No pickle: arrays load with allow_pickle=False.
The weights and the optimizer's state are this project's arrays (np.savez), not Keras's own
checkpoint format, so the folder rename is what makes them atomic.

The small files beside them (`learner-identity`, `published-version`) are replaced whole by
`write_atomically` (a synced temporary file, a rename, a synced folder), so a power cut never
leaves one empty; one found unreadable anyway stops the learner, naming the file.
"""
from __future__ import annotations

import json
import logging
import os
import re
import secrets
import shutil
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tat.bus.lifecycle import TMP_PREFIX, fsync_folder, replace_durably, write_atomically
from tat.bus.wire import NAME

log = logging.getLogger(__name__)

KEEP = 2
PREFIX = "ckpt-"
_NAME = re.compile(r"ckpt-(\d{12})")
FORMAT = 1
"""Bumped when the layout of a checkpoint changes."""


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used by this learner (unreadable, or another architecture)."""


@dataclass(frozen=True)
class Checkpoint:
    """Everything a learner needs to continue where it stopped."""

    meta: dict[str, Any]
    """JSON-able: "progress" (schedule.Progress.to_dict), "agent", "network", "fingerprint"."""
    model: list[np.ndarray]
    optimizer: list[np.ndarray]
    target: list[np.ndarray] | None = None
    """DQN's target network."""


def _numbered(directory: Path) -> list[tuple[int, Path]]:
    """Complete checkpoints, oldest first."""
    out = []
    for p in directory.iterdir() if directory.is_dir() else ():
        m = _NAME.fullmatch(p.name)
        if m and p.is_dir():
            out.append((int(m.group(1)), p))
    return sorted(out)


def _remove_partial(directory: Path) -> None:
    """Checkpoint folders a crash left half-made. Not the small files' temporaries: one found
    may be a running learner's, written this moment (a crash leaves at most one per write
    cut short, a few bytes, which nothing reads)."""
    for p in directory.glob(TMP_PREFIX + "*"):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)


def newest_path(directory: Path) -> Path | None:
    """The newest complete checkpoint's folder in `directory`, if any."""
    numbered = _numbered(directory)
    return numbered[-1][1] if numbered else None


def save(directory: Path, ckpt: Checkpoint) -> Path:
    """Write `ckpt` as the newest checkpoint in `directory`; its path. OSError (a full or
    read-only disk) leaves the directory as it was."""
    directory.mkdir(parents=True, exist_ok=True)
    _remove_partial(directory)
    existing = _numbered(directory)
    seq = existing[-1][0] + 1 if existing else 1
    final = directory / f"{PREFIX}{seq:012d}"
    tmp = directory / f"{TMP_PREFIX}{final.name}-{os.getpid()}"
    tmp.mkdir()
    try:
        arrays: dict[str, Any] = {f"model/{i:04d}": a for i, a in enumerate(ckpt.model)}
        arrays.update({f"optimizer/{i:04d}": a for i, a in enumerate(ckpt.optimizer)})
        if ckpt.target is not None:
            arrays.update({f"target/{i:04d}": a for i, a in enumerate(ckpt.target)})
        with open(tmp / "arrays.npz", "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        meta = {**ckpt.meta, "format": FORMAT, "saved": time.time()}
        with open(tmp / "meta.json", "w") as f:
            json.dump(meta, f, indent=1, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        fsync_folder(tmp)
    except OSError:  # a full disk: leave no partial checkpoint behind, the previous ones stay
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    replace_durably(tmp, final)  # `final` is new: the rename cannot land on an older checkpoint
    for _, old in existing[:max(0, len(existing) + 1 - KEEP)]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _read(path: Path) -> Checkpoint:
    with open(path / "meta.json") as f:
        meta = json.load(f)
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {meta.get('format')!r}, expected {FORMAT}")
    groups: dict[str, list[tuple[str, np.ndarray]]] = {"model": [], "optimizer": [], "target": []}
    with np.load(path / "arrays.npz", allow_pickle=False) as z:
        for key in z.files:
            group, _, index = key.partition("/")
            if group not in groups or not index.isdigit():
                raise CheckpointError(f"{path}: unexpected array {key!r}")
            groups[group].append((index, z[key]))
    model, optimizer, target = ([a for _, a in sorted(groups[g])] for g in ("model", "optimizer", "target"))
    return Checkpoint(meta, model, optimizer, target or None)


def load_latest(directory: Path) -> tuple[Path, Checkpoint] | None:
    """The newest readable checkpoint in `directory` (None if there is none)."""
    if not directory.is_dir():
        return None
    _remove_partial(directory)
    for _, path in reversed(_numbered(directory)):
        try:
            return path, _read(path)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, CheckpointError) as exc:
            log.warning("checkpoint %s unreadable, trying an older one: %s", path, exc)
    return None


# === What else the checkpoint directory holds ======================================

IDENTITY_FILE = "learner-identity"
"""In the checkpoint directory: the learner's identity and how many times it started (JSON)."""


def start_identity(directory: Path | None, learner_id: str) -> tuple[str, int]:
    """(identity, start count) for a learner starting now: the checkpoint directory's identity
    with its count raised by one (saved before anything is published), or a new identity
    (`<id>.<random hex>`) for a new directory or none.

    A file that is there but cannot be read (empty, garbled) raises CheckpointError naming
    it, never a new identity in silence: receivers follow the identity they took versions
    from, and a stranger's would be refused until the old one had been silent for a while.
    It is written atomically, so only damage or a hand makes one."""
    fresh = f"{learner_id[:40]}.{secrets.token_hex(6)}"
    if directory is None:
        return fresh, 1
    path = Path(directory) / IDENTITY_FILE
    try:
        doc = json.loads(path.read_text())
        identity, boots = doc["identity"], doc["boots"]
        if not isinstance(identity, str) or not NAME.fullmatch(identity) or not isinstance(boots, int):
            raise ValueError("identity or boots of the wrong type")
    except FileNotFoundError:
        identity, boots = fresh, 0
    except (OSError, ValueError, KeyError, TypeError) as exc:
        why = "it is empty" if path.is_file() and path.stat().st_size == 0 else str(exc)
        raise CheckpointError(f"{path} cannot be read ({why}): receivers follow the identity it held; "
                              "restore it, or delete it together with the checkpoints to start a new run") from None
    write_atomically(path, json.dumps({"identity": identity, "boots": boots + 1}) + "\n")
    return identity, boots + 1


PUBLISHED_FILE = "published-version"
"""In the checkpoint directory: the highest version this learner ever published."""


def published_version(directory: Path) -> int:
    """The highest version published from `directory`, 0 if it has no record (a new run).

    A record that is there but cannot be read (empty, garbled, unreadable) raises
    CheckpointError naming the file rather than falling back: receivers refuse any version at
    or below the highest they took, so a guess too low (0, or the checkpoint's version) would
    have every version the restart publishes ignored in silence, and no guess is known to be
    high enough. `record_published` writes it atomically, so only damage or a hand makes one."""
    path = Path(directory) / PUBLISHED_FILE
    try:
        text = path.read_text()
    except FileNotFoundError:
        return 0
    except OSError as exc:
        raise CheckpointError(f"{path} cannot be read ({exc.strerror or exc}): {_UNKNOWN_VERSION}") from None
    try:
        version = int(text.strip())
        if version < 0:
            raise ValueError("negative")
    except ValueError:
        raise CheckpointError(f"{path} holds {text[:40]!r}, not a version: {_UNKNOWN_VERSION}") from None
    return version


_UNKNOWN_VERSION = ("a restart could number its versions below ones receivers already took, and they would ignore "
                    "them; write into it a version at least as high as any this run published (the newest the "
                    "dashboard shows, plus a margin: higher is safe), or delete the checkpoint directory to start "
                    "a new run")


def record_published(directory: Path, version: int) -> None:
    """Note `version` as published (before it goes out): atomically and durably."""
    write_atomically(Path(directory) / PUBLISHED_FILE, f"{version}\n")
