"""The network's input tensor, [13, 13, 8] float32 per field (thesis §8.1).

Axes are x, y, channel. Channels:

    0-4  building of that type (main, house, turret, tesla, wall) on [x, y]:
         floor(n / 16 * max_hp), n = (field byte & 0xF) + 1 sixteenths of health
    5    number of infected on [x, y] (the wire already clips it to 127)
    6    1 at the target location
    7    floor(gold), the same on every field

Channels 0-5 are a pure function of the field byte, so they come from one 256-row lookup
table and a whole batch is a single fancy-indexing gather; channels 6 and 7 are one
scatter and one broadcast. No per-field Python.
"""
from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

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


def to_tensor(obs: Observation, max_health: tuple[float, ...] = MAX_HEALTH) -> np.ndarray:
    """float32[13, 13, 8] for one observation (a fresh array the caller may modify)."""
    out = field_table(tuple(max_health))[obs.map]
    out[obs.target[0], obs.target[1], CH_TARGET] = 1.0
    out[:, :, CH_GOLD] = np.floor(obs.gold)
    return out


def to_batch(observations: Sequence[Observation], max_health: tuple[float, ...] = MAX_HEALTH) -> np.ndarray:
    """float32[B, 13, 13, 8] for a list of observations, as the network's batch input."""
    b = len(observations)
    if b == 0:
        return np.zeros((0, *SHAPE), dtype=np.float32)
    maps = np.stack([o.map for o in observations])
    targets = np.array([o.target for o in observations], dtype=np.intp)
    gold = np.floor(np.array([o.gold for o in observations], dtype=np.float64))
    out = field_table(tuple(max_health))[maps]
    out[np.arange(b), targets[:, 0], targets[:, 1], CH_TARGET] = 1.0
    out[:, :, :, CH_GOLD] = gold[:, None, None]
    return out
