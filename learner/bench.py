"""Training speed of the learner alone: `python -m tat.learner.bench`.

The thesis schedule's gradient step on the default network (ResNet-20 of §8.1, AlphaZero
losses, Adam), exactly as the learner runs it: `PolicyValueTrainer.train_batch` on rows of
a `Positions`, so each step includes turning compact states into the [13,13,8] input.
The positions are random but valid (field bytes, gold, target, a policy on the valid
actions, returns-to-go). TensorFlow keeps its default threads (every core), as in
`tat learner`. Per batch size: the graph is traced and run a few times untimed, then
timed in chunks of about a second; the median chunk is reported.

The device is the learner's (`tat.learner.device`): --accelerator, --mixed-precision and
--xla as `tat learner` takes them, the one chosen reported under "device". On a GPU, e.g.
`python -m tat.learner.bench --accelerator gpu --batch 256 --batch 512 --batch 1024`.

Prints one JSON document (bench/ puts it in docs/benchmarks.md).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np

from tat.bus.options import add_options, values
from tat.bus.schemas import MAX_FIELD_BYTE
from tat.learner.config import LearnerConfig, network_config
from tat.learner.device import Device, DeviceError, choose, decide
from tat.replay.messages import Positions

POOL = 8192
"""Positions to draw batches from."""
DEVICE_OPTIONS = ("accelerator", "mixed_precision", "xla")
"""The LearnerConfig fields that choose the device, options here as in `tat learner`."""


def random_positions(n: int, rng: np.random.Generator):


    valid = rng.random((n, 10)) < 0.5
    valid[:, 0] = True  # idle is always valid
    policies = rng.random((n, 10)).astype(np.float32) * valid
    policies /= policies.sum(axis=1, keepdims=True)
    return Positions(maps=rng.integers(0, MAX_FIELD_BYTE + 1, (n, 13, 13), dtype=np.uint8),
                     gold=rng.uniform(0, 200, n).astype(np.float32),
                     target=rng.integers(0, 13, (n, 2), dtype=np.uint8), valid=valid,
                     policies=policies, values=rng.uniform(0, 60, n).astype(np.float32),
                     actions=np.zeros(n, np.uint8), window=n)


def samples_per_s(batch_size: int, seconds: float, network: str, seed: int, device: Device | None = None) -> dict:
    """Median samples/s of `train_batch` over timed chunks of about a second, on `device`
    (default: the CPU in float32 without XLA, as `tat learner` trains on a CPU)."""
    import keras

    from tat.learner.training import PolicyValueTrainer, loss_scaled, make_optimizer
    from tat.net.network import build_model

    device = replace(device or decide("cpu", "off", "off", None, ()), batch_size=batch_size)
    keras.utils.set_random_seed(seed)
    net = network_config(network, "expire")
    model = build_model(net, device.dtype_policy)
    trainer = PolicyValueTrainer(model, net, loss_scaled(make_optimizer(), device.mixed_precision),
                                 xla_batch=device.xla_batch)
    rng = np.random.default_rng(seed)
    pool = random_positions(POOL, rng)
    batches = [pool.take(rng.integers(0, POOL, batch_size)) for _ in range(16)]
    for b in batches[:3]:  # trace and warm up
        trainer.train_batch(b)
    chunk = max(2, 1024 // batch_size)  # about a second of steps
    rates: list[float] = []
    steps, began = 0, time.perf_counter()
    while time.perf_counter() - began < seconds or len(rates) < 3:
        t0 = time.perf_counter()
        for i in range(chunk):
            trainer.train_batch(batches[(steps + i) % len(batches)])
        steps += chunk
        rates.append(chunk * batch_size / (time.perf_counter() - t0))
    return {"batch": batch_size, "samples_per_s": float(np.median(rates)), "steps_per_s":
            float(np.median(rates)) / batch_size, "chunks": len(rates), "steps": steps,
            "params": int(model.count_params())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tat.learner.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, action="append", help="batch size, repeatable (default 32 and 256)")
    parser.add_argument("--seconds", type=float, default=10.0, help="timed seconds per batch size")
    parser.add_argument("--network", default="default")
    parser.add_argument("--seed", type=int, default=1)
    add_options(parser, LearnerConfig, DEVICE_OPTIONS)  # `tat learner`'s own, written once
    args = parser.parse_args(argv)
    try:
        device = choose(**values(args, LearnerConfig, DEVICE_OPTIONS))
    except DeviceError as exc:
        parser.exit(2, f"{parser.prog}: {exc}\n")
    rows = [samples_per_s(b, args.seconds, args.network, args.seed, device) for b in args.batch or (32, 256)]
    used = {k: v for k, v in device.as_dict().items() if k != "batch_size"}  # each row has its batch
    json.dump({"network": args.network, "device": used, "rows": rows}, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
