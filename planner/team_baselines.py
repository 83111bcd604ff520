"""Fixed-sector coverage: what a team flies today, as the team search's baseline.

`SectorLawnmower`: the field's columns cut into k strips (`planner.team_search.strips`),
drones assigned to them west to east by their start x. Each drone flies the `lawnmower`
of `planner.field_baselines` over its own strip: descend where it is, then a serpentine
at level 1 along x within the strip, rows from the strip's nearer edge (south or north)
and the first row from the nearer end, each step toward the first cell of its sweep not
yet flown over at level 1 (by any drone: noise may carry one over another's cell); a
finished sweep starts again (a walking target). It reads no belief and draws no random
number, but for the ties of an action the team's rule refuses (`planner.team`), replaced
as the team search replaces it (`planner.team_search.legal_action`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner.field_baselines import step_toward
from planner.team import (
    Cell,
    cell_of,
    check_cells,
    check_drones,
    intended_cell,
    others_reservations,
)
from planner.team_search import legal_action, strip_order, strips


def strip_sweep(x_lo: int, x_hi: int, n: int, start_x: int, start_y: int) -> list[tuple[int, int]]:
    """The serpentine over columns x_lo..x_hi and rows 0..n-1: rows from the nearer edge, the
    first row from the nearer end, alternating."""
    rows = list(range(n))
    if abs(start_y - rows[-1]) < abs(start_y - rows[0]):
        rows.reverse()
    cols = list(range(x_lo, x_hi + 1))
    if abs(start_x - cols[-1]) < abs(start_x - cols[0]):
        cols.reverse()
    return [(col, row) for i, row in enumerate(rows) for col in (cols if i % 2 == 0 else cols[::-1])]


class SectorLawnmower:
    """k drones, each sweeping its own strip at level 1 (module docstring).

    `plan(wheres)` returns the round's actions in drone order (and stats); `reset(starts)`
    starts an episode from the drones' start cells.
    """

    def __init__(self, n: int, levels: int, drones: int, seed: int = 0) -> None:
        self.n = n
        self.levels = levels
        self.drones = check_drones(drones)
        self.seed = seed
        self._routes: list[list[tuple[int, int]]] = []

    def reset(self, starts: Sequence[Cell]) -> None:
        cells = check_cells(self.n, self.levels, starts, drones=self.drones)
        bounds = strips(self.n, self.drones)
        order = strip_order(cells)
        self._routes = [strip_sweep(*bounds[order[i]], self.n, cells[i][0], cells[i][1])
                        for i in range(self.drones)]
        self._next = [0] * self.drones
        self._flown = np.zeros((self.n, self.n), dtype=bool)
        self.rng = np.random.default_rng(self.seed)

    def _cells(self, wheres: Sequence[int | None]) -> list[Cell]:
        """The drones' cells (None: a landed drone, in `plan_drone`); level-1 cells flown."""
        if not self._routes:
            raise RuntimeError("reset(starts) first")
        if len(wheres) != self.drones:
            raise ValueError(f"wheres: expected {self.drones} drone cells")
        cells = [None if w is None else cell_of(self.n, int(w)) for w in wheres]
        for cell in cells:
            if cell is not None and cell[2] == 1:
                self._flown[cell[1], cell[0]] = True
        return cells  # type: ignore[return-value]

    def _plan_drone(self, i: int, cells: Sequence[Cell], reserved: Sequence[Cell | None]
                    ) -> tuple[int, bool]:
        """Drone i's next step of its sweep, legal against `cells` and `reserved`."""
        x, y, z = cells[i]
        route = self._routes[i]
        while True:
            while self._next[i] < len(route) and self._flown[route[self._next[i]][1],
                                                             route[self._next[i]][0]]:
                self._next[i] += 1
            if self._next[i] < len(route):
                break
            for gx, gy in route:  # a walking target: sweep the strip again
                self._flown[gy, gx] = False
            if z == 1:
                self._flown[y, x] = True
            self._next[i] = 0
        gx, gy = route[self._next[i]]
        proposed = int(step_toward(x, y, z, gx, gy, 1))
        return legal_action(self.n, self.levels, cells, reserved, i, proposed, (gx, gy, 1),
                            self.rng)

    def plan(self, wheres: Sequence[int]) -> tuple[list[int], dict]:
        cells = self._cells(wheres)
        reserved: list[Cell | None] = [None] * self.drones
        actions = []
        refused = 0
        for i in range(self.drones):
            action, replaced = self._plan_drone(i, cells, reserved)
            refused += replaced
            reserved[i] = intended_cell(self.n, self.levels, cells[i], action)
            actions.append(action)
        return actions, {"simulations": 0, "refused": refused}

    def plan_drone(self, wheres: Sequence[int | None], reserved: Sequence[Cell | None], i: int
                   ) -> tuple[int, dict]:
        """Drone i's action alone, when drones decide at their own pace: legal against every
        drone's cell and the others' standing reservations (`reserved[i]` is ignored); a
        landed drone's `wheres` entry is None."""
        others = others_reservations(self.drones, i, wheres, reserved)
        cells = self._cells(wheres)
        action, replaced = self._plan_drone(i, cells, others)
        return action, {"simulations": 0, "replaced": bool(replaced)}
