"""How many samples a second one replay process serves one learner, by batch size: the ceiling
a learner on an accelerator meets first (docs/benchmarks.md, "Capacity model").

    python -m tat.bench.sampling STORE_DIR [--batch 32 256 512 1024] [--seconds 4] [--repeats 3]

A real `tat router` and `tat replay` on loopback, on a copy of STORE_DIR (a replay store, e.g.
the one `tat bench --only capacity` leaves: it prints where), and one client asking
`replay/sample` in a loop, as the learner's continuous schedule does; medians of the repeats.
Pin it (`taskset -c 0`) to measure one core's worth.
"""
from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from tat.bus.session import Keys, make_config
from tat.replay.client import ReplayClient, ReplayError
from tat.replay.store import FILENAME
from tat.supervise import Supervisor, free_port, port_open, wait_for

RUN = "sampling"


def measure(store: Path, batches: list[int], seconds: float, repeats: int) -> dict[int, float]:
    """Batch size -> median samples/s served."""
    import zenoh

    root = Path(tempfile.mkdtemp(prefix="tat-sampling-"))
    try:
        shutil.copytree(store, root / "replay")
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        with Supervisor(root / "logs") as sup:
            sup.start("router", "router", "--listen", endpoint)
            wait_for(lambda: port_open(port), 30, "the router")
            sup.start("replay", "replay", "--store", str(root / "replay"), "--connect", endpoint, "--run", RUN)
            with zenoh.open(make_config([endpoint], [], mode="client")) as session:
                client = ReplayClient(session, Keys(RUN))

                def answers() -> bool:
                    try:
                        return client.sample(batches[0]) is not None
                    except ReplayError:
                        return False
                wait_for(answers, 180, "the replay's first sample", poll_s=1.0)
                out = {}
                for batch in batches:
                    rates = []
                    for _ in range(repeats):
                        t0, n = time.perf_counter(), 0
                        while time.perf_counter() - t0 < seconds:
                            positions = client.sample(batch)
                            n += len(positions) if positions is not None else 0
                        rates.append(n / (time.perf_counter() - t0))
                    out[batch] = statistics.median(rates)
                    print(f"batch {batch}: {out[batch]:,.0f} samples/s ({', '.join(f'{r:,.0f}' for r in rates)})",
                          file=sys.stderr)
        return out
    finally:
        shutil.rmtree(root, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tat.bench.sampling", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("store", type=Path, help=f"a replay store folder (holding {FILENAME})")
    parser.add_argument("--batch", type=int, nargs="+", default=[32, 256, 512, 1024])
    parser.add_argument("--seconds", type=float, default=4.0, help="seconds per measurement")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    if not (args.store / FILENAME).is_file():
        parser.error(f"{args.store} holds no {FILENAME}: give a replay store folder")
    if min(args.batch) < 1 or args.seconds <= 0 or args.repeats < 1:
        parser.error("batches, seconds and repeats must be positive")
    rates = measure(args.store, args.batch, args.seconds, args.repeats)
    print("| batch | samples/s |\n|---:|---:|")
    for batch, rate in rates.items():
        print(f"| {batch} | {rate:,.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
