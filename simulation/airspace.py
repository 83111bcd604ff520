"""`Airspace`: the collision avoidance of a team's simulated vehicles.

Each simulated vehicle flies on its own; in a team, what keeps two of them out of one
cell is the rule (the planner's reservations, and the agent's refusal of a move into a
cell another drone holds or has reserved) and, for a move that noise carries astray,
the vehicles' collision avoidance: the team model's "a landing that noise would carry
into a cell another drone holds ... is not flown: the drone holds its cell"
(docs/team-search.md, Noise). This is that avoidance, shared by a team's vehicles.

A vehicle's move from cell F to cell T occupies F and T until it has arrived; a cell is
taken when another vehicle is in it (the nearest cell of its position) or is flying a
move to it (its position still in that move's F or T). A move whose landing is taken is
not flown: the vehicle holds where it is, and reports that cell.

Positions are read without the vehicles' locks (a PX4-like fake calls its setpoint
filter under its own lock, from its own thread): each member gives a function that
returns its position as it stands.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from drone_agent.grid import Cell, GridMapping, NedPoint

Position = Callable[[], NedPoint | None]


class Airspace:
    """The cells a team's vehicles are in or flying to; `member(i, position)` is vehicle i's
    avoidance, for its `MoveNoise`. `held` counts the moves not flown."""

    def __init__(self, grid: GridMapping) -> None:
        self.grid = grid
        self.held = 0
        self._positions: dict[int, Position] = {}
        self._moves: dict[int, tuple[Cell, Cell]] = {}  # vehicle -> (from, to) of its last move
        self._lock = threading.Lock()

    def member(self, vehicle: int, position: Position) -> Callable[[Cell, Cell], Cell]:
        """Join vehicle `vehicle`, whose position `position()` gives; its avoidance: given the
        cell it is in and the one a move would land in, the cell to fly to (that one, or
        where it is when another vehicle has it)."""
        with self._lock:
            if vehicle in self._positions:
                raise ValueError(f"airspace: vehicle {vehicle} has already joined")
            self._positions[vehicle] = position

        def avoid(here: Cell, landing: Cell) -> Cell:
            with self._lock:
                if landing != here and landing in self._taken(vehicle):
                    self.held += 1
                    landing = here
                self._moves[vehicle] = (here, landing)
                return landing

        return avoid

    def taken(self, vehicle: int) -> set[Cell]:
        """The cells the other vehicles are in or flying to, as they stand now."""
        with self._lock:
            return self._taken(vehicle)

    def _taken(self, vehicle: int) -> set[Cell]:
        cells: set[Cell] = set()
        for other, position in self._positions.items():
            if other == vehicle:
                continue
            point = position()
            # On the ground (or still taking off) a vehicle is in none of the field's cells.
            low = point is None or -point.down_m < 0.5 * self.grid.altitudes_m[0]
            at = None if low else self.grid.nearest_cell(point)
            if at is not None:
                cells.add(at)
            move = self._moves.get(other)
            # A move counts until the vehicle has left it some other way (a return, a landing).
            if move is not None and at in move:
                cells.add(move[1])
        return cells
