"""`tat export`: a kept weights version as models that load without this project.

    tat export --store runs/default/eval --version best --out exported/

writes `exported/model.keras` (Keras 3's format: `keras.saving.load_model`) and
`exported/saved_model/` (a TensorFlow SavedModel: `m = tf.saved_model.load(...)`, then
`m.serve(x)`; keep `m` referenced while serving), both
built from Keras's own layers only. Their input is the thesis's [B, 13, 13, 8] tensor
(`tat.sim.observation`); the outputs are the raw heads: policy logits (mask the invalid
actions before the softmax) and the value in units of the architecture's value_scale
seconds, both written to `exported/model.json`.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from tat.bus.lifecycle import import_tensorflow
from tat.evaluator.config import EvalConfig
from tat.evaluator.kept import KeptWeights
from tat.net.weights import Networks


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
    p.add_argument("--store", type=Path, default=EvalConfig.store, metavar="DIR",
                   help=f"the evaluator's store, whose weights/ holds the kept versions (default {EvalConfig.store})")
    p.add_argument("--version", type=version_arg, default="best", help="best, or a kept version number (default best)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write model.keras and saved_model/ to")
    p.set_defaults(func=run)


def export(store: Path, version: int | str, out: Path) -> dict:
    """Write the models; what was written (also as out/model.json)."""
    import_tensorflow()

    weights = KeptWeights(store).load(version)
    name, inference = Networks().load(weights)
    out.mkdir(parents=True, exist_ok=True)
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
    try:
        doc = export(args.store, args.version, args.out)
    except FileNotFoundError as exc:
        print(f"tat export: {exc}", file=sys.stderr)
        return 1
    print(f"exported version {doc['version']} ({doc['architecture']}) to {args.out}/model.keras and "
          f"{args.out}/saved_model/ (description in {args.out}/model.json)")
    return 0
