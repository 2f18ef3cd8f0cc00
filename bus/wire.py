"""The msgpack envelope and field checks under every bus message (`tat.bus.schemas`).

A message on the wire is one msgpack map::

    {"schema": 2, "type": "<tag>", <field>: <value>, ...}

with numpy arrays as {"dtype": "<f4", "shape": [T, 10], "data": <raw little-endian bytes>}.
Never pickle: a payload is data, and decoding it must not be able to run code.

Decoding trusts nothing: `unpack` checks a kind's `Limits` before and while msgpack reads
the bytes (the payload's size, then every string, bin, list and map length and the number of
lists and maps), so no payload can make a receiver allocate more than a small multiple of
its kind's bound; then `Fields` reads the map field by field, checking type, range, dtype
and shape (every size bounded before an array is shaped), and finally that no unknown field
is left. Every failure is a `SchemaError` whose `reason` is a short tag (counted in the
replay's metrics) and whose message says what broke.
"""
from __future__ import annotations

import builtins
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import msgpack
import numpy as np

SCHEMA_VERSION = 2
"""Bumped on any change of any message; receivers reject other versions. 2: Weights carry
the learner's identity, its start count and a checksum."""
MAX_PAYLOAD = 64 * 1024 * 1024
"""Default size limit of one payload, in bytes."""

NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
"""Run, actor, component and replay ids: one key-expression chunk, also a safe file name."""
EPISODE_ID = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}")
"""Episode ids: also spool file names, hence no '/' and no leading dot."""
METRIC_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_./-]{0,127}")
"""Slash-namespaced metric names such as `replay/episodes`."""

FLOAT_MAX = 1e15
"""Bound of plain float fields: far beyond any time, gold or return, but finite."""
FLOAT_TOL = 1e-6
"""Relative slack of a float32 value checked against a bound given in float64 (a reward of
dt, sent as float32)."""


class SchemaError(ValueError):
    """A payload that is not a valid message. `reason` is a short tag such as "dtype"."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason


def pack_array(array: np.ndarray, dtype: np.dtype | str | None = None) -> dict[str, Any]:
    """{dtype, shape, data} of `array` (cast to `dtype` first if given), little-endian."""
    a = np.asarray(array, dtype=dtype)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": np.ascontiguousarray(a).tobytes()}


def pack(tag: str, fields: Mapping[str, Any]) -> bytes:
    """The msgpack bytes of a message of type `tag`."""
    return msgpack.packb({"schema": SCHEMA_VERSION, "type": tag, **fields}, use_bin_type=True)


def _no_ext(code: int, data: bytes) -> Any:
    raise SchemaError("not_msgpack", f"msgpack extension type {code} is not allowed")


@dataclass(frozen=True)
class Limits:
    """What one message of a kind may hold, checked while msgpack reads it: bytes on the wire,
    items of any one list or map, and lists and maps finished in all. Memory follows: strings
    and bins cost their bytes, and lists and maps at most (max_containers + the 1,024 msgpack
    may hold open, nested) x max_items slots, since msgpack sizes a list by its header (a few
    MB transient for metrics, ~8 MB for weights). Without these bounds, 1 MB of empty lists
    decoded into ~65 MB of Python lists."""

    max_bytes: int = MAX_PAYLOAD
    max_items: int = 4096
    max_containers: int = 64

    def at_most(self, max_bytes: int | None) -> Limits:
        """These limits with the byte bound lowered to `max_bytes` (None: unchanged)."""
        return self if max_bytes is None or max_bytes >= self.max_bytes else replace(self, max_bytes=max_bytes)


class _ContainerBudget:
    """msgpack's list and map hook: counts the containers built and stops past the budget."""

    def __init__(self, budget: int) -> None:
        self.left = budget

    def __call__(self, container: Any) -> Any:
        self.left -= 1
        if self.left < 0:
            raise SchemaError("too_complex", "more lists and maps than this kind of message has")
        if isinstance(container, dict) and not all(isinstance(k, str) for k in container):
            # msgpack lets bin keys through strict_map_key; none of ours is one, and a map
            # mixing the two cannot even be sorted (found by tests/fuzz/decoders.py)
            raise SchemaError("field_type", "a map key that is not a string")
        return container


