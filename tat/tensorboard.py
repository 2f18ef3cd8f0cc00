"""`tat tensorboard`: TensorBoard on a run's event files (`<dir>/tensorboard`, as `tat run`
lays a run out), on this machine only unless asked otherwise."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from tat.bus.session import run_name


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat tensorboard`."""
    p = subparsers.add_parser("tensorboard", help="TensorBoard on a run's event files",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--run", default="default", type=run_name, help="run name (default %(default)s)")
    p.add_argument("--dir", dest="directory", type=Path, default=None,
                   help="the run's directory (default runs/<run>)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default %(default)s: this machine)")
    p.add_argument("--port", type=int, default=6006, help="default %(default)s")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    logdir = (args.directory or Path("runs") / args.run) / "tensorboard"
    if not logdir.is_dir():
        print(f"tat tensorboard: no event files at {logdir} (is that the run's directory? `tat run` writes "
              "them there)", file=sys.stderr)
        return 1
    print(f"TensorBoard on {logdir}: http://{args.host}:{args.port}/ (Ctrl-C stops it)", flush=True)
    # Become TensorBoard (no child left behind when this process is signalled).
    os.execv(sys.executable, [sys.executable, "-m", "tensorboard.main", "--logdir", str(logdir),
                              "--host", args.host, "--port", str(args.port)])
    return 0  # not reached
