"""The network's input tensor, [13, 13, 8] float32 per field (thesis §8.1).

Axes are x, y, channel. Channels:

    0-4  building of that type (main, house, turret, tesla, wall) on [x, y]:
         floor(n / 16 * max_hp), n = (field byte & 0xF) + 1 sixteenths of health
    5    number of infected on [x, y] (the wire already clips it to 127)
    6    1 at the target location
    7    floor(gold), the same on every field

Channels 0-5 are a pure function of the field byte, so they come from one 256-row lookup
table and a whole batch is a single fancy-indexing gather; channels 6 and 7 are one
scatter and one broadcast. No per-field Python. `encode_states` is the one definition;
every other encoder (one observation, a list of them, stored episodes, raw wire replies)
brings its states to (maps, gold, target) arrays and calls it.
"""
from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike

from tat.sim.protocol import (
    FIELD_BUILDING,
    FIELD_HEALTH_BITS,
    FIELD_INFECTED_BITS,
    FIELD_TYPE_BITS,
    FIELD_TYPE_SHIFT,
    MAP_SIZE,
    MAX_HEALTH,
    N_BUILDING_TYPES,
    Observation,
    decode_replies,
)

N_CHANNELS = 8
CH_INFECTED = 5
CH_TARGET = 6
CH_GOLD = 7
SHAPE = (MAP_SIZE, MAP_SIZE, N_CHANNELS)


@lru_cache(maxsize=8)
def field_table(max_health: tuple[float, ...] = MAX_HEALTH) -> np.ndarray:
    """float32[256, 8]: the channel vector of each field byte (channels 6, 7 left at 0).

    Building health is floor(n/16 * max_hp), computed in float64 (n/16 is exact), then
    stored as float32 — the values are small integers, so exact.
    """
    table = np.zeros((256, N_CHANNELS), dtype=np.float32)
    byte = np.arange(256)
    building = (byte & FIELD_BUILDING) != 0
    kind = (byte >> FIELD_TYPE_SHIFT) & FIELD_TYPE_BITS
    known = building & (kind < N_BUILDING_TYPES)
    n = (byte & FIELD_HEALTH_BITS) + 1
    hp = np.asarray(max_health, dtype=np.float64)
    table[byte[known], kind[known]] = np.floor(n[known] / 16.0 * hp[kind[known]])
    table[byte[~building], CH_INFECTED] = byte[~building] & FIELD_INFECTED_BITS
    table.flags.writeable = False
    return table


def encode_states(maps: np.ndarray, gold: ArrayLike, target: ArrayLike,
                  max_health: tuple[float, ...] = MAX_HEALTH) -> np.ndarray:
    """float32[B, 13, 13, 8] of B states: field bytes uint8[B, 13, 13] indexed [x, y], gold [B]
    (floored here, in float64 as the wire's float32 converts exactly) and target [B, 2]."""
    b = len(maps)
    # The search encodes one small batch per simulation, so per-call overhead counts: no
    # copy of the target (any integer dtype indexes) and the gold cast on [B], not [B, 13, 13].
    out = field_table(max_health if type(max_health) is tuple else tuple(max_health))[maps]
    target = np.asarray(target).reshape(b, 2)
    out[np.arange(b), target[:, 0], target[:, 1], CH_TARGET] = 1.0
    out[:, :, :, CH_GOLD] = np.floor(np.asarray(gold, dtype=np.float64)).astype(np.float32)[:, None, None]
    return out


def to_tensor(obs: Observation, max_health: tuple[float, ...] = MAX_HEALTH) -> np.ndarray:
    """float32[13, 13, 8] for one observation (a fresh array the caller may modify)."""
    return encode_states(obs.map[None], [obs.gold], [obs.target], max_health)[0]


def to_batch(observations: Sequence[Observation], max_health: tuple[float, ...] = MAX_HEALTH) -> np.ndarray:
    """float32[B, 13, 13, 8] for a list of observations, as the network's batch input."""
    if not observations:
        return np.zeros((0, *SHAPE), dtype=np.float32)
    return encode_states(np.stack([o.map for o in observations]), [o.gold for o in observations],
                         [o.target for o in observations], max_health)


def encode_raw(raws: Sequence[bytes], max_health: tuple[float, ...] = MAX_HEALTH) -> np.ndarray:
    """float32[B, 13, 13, 8] of B regular outputs straight from their wire bytes, equal to
    `to_batch` of their decoded observations and validated as strictly (`decode_replies`),
    without an `Observation` per reply."""
    replies = decode_replies(raws)
    heads = replies.heads  # a fresh view per access: read it once
    return encode_states(replies.grids, heads["gold"], heads["target"], max_health)
