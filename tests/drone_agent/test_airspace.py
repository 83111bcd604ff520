"""A team's simulated vehicles keep out of each other's cells (`simulation.airspace`).

Broken on purpose: a vehicle told, or carried by noise, into a cell another vehicle is in
or flying to must hold where it is; without the avoidance the same draws put two vehicles
in one cell.
"""

from __future__ import annotations

import random

import pytest

from drone_agent.grid import Cell, NedPoint
from simulation.airspace import Airspace
from simulation.vehicle import MoveNoise


class Spot:
    """A vehicle's position, moved by the test."""

    def __init__(self, point: NedPoint | None) -> None:
        self.point = point

    def __call__(self) -> NedPoint | None:
        return self.point


def vehicles(grid, cells, p_move=1.0, seed=3, avoid=True):
    airspace = Airspace(grid)
    spots = [Spot(grid.setpoint(cell)) for cell in cells]
    noises = [MoveNoise(grid, p_move, random.Random(seed + i),
                        airspace.member(i, spots[i]) if avoid else None) for i in range(len(cells))]
    return airspace, spots, noises


def fly(grid, noise, spot, here: Cell, commanded: Cell) -> Cell:
    """One move from `here`: where the noise sends it."""
    spot.point = grid.setpoint(here)
    return grid.nearest_cell(noise.apply(spot.point, grid.setpoint(commanded)))


def test_a_move_into_another_vehicle_s_cell_is_held(grid):
    airspace, spots, noises = vehicles(grid, [Cell(1, 2, 3), Cell(2, 2, 3)])
    assert fly(grid, noises[0], spots[0], Cell(1, 2, 3), Cell(2, 2, 3)) == Cell(1, 2, 3)
    assert noises[0].moves[-1] == (Cell(1, 2, 3), Cell(2, 2, 3), Cell(1, 2, 3))
    assert airspace.held == 1
    assert fly(grid, noises[0], spots[0], Cell(1, 2, 3), Cell(1, 2, 4)) == Cell(1, 2, 4)  # a free cell is flown
    assert airspace.held == 1


def test_a_move_under_way_holds_both_its_cells_until_it_has_arrived(grid):
    airspace, spots, noises = vehicles(grid, [Cell(3, 3, 3), Cell(2, 2, 3)])
    assert fly(grid, noises[1], spots[1], Cell(2, 2, 3), Cell(3, 2, 3)) == Cell(3, 2, 3)  # vehicle 1 sets off
    assert airspace.taken(0) == {Cell(2, 2, 3), Cell(3, 2, 3)}
    assert fly(grid, noises[0], spots[0], Cell(3, 3, 3), Cell(3, 2, 3)) == Cell(3, 3, 3)  # held: 1 flies there
    spots[1].point = grid.setpoint(Cell(3, 2, 3))  # arrived: the cell it left is free
    assert airspace.taken(0) == {Cell(3, 2, 3)}
    spots[1].point = grid.setpoint(Cell(0, 0, 5))  # left by a return: only where it is counts
    assert airspace.taken(0) == {Cell(0, 0, 5)}
    spots[1].point = NedPoint(0.0, 0.0, -0.5)  # on the ground: in no cell of the field
    assert airspace.taken(0) == set()


@pytest.mark.parametrize("avoid", [True, False])
def test_noise_never_carries_a_vehicle_into_another_s_cell(grid, avoid):
    airspace, spots, noises = vehicles(grid, [Cell(1, 2, 3), Cell(2, 2, 3)], p_move=0.05, avoid=avoid)
    landings = [fly(grid, noises[0], spots[0], Cell(1, 2, 3), Cell(1, 2, 4)) for _ in range(300)]
    if avoid:
        assert Cell(2, 2, 3) not in landings
        assert airspace.held == landings.count(Cell(1, 2, 3)) > 0
    else:  # the same draws without the avoidance: the check above is not vacuous
        assert Cell(2, 2, 3) in landings


def test_a_vehicle_joins_once(grid):
    airspace = Airspace(grid)
    airspace.member(0, Spot(None))
    with pytest.raises(ValueError, match="already joined"):
        airspace.member(0, Spot(None))
