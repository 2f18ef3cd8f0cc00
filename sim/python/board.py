"""ASCII boards: 13 lines of 13 characters, row y = 0 (the spawner's row) first, column x.

    .  empty         M main   H house   T turret   E tesla   W wall
    1-9 infected     +  ten or more infected

The C fixtures write boards the same way, so a test can state a position as a picture, and
`tat play` draws exactly these lines.
"""
from __future__ import annotations

import numpy as np

from tat.sim.protocol import (
    FIELD_BUILDING,
    FIELD_HEALTH_BITS,
    FIELD_INFECTED_BITS,
    FIELD_TYPE_BITS,
    FIELD_TYPE_SHIFT,
    MAP_SIZE,
    Building,
    Observation,
    building_byte,
    infected_byte,
)

BUILDING_CHARS = "MHTEW"
"""Character of each building type, index = `Building` id."""
EMPTY = "."
MANY = "+"


def _char_table() -> np.ndarray:
    """The character of every field byte, so rendering is one gather."""
    table = np.full(256, ord("?"), dtype=np.uint8)
    for byte in range(256):
        if byte & FIELD_BUILDING:
            kind = (byte >> FIELD_TYPE_SHIFT) & FIELD_TYPE_BITS
            if kind < len(BUILDING_CHARS):
                table[byte] = ord(BUILDING_CHARS[kind])
        else:
            count = byte & FIELD_INFECTED_BITS
            table[byte] = ord(EMPTY if count == 0 else str(count) if count < 10 else MANY)
    return table


_CHARS = _char_table()


def board_lines(grid: np.ndarray | Observation) -> list[str]:
    """The 13 rows of the board, y = 0 first; `grid` is uint8[13, 13] indexed [x, y]."""
    if isinstance(grid, Observation):
        grid = grid.map
    rows = _CHARS[np.asarray(grid, dtype=np.uint8).T]  # [y, x]
    return [row.tobytes().decode("ascii") for row in rows]


def render_board(grid: np.ndarray | Observation) -> str:
    """The board as one string of 13 newline-terminated rows."""
    return "".join(line + "\n" for line in board_lines(grid))


def parse_board(text: str, infected_many: int = 10) -> np.ndarray:
    """uint8[13, 13] field bytes from an ASCII board (buildings at full health).

    Blank lines and leading/trailing spaces are ignored; `+` becomes `infected_many` infected.
    """
    rows = [line.strip() for line in text.strip("\n").splitlines() if line.strip()]
    if len(rows) != MAP_SIZE or any(len(r) != MAP_SIZE for r in rows):
        raise ValueError(f"a board is {MAP_SIZE} rows of {MAP_SIZE} characters, got {[len(r) for r in rows]}")
    grid = np.zeros((MAP_SIZE, MAP_SIZE), dtype=np.uint8)
    for y, row in enumerate(rows):
        for x, ch in enumerate(row):
            if ch in BUILDING_CHARS:
                grid[x, y] = building_byte(BUILDING_CHARS.index(ch))
            elif ch.isdigit():
                grid[x, y] = infected_byte(int(ch))
            elif ch == MANY:
                grid[x, y] = infected_byte(infected_many)
            elif ch != EMPTY:
                raise ValueError(f"unknown board character {ch!r} at [{x}, {y}]")
    return grid


def buildings(grid: np.ndarray | Observation) -> list[tuple[Building, int, int, int]]:
    """(type, x, y, sixteenths of max health 1-16) of every building, in row-major order."""
    if isinstance(grid, Observation):
        grid = grid.map
    grid = np.asarray(grid, dtype=np.uint8)
    ys, xs = np.nonzero(grid.T & FIELD_BUILDING)
    out = []
    for x, y in zip(xs.tolist(), ys.tolist()):
        byte = int(grid[x, y])
        kind = (byte >> FIELD_TYPE_SHIFT) & FIELD_TYPE_BITS
        out.append((Building(kind), x, y, (byte & FIELD_HEALTH_BITS) + 1))
    return out


def infected_total(grid: np.ndarray | Observation) -> int:
    """Infected on the map (each field's count is clipped to 127 on the wire)."""
    if isinstance(grid, Observation):
        grid = grid.map
    grid = np.asarray(grid, dtype=np.uint8)
    return int(np.where(grid & FIELD_BUILDING, 0, grid).sum())
