"""`tat keys init DIR`: the key pair that signs the learner's weights (`tat.bus.signing`).

Writes DIR/weights.key, the private key (0600) for `tat learner --signing-key`, and
DIR/weights.pub, the public key for the `--weights-key` of every actor and evaluator. A pair
DIR already has is kept, so running it at every start is safe (docker-compose.yml's `keys`
service does). `tat run` does this by itself in <dir>/keys.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from tat.bus.signing import PUBLIC_FILE, SigningError, make_pair, write_public


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat keys`."""
    p = subparsers.add_parser("keys", help="make the key pair that signs the learner's weights",
                              description=__doc__.split("\n\n")[0])
    verbs = p.add_subparsers(dest="verb", required=True, metavar="<verb>")
    init = verbs.add_parser("init", help="make the signing key pair in DIR, or keep the one it has",
                            description=__doc__.split("\n\n")[1])
    init.add_argument("directory", type=Path, metavar="DIR")
    init.add_argument("--public-dir", type=Path, default=None, metavar="DIR",
                      help=f"also write {PUBLIC_FILE} into this folder: one the consumers may read without "
                           "reaching the private key (docker-compose.yml's weights-key volume)")
    init.set_defaults(func=run_init)


def run_init(args: argparse.Namespace) -> int:
    try:
        files = make_pair(args.directory)
        public = files.public
        if args.public_dir is not None:
            public = args.public_dir / PUBLIC_FILE
            write_public(files.public.read_bytes(), public)
    except OSError as exc:
        raise SystemExit(f"tat keys init: cannot write {exc.filename or args.directory}: {exc.strerror or exc}") \
            from None
    except SigningError as exc:
        raise SystemExit(f"tat keys init: {exc}") from None
    print(f"weights signing keys in {files.directory}/ (a pair it had is kept):")
    print(f"  learner:   tat learner --signing-key {files.private} ...")
    print(f"  consumers: tat actor --weights-key {public} ..., tat eval --weights-key {public} ...")
    return 0
