"""docs/protocol.md's regular output read plainly, byte by byte - no numpy and nothing shared
with `tat.sim.protocol` - as the reference the decoder tests check `decode_replies` against."""
from __future__ import annotations

import math
import struct

MAP, FIELDS, MOST_SPARSE = 13, 169, 56


def _field_ok(byte: int, empty_ok: bool) -> bool:
    """A building of types 0-4 (bit 7 set, bits 6-4 the type), or 1-127 infected, or empty."""
    if byte & 0x80:
        return (byte >> 4) & 0x7 < 5
    return byte != 0 or empty_ok


def reference_map(raw: bytes) -> list[int] | None:
    """The 169 field bytes (at x + 13y) of one regular output, or None if it breaks a rule."""
    if len(raw) < 13:
        return None
    reward, gold, tx, ty, mask, flags = struct.unpack_from(">ffBBHB", raw)
    if flags & 0xE0 or mask > 0x3FF or tx >= MAP or ty >= MAP:
        return None
    if not all(v >= 0 and math.isfinite(v) for v in (reward, gold)):
        return None
    if flags & 0x02:  # sparse: count, then (field, x, y) in strictly increasing x + 13y
        if len(raw) < 15:
            return None
        (count,) = struct.unpack_from(">H", raw, 13)
        if count > MOST_SPARSE or len(raw) != 15 + 3 * count:
            return None
        fields, last = [0] * FIELDS, -1
        for i in range(count):
            byte, x, y = raw[15 + 3 * i:18 + 3 * i]
            if x >= MAP or y >= MAP or not _field_ok(byte, empty_ok=False) or x + MAP * y <= last:
                return None
            last = x + MAP * y
            fields[last] = byte
        return fields
    if len(raw) != 13 + FIELDS:
        return None
    fields = list(raw[13:])
    if not all(_field_ok(b, empty_ok=True) for b in fields) or sum(b != 0 for b in fields) <= MOST_SPARSE:
        return None
    return fields