def unpack(payload: bytes | bytearray | memoryview, tag: str, limits: Limits | int = Limits()) -> Fields:
    """Check size, envelope, schema version and type tag; the remaining fields to read.
    `limits` may be a plain byte bound (the other limits then are the defaults')."""
    if isinstance(limits, int):
        limits = Limits(max_bytes=limits)
    size = len(payload)
    if size > limits.max_bytes:
        raise SchemaError("oversized", f"{size} bytes > limit {limits.max_bytes}")
    budget = _ContainerBudget(limits.max_containers)
    try:
        doc = msgpack.unpackb(payload, raw=False, strict_map_key=True, ext_hook=_no_ext, timestamp=0,
                              max_str_len=limits.max_bytes, max_bin_len=limits.max_bytes, max_ext_len=0,
                              max_array_len=limits.max_items, max_map_len=limits.max_items,
                              list_hook=budget, object_hook=budget)
    except SchemaError:
        raise
    except Exception as exc:  # msgpack raises many types (ExtraData, FormatError, ValueError...)
        raise SchemaError("not_msgpack", f"{type(exc).__name__}: {exc}") from None
    if not isinstance(doc, dict):
        raise SchemaError("not_a_map", f"top level is {type(doc).__name__}, not a map")
    fields = Fields(doc, "message")
    version = doc.get("schema")
    if version != SCHEMA_VERSION:
        raise SchemaError("version", f"schema version {version!r}, expected {SCHEMA_VERSION}")
    got = doc.get("type")
    if got != tag:
        raise SchemaError("type", f"message type {got!r}, expected {tag!r}")
    fields.seen.update(("schema", "type"))
    return fields


class Fields:
    """Reads the fields of one decoded msgpack map, validating each; `finish()` at the end.

    The readers are named after the types they return (`int`, `str`, ...), which hides the
    builtins inside the class body, so the signatures after them spell out `builtins.`."""

    def __init__(self, doc: dict[str, Any], where: str) -> None:
        self.doc = doc
        self.where = where
        self.seen: set[str] = set()

    def take(self, name: str) -> Any:
        if name not in self.doc:
            raise SchemaError("missing_field", f"{self.where} has no field {name!r}")
        self.seen.add(name)
        return self.doc[name]

    def has(self, name: str) -> bool:
        """Whether the message carries field `name` (for fields added later, read only if present)."""
        return name in self.doc

    def finish(self) -> None:
        extra = sorted(set(self.doc) - self.seen)
        if extra:
            raise SchemaError("unknown_field", f"{self.where} has unknown fields {extra}")

    def fail(self, reason: str, name: str, message: str) -> SchemaError:
        return SchemaError(reason, f"{self.where}.{name}: {message}")

    def int(self, name: str, lo: int, hi: int) -> int:
        v = self.take(name)
        if not isinstance(v, int) or isinstance(v, bool):
            raise self.fail("field_type", name, f"expected an integer, got {type(v).__name__}")
        if not lo <= v <= hi:
            raise self.fail("range", name, f"{v} not in [{lo}, {hi}]")
        return v

    def float(self, name: str, lo: float = -FLOAT_MAX, hi: float = FLOAT_MAX) -> float:
        return check_float(self.take(name), f"{self.where}.{name}", lo, hi)

    def bool(self, name: str) -> bool:
        v = self.take(name)
        if not isinstance(v, bool):
            raise self.fail("field_type", name, f"expected a boolean, got {type(v).__name__}")
        return v

    def str(self, name: str, pattern: re.Pattern[str]) -> str:
        v = self.take(name)
        if not isinstance(v, str):
            raise self.fail("field_type", name, f"expected a string, got {type(v).__name__}")
        if not pattern.fullmatch(v):
            raise self.fail("range", name, f"{v[:80]!r} does not match {pattern.pattern}")
        return v

    def list(self, name: builtins.str, max_items: builtins.int) -> builtins.list[Any]:
        v = self.take(name)
        if not isinstance(v, list):
            raise self.fail("field_type", name, f"expected a list, got {type(v).__name__}")
        if len(v) > max_items:
            raise self.fail("range", name, f"{len(v)} items > limit {max_items}")
        return v

    def floats(self, name: builtins.str, max_items: builtins.int,
               finite: builtins.bool = True) -> dict[builtins.str, builtins.float]:
        """A flat map of metric-style name -> float."""
        v = self.take(name)
        if not isinstance(v, dict):
            raise self.fail("field_type", name, f"expected a map, got {type(v).__name__}")
        if len(v) > max_items:
            raise self.fail("range", name, f"{len(v)} entries > limit {max_items}")
        out: dict[builtins.str, builtins.float] = {}
        for key, value in v.items():
            if not isinstance(key, builtins.str) or not METRIC_NAME.fullmatch(key):
                raise self.fail("range", name, f"key {key[:80]!r} does not match {METRIC_NAME.pattern}")
            bound = FLOAT_MAX if finite else math.inf
            out[key] = check_float(value, f"{self.where}.{name}[{key}]", -bound, bound, finite)
        return out

    def array(self, name: builtins.str, dtype: builtins.str, shape: tuple[builtins.int | None, ...]) -> np.ndarray:
        """An array of exactly `dtype` (numpy str, e.g. "<f4") and `shape` (None = any length)."""
        a = read_array(self.take(name), f"{self.where}.{name}", (dtype,))
        if a.ndim != len(shape) or any(want is not None and got != want for got, want in zip(a.shape, shape)):
            want = tuple("*" if s is None else s for s in shape)
            raise self.fail("shape", name, f"shape {a.shape}, expected {want}")
        return a


