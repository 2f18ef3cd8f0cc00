"""Every bus message decoder against hostile input (hypothesis): random bytes, truncations,
flipped bytes, and valid msgpack maps whose fields hold the wrong types, NaN, inf, huge or
negative numbers, huge arrays, unknown fields or none. `decode` must return a valid message
or raise SchemaError (a reason the receiver counts and logs), never anything else."""
from __future__ import annotations

from typing import Any

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_bus import ROUND_TRIPS

from tat.bus.schemas import SchemaError, decode, decode_strict, encode

pytestmark = pytest.mark.timeout(300)
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KINDS = sorted({type(m) for m in ROUND_TRIPS}, key=lambda k: k.__name__)
VALID = {kind: encode(next(m for m in ROUND_TRIPS if type(m) is kind)) for kind in KINDS}

hostile_values = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=40) | st.binary(max_size=200),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=12)


def check(payload: bytes, kind: type) -> None:
    try:
        message = decode_strict(payload, kind)  # without the net that turns a decoder's fault into a SchemaError
    except SchemaError:
        return
    assert isinstance(message, kind)
    assert decode(encode(message), kind) == message  # what is accepted is a well-formed message


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.__name__)
@FUZZ
@given(data=st.binary(max_size=2048))
def test_random_bytes_are_refused_with_a_reason(kind: type, data: bytes) -> None:
    check(data, kind)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.__name__)
@FUZZ
@given(data=st.data())
def test_truncated_and_flipped_payloads_are_refused_with_a_reason(kind: type, data: Any) -> None:
    valid = VALID[kind]
    cut = data.draw(st.integers(0, len(valid)))
    check(valid[:cut], kind)
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(valid) - 1), st.integers(0, 255)), min_size=1, max_size=8))
    mutated = bytearray(valid)
    for at, value in flips:
        mutated[at] = value
    check(bytes(mutated), kind)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.__name__)
@FUZZ
@given(data=st.data())
def test_fields_with_hostile_values_are_refused_with_a_reason(kind: type, data: Any) -> None:
    doc = msgpack.unpackb(VALID[kind], raw=False, strict_map_key=False)
    assert isinstance(doc, dict) and doc
    target = doc
    # descend into the message body if the envelope nests it
    nested = [k for k, v in doc.items() if isinstance(v, dict)]
    if nested and data.draw(st.booleans()):
        target = doc[data.draw(st.sampled_from(nested))]
    action = data.draw(st.sampled_from(["replace", "drop", "add"]))
    keys = sorted(target, key=str)
    if action == "replace" and keys:
        target[data.draw(st.sampled_from(keys))] = data.draw(hostile_values)
    elif action == "drop" and keys:
        del target[data.draw(st.sampled_from(keys))]
    else:
        target[data.draw(st.text(max_size=8))] = data.draw(hostile_values)
    check(msgpack.packb(doc, use_bin_type=True), kind)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.__name__)
def test_a_payload_over_the_limit_is_refused_before_it_is_decoded(kind: type) -> None:
    with pytest.raises(SchemaError, match="size|large|limit|bytes"):
        decode(VALID[kind], kind, max_size=len(VALID[kind]) - 1)
