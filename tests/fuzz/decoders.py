"""Coverage-guided fuzzing (Atheris, libFuzzer's engine) of every bus message decoder.

    python tests/fuzz/decoders.py [libFuzzer flags] NEW_CORPUS_DIR tests/fuzz/corpus/decoders

An input is one byte that picks the kind of message (`KINDS`, in tag order) and then the
payload. The target calls `decode_strict`, the decoder without the net that turns a
decoder's own fault into a SchemaError: anything but a SchemaError or a message that
encodes back to itself is a crash. Besides libFuzzer's byte mutations, half the mutations
are made on the msgpack structure (a field or array header replaced by an extreme value,
dropped, or given a sibling), which is how a valid episode becomes one with shape
[0, 2**63] — what random bytes alone take very long to reach.

`make fuzz` runs it for an hour; tests/test_fuzz.py runs it for a bounded time in `make test`.
A crash it finds is fixed and its input kept in tests/fuzz/regressions/ (replayed by
tests/test_fuzz.py on every run).
"""
from __future__ import annotations

import copy
import math
import random
import sys
from pathlib import Path
from typing import Any

import atheris
import msgpack

with atheris.instrument_imports(include=["tat"]):
    import tat.replay.messages  # noqa: F401  (registers the learner <-> replay messages as Message subclasses)
    from tat.bus.schemas import Message, SchemaError, decode_strict, encode


def message_kinds() -> list[type[Message]]:
    """Every concrete message class, in tag order (the first input byte picks one)."""
    found: dict[str, type[Message]] = {}
    todo = list(Message.__subclasses__())
    while todo:
        kind = todo.pop()
        todo.extend(kind.__subclasses__())
        if isinstance(getattr(kind, "TAG", None), str):
            found[kind.TAG] = kind
    return [found[tag] for tag in sorted(found)]


KINDS = message_kinds()

EXTREMES: list[Any] = [
    0, 1, -1, 255, 256, 2**31 - 1, 2**31, 2**32, 2**53, 2**53 + 1, 2**63 - 1, 2**63, 2**64 - 1, -(2**63),
    0.0, -0.0, 1e-45, 1e308, math.inf, -math.inf, math.nan, True, False, None,
    "", "x" * 300, "../etc", "a/b", "\u00e9", b"", b"\x00", b"\xff" * 64,
    [], [0], [0, 2**63], [2**31, 2**31], [2**32, 0], [1] * 9, [[]], {}, {"": 0}, {b"k": 1}, {1: 2},
    "<f4", "<f8", ">f4", "|u1", "|b1", "|O", "V8", "<U4", "S3", "<M8", "<m8", "<i8", "<c16",
]
"""Values a mutated field takes: the edges of every range, type and dtype the decoders check."""


def one_input(data: bytes) -> None:
    if not data:
        return
    kind = KINDS[data[0] % len(KINDS)]
    try:
        message = decode_strict(data[1:], kind)
    except SchemaError:
        return
    assert isinstance(message, kind)
    again = encode(message)  # compared as bytes: a metric may be NaN, which equals nothing
    assert encode(decode_strict(again, kind)) == again, "an accepted message does not encode back to itself"


def _nodes(value: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Paths of every value inside a decoded msgpack document (the root too)."""
    found = [path]
    if isinstance(value, dict):
        for k, v in value.items():
            found += _nodes(v, path + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            found += _nodes(v, path + (i,))
    return found


def _extreme(rng: random.Random) -> Any:
    """A copy of one of EXTREMES: a later mutation must not grow the table's own lists."""
    return copy.deepcopy(rng.choice(EXTREMES))


def _mutate_structure(doc: Any, rng: random.Random) -> Any:
    """`doc` with one value replaced by an extreme, dropped, duplicated or given a sibling."""
    path = rng.choice(_nodes(doc))
    if not path:
        return _extreme(rng)
    parent = doc
    for step in path[:-1]:
        parent = parent[step]
    last = path[-1]
    action = rng.randrange(4)
    if action == 0 or not isinstance(parent, (dict, list)):
        parent[last] = _extreme(rng)
    elif action == 1:
        del parent[last]
    elif action == 2 and isinstance(parent, list):
        parent.insert(last, parent[last])
    elif isinstance(parent, dict):
        parent[rng.choice(["extra", b"extra", 7, "schema", "type", "data", "shape"])] = _extreme(rng)
    else:
        parent.append(_extreme(rng))
    return doc


def custom_mutator(data: bytes, max_size: int, seed: int) -> bytes:
    rng = random.Random(seed)
    if len(data) < 2 or rng.random() < 0.5:
        return atheris.Mutate(data, max_size)
    try:
        doc = msgpack.unpackb(data[1:], raw=False, strict_map_key=False)
        out = data[:1] + msgpack.packb(_mutate_structure(doc, rng), use_bin_type=True)
    except Exception:  # not (valid) msgpack, or a value msgpack cannot pack back
        return atheris.Mutate(data, max_size)
    return out[:max_size]


def write_corpus(directory: Path) -> int:
    """The seed corpus: every kind's round-trip examples of tests/test_bus.py, one file each."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from test_bus import ROUND_TRIPS

    directory.mkdir(parents=True, exist_ok=True)
    written = 0
    for i, message in enumerate(ROUND_TRIPS):
        if type(message) in KINDS:
            (directory / f"{message.TAG}-{i:02d}").write_bytes(bytes([KINDS.index(type(message))]) + encode(message))
            written += 1
    return written


if __name__ == "__main__":
    if sys.argv[1:2] == ["--write-corpus"]:
        print(f"wrote {write_corpus(Path(sys.argv[2]))} seeds into {sys.argv[2]}")
    else:
        atheris.Setup(sys.argv, one_input, custom_mutator=custom_mutator)
        atheris.Fuzz()
