"""The [13, 13, 8] tensor of thesis §8.1 from known observations, and the ASCII board."""
from __future__ import annotations

import numpy as np

from tat.sim.board import board_lines, buildings, infected_total, parse_board, render_board
from tat.sim.observation import field_table, to_batch, to_tensor
from tat.sim.protocol import Building, building_byte, decode_observation, encode_observation

BOARD = """
......3......
.............
.............
.............
.............
.....H.......
......+......
.............
.............
...T.........
.............
......M....E.
............W
"""


def make(grid: np.ndarray, gold: float = 30.0, target: tuple[int, int] = (6, 6)):
    return decode_observation(encode_observation(1.0, gold, target, [True] * 10, grid))


def test_board_round_trip() -> None:
    grid = parse_board(BOARD)
    assert render_board(grid) == BOARD.lstrip("\n")
    lines = board_lines(grid)
    assert len(lines) == 13 and all(len(line) == 13 for line in lines)
    assert lines[11][6] == "M" and lines[0][6] == "3"
    assert grid[6, 11] == building_byte(Building.MAIN) and grid[3, 9] == building_byte(Building.TURRET)
    assert infected_total(grid) == 13


def test_tensor_values() -> None:
    grid = parse_board(BOARD)
    grid[5, 5] = building_byte(Building.HOUSE, 3)  # house at 3/16 of 100 -> floor(18.75) = 18
    grid[3, 9] = building_byte(Building.TURRET, 1)  # turret 1/16 of 500 -> floor(31.25) = 31
    grid[6, 6] = 127
    t = to_tensor(make(grid, gold=41.9, target=(2, 7)))
    assert t.shape == (13, 13, 8) and t.dtype == np.float32
    assert t[6, 11].tolist() == [500, 0, 0, 0, 0, 0, 0, 41]
    assert t[5, 5, 1] == 18 and t[3, 9, 2] == 31
    assert t[11, 11, 3] == 100 and t[12, 12, 4] == 500
    assert t[6, 0, 5] == 3 and t[6, 6, 5] == 127
    assert t[:, :, 6].sum() == 1 and t[2, 7, 6] == 1
    assert (t[:, :, 7] == 41).all()
    assert t[0, 0].tolist() == [0] * 7 + [41]
    # channels 0-5: exactly the fields that are non-empty
    assert np.array_equal(t[:, :, :6].any(axis=2), grid != 0)


def test_every_health_level() -> None:
    table = field_table()
    for kind, hp in enumerate((500, 100, 500, 100, 500)):
        for n in range(1, 17):
            row = table[building_byte(kind, n)]
            assert row[kind] == np.floor(n / 16 * hp) and np.count_nonzero(row) == 1
    assert table[0].sum() == 0 and table[77, 5] == 77


def test_batch_matches_single() -> None:
    grid = parse_board(BOARD)
    obs = [make(grid, gold=g, target=(g % 13, 12 - g % 13)) for g in range(0, 60, 7)]
    batch = to_batch(obs)
    assert batch.shape == (len(obs), 13, 13, 8) and batch.dtype == np.float32
    for i, o in enumerate(obs):
        assert np.array_equal(batch[i], to_tensor(o))
    assert to_batch([]).shape == (0, 13, 13, 8)


def test_buildings_listing() -> None:
    grid = parse_board(BOARD)
    grid[6, 11] = building_byte(Building.MAIN, 9)
    listing = buildings(grid)
    assert (Building.MAIN, 6, 11, 9) in listing
    assert [b[0] for b in listing] == [Building.HOUSE, Building.TURRET, Building.MAIN, Building.TESLA, Building.WALL]