def check_float(v: Any, where: str, lo: float, hi: float, finite: bool = True) -> float:
    """`v` as a float in [lo, hi]; ints are accepted (msgpack keeps 30.0 and 30 apart)."""
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise SchemaError("field_type", f"{where}: expected a number, got {type(v).__name__}")
    f = float(v)
    if math.isnan(f):
        if finite:
            raise SchemaError("range", f"{where}: NaN")
        return f
    if not lo <= f <= hi:
        raise SchemaError("range", f"{where}: {f} not in [{lo}, {hi}]")
    return f


ARRAY_KEYS = {"dtype", "shape", "data"}
MAX_NDIM = 8
MAX_DIM = 1 << 31
"""Bound of each array dimension, checked before shaping: numpy refuses dimensions past its
index type with a ValueError of its own, also for an empty array (shape [0, 2**63])."""
MAX_ARRAY_BYTES = 1 << 40
"""Bound of an array's size were its empty dimensions 1: numpy refuses to shape an empty
array whose other dimensions multiply past its index type ([0, 2**31, 2**31, 2**31])."""


def read_array(v: Any, where: str, dtypes: tuple[str, ...]) -> np.ndarray:
    """A read-only array from its {dtype, shape, data} map; the dtype must be in `dtypes`."""
    if not isinstance(v, dict) or set(v) != ARRAY_KEYS:
        raise SchemaError("field_type", f"{where}: expected an array map with keys {sorted(ARRAY_KEYS)}")
    dtype, shape, data = v["dtype"], v["shape"], v["data"]
    if dtype not in dtypes:
        raise SchemaError("dtype", f"{where}: dtype {dtype!r}, expected one of {list(dtypes)}")
    if (not isinstance(shape, list) or len(shape) > MAX_NDIM
            or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= MAX_DIM for s in shape)):
        raise SchemaError("shape", f"{where}: shape {str(shape)[:80]} is not a list of <= {MAX_NDIM} sizes "
                                   f"of at most {MAX_DIM}")
    if not isinstance(data, bytes):
        raise SchemaError("field_type", f"{where}: data is {type(data).__name__}, not bytes")
    dt = np.dtype(dtype)
    if math.prod(max(s, 1) for s in shape) * dt.itemsize > MAX_ARRAY_BYTES:  # numpy's own limit, also when empty
        raise SchemaError("shape", f"{where}: shape {shape} of {dtype} is larger than any message")
    count = math.prod(shape)
    if count * dt.itemsize != len(data):
        raise SchemaError("shape", f"{where}: {len(data)} data bytes for shape {shape} of {dtype}")
    a = np.frombuffer(data, dtype=dt).reshape(shape)
    if dt.kind == "b" and np.frombuffer(data, dtype=np.uint8).max(initial=0) > 1:
        raise SchemaError("range", f"{where}: boolean bytes other than 0 and 1")
    return a
