"""`tat export`: a kept weights version as models that load without this project.

    tat export --version best --out exported/

writes `exported/model.keras` (Keras 3's format: `keras.saving.load_model`) and
`exported/saved_model/` (a TensorFlow SavedModel: `m = tf.saved_model.load(...)`, then
`m.serve(x)`; keep `m` referenced while serving), both
built from Keras's own layers only. Their input is the thesis's [B, 13, 13, 8] tensor
(`tat.sim.observation`); the outputs are the raw heads: policy logits (mask the invalid
actions before the softmax) and the value in units of the architecture's value_scale
seconds, both written to `exported/model.json`.

The version comes from the run's evaluator store, runs/<run>/eval as `tat run` lays a run
out (`--run`, `--dir`; `--store DIR` names a store directly). The store, the version and
--out are checked before TensorFlow loads (seconds), so a mistake is told at once.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from tat.bus.errors import UserError
from tat.bus.runfiles import add_run_args, store_of
from tat.bus.schemas import Weights
from tat.evaluator.kept import find_weights, network_of

if TYPE_CHECKING:
    from tat.net.network import Inference


def version_arg(text: str) -> int | str:
    if text == "best":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither 'best' nor a version number") from None
    if value < 0:
        raise argparse.ArgumentTypeError("a version number is >= 0")
    return value


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat export`."""
    p = subparsers.add_parser("export", help="write a kept weights version as a Keras model and a SavedModel",
                              description=__doc__.split("\n\n")[0])
    add_run_args(p)
    p.add_argument("--store", type=Path, default=None, metavar="DIR",
                   help="the evaluator's store, whose weights/ holds the kept versions (default <dir>/eval: the "
                        "run's; given, it wins over --run and --dir)")
    p.add_argument("--version", type=version_arg, default="best", help="best, or a kept version number (default best)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder to write model.keras and saved_model/ to")
    p.set_defaults(func=run)


def export(store: Path, version: int | str, out: Path) -> dict:
    """Write the models; what was written (also as out/model.json). UserError for a store
    or version that is not there or not readable, or an --out that cannot be written."""
    weights = find_weights(store, str(version))
    made = writable_folder(out)
    try:
        name, inference = network_of(weights)  # TensorFlow loads here, after every cheap check
    except UserError:
        for folder in made:  # a refused export leaves no empty folder behind
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise
    try:
        return write_models(weights, name, inference, out)
    except OSError as exc:  # the disk filled up, or --out went away meanwhile
        raise UserError(f"cannot write the models to {out}: {exc.strerror or exc}", option="--out") from None


def writable_folder(out: Path) -> list[Path]:
    """Make `out` (and its parents) if needed, the folders made, deepest first; UserError if it
    cannot be a folder this process writes in."""
    made = list(itertools.takewhile(lambda folder: not folder.exists(), (out, *out.parents)))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise UserError(f"{out} is a file, not a folder: choose another --out", option="--out") from None
    except OSError as exc:
        raise UserError(f"cannot make the folder {out} ({exc.strerror or exc}): choose another --out",
                        option="--out") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise UserError(f"cannot write in {out} (permission denied): choose another --out", option="--out")
    return made


def write_models(weights: Weights, name: str, inference: Inference, out: Path) -> dict:
    """model.keras, saved_model/ and model.json of `weights` in `out`; the description."""
    model = inference.model
    model.save(out / "model.keras")
    model.export(str(out / "saved_model"), verbose=False)
    doc = {"version": weights.version, "architecture": name, "train_time_s": weights.train_time,
           "input": {"shape": [None, *inference.config.input_shape], "layout": "docs: tat.sim.observation"},
           "outputs": sorted(model.output_names if hasattr(model, "output_names") else []),
           "value_scale_s": inference.config.value_scale, "config": dataclasses.asdict(inference.config),
           "files": ["model.keras", "saved_model/"]}
    (out / "model.json").write_text(json.dumps(doc, indent=1))
    return doc


def run(args: argparse.Namespace) -> int:
    doc = export(store_of(args), args.version, args.out)
    print(f"exported version {doc['version']} ({doc['architecture']}) to {args.out}/model.keras and "
          f"{args.out}/saved_model/ (description in {args.out}/model.json)")
    return 0
