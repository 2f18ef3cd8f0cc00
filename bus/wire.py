"""The msgpack envelope and field checks under every bus message (`tat.bus.schemas`).

A message on the wire is one msgpack map::

    {"schema": 2, "type": "<tag>", <field>: <value>, ...}

with numpy arrays as {"dtype": "<f4", "shape": [T, 10], "data": <raw little-endian bytes>}.
Never pickle: a payload is data, and decoding it must not be able to run code.

Decoding trusts nothing: `unpack` bounds the size and rejects anything that is not one
msgpack map, and `Fields` reads a map field by field, checking type, range, dtype and shape,
and finally that no unknown field is left. Every failure is a `SchemaError` whose `reason`
is a short tag (counted in the replay's metrics) and whose message says what broke.
"""
from __future__ import annotations

import builtins
import math
import re
from collections.abc import Mapping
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


def unpack(payload: bytes | bytearray | memoryview, tag: str, max_size: int = MAX_PAYLOAD) -> Fields:
    """Check size, envelope, schema version and type tag; the remaining fields to read."""
    size = len(payload)
    if size > max_size:
        raise SchemaError("oversized", f"{size} bytes > limit {max_size}")
    try:
        # Length limits (strings, arrays, maps) default to the payload's own size.
        doc = msgpack.unpackb(payload, raw=False, strict_map_key=True, ext_hook=_no_ext, timestamp=0)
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
            if not METRIC_NAME.fullmatch(key):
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


def read_array(v: Any, where: str, dtypes: tuple[str, ...]) -> np.ndarray:
    """A read-only array from its {dtype, shape, data} map; the dtype must be in `dtypes`."""
    if not isinstance(v, dict) or set(v) != ARRAY_KEYS:
        raise SchemaError("field_type", f"{where}: expected an array map with keys {sorted(ARRAY_KEYS)}")
    dtype, shape, data = v["dtype"], v["shape"], v["data"]
    if dtype not in dtypes:
        raise SchemaError("dtype", f"{where}: dtype {dtype!r}, expected one of {list(dtypes)}")
    if (not isinstance(shape, list) or len(shape) > MAX_NDIM
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)):
        raise SchemaError("shape", f"{where}: shape {shape!r} is not a list of <= {MAX_NDIM} sizes")
    if not isinstance(data, bytes):
        raise SchemaError("field_type", f"{where}: data is {type(data).__name__}, not bytes")
    dt = np.dtype(dtype)
    count = math.prod(shape)
    if count * dt.itemsize != len(data):
        raise SchemaError("shape", f"{where}: {len(data)} data bytes for shape {shape} of {dtype}")
    a = np.frombuffer(data, dtype=dt).reshape(shape)
    if dt.kind == "b" and np.frombuffer(data, dtype=np.uint8).max(initial=0) > 1:
        raise SchemaError("range", f"{where}: boolean bytes other than 0 and 1")
    return a
