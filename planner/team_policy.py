"""A team mission's planner when drones step at their own pace: one belief, k drones.

`planner.team` and `planner.team_search` play a team in rounds (every drone acts, then the
target walks). In a real flight the drones answer at different times, so the service
needs a decision for one drone at a time, from every observation that has arrived from any
drone. `TeamPolicy` is that: `update(drone, action, observation)` folds one drone's report
into the one belief, `act(drone)` plans that drone's next action.

The model, step by step (the team model of `docs/team-search.md`, with time in drone steps):

- One drone's report: a look multiplies the belief by its likelihood; a drone at level 1
  empties its cell (it is there and has not found the target). Then the target's walk is
  predicted with `p_target_move / k`: the target walks `p_target_move` per round of k
  drone steps on average, so a team of one is the single-drone model, and the target's pace
  in time does not depend on how many drones fly. Every drone's level-1 cell is emptied
  again (the target would be found walking under it).
- A report must fit the drone's previous cell and command: a look stays; a move lands on
  the commanded cell, another in-field neighbour (move noise), or stays (the agent refused
  it, or the vehicle held). A report of a cell another drone holds is refused: two drones
  never share a cell and level. Either is `ValueError`, and nothing changes.
- Reservations (`planner.team`'s rule): each decision reserves its drone's intended next
  cell; `act(drone)` is legal against every other drone's cell and standing reservation, and
  reports those cells (`stats["reserved"]`) so that the agent can refuse a move into one.
  A drone's reservation stands until its next report. A drone that has landed is
  `release`d: its cell and reservation are free and the others stop planning around it.
  A drone that has only gone quiet (a lost link) keeps its cell and reservation.

Determinism: with a `simulations` budget (or no time budget), the same sequence of
updates and decisions gives the same decisions (the planners' tie-breaks are seeded).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from planner.config import (
    ACTION_NAMES,
    LOOK,
    TEAM_ALGORITHMS,
    Decision,
    ModelConfig,
    Observation,
    PlannerConfig,
    action_index,
)
from planner.models import DET_NEGATIVE, DET_NONE, DET_POSITIVE, MOVE_DX, MOVE_DY, MOVE_DZ
from planner.problem import SearchProblem
from planner.team import (
    Cell,
    check_cells,
    check_drones,
    intended_cell,
    start_belief,
    team_belief_update,
    where_of,
)
from planner.team_baselines import SectorLawnmower
from planner.team_search import TeamSearch


def _reachable(n: int, levels: int, cell: Cell, action: int) -> set[Cell]:
    """Where a drone may report itself after `action` from `cell`: the cell itself (a look, a
    refused or held move, or a move against the geofence), or an in-field neighbour."""
    out = {cell}
    if action == LOOK:
        return out
    x, y, z = cell
    for d in range(LOOK):
        nx, ny, nz = x + int(MOVE_DX[d]), y + int(MOVE_DY[d]), z + int(MOVE_DZ[d])
        if 0 <= nx < n and 0 <= ny < n and 1 <= nz <= levels:
            out.add((nx, ny, nz))
    return out


class TeamPolicy:
    """k drones over one belief, decided one drone at a time (module docstring).

    Owns the belief (n*n floats and two scratch arrays), each drone's last known cell and
    reservation, and the team planner: `team-search` (`TeamSearch`, coordination
    `arrival`) or `sector-lawnmower` (`SectorLawnmower`).
    """

    def __init__(self, model: ModelConfig, planner: PlannerConfig, drones: int,
                 starts: Sequence[Sequence[int]]) -> None:
        if model.variant != "field":
            raise ValueError("variant: a team flies the field variant only")
        if planner.algorithm not in TEAM_ALGORITHMS:
            raise ValueError(f"algorithm: a team flies one of {TEAM_ALGORITHMS}, not "
                             f"{planner.algorithm!r}")
        self.model = model
        self.config = planner
        self.drones = check_drones(drones)
        self.n = model.n
        self.levels = model.n_levels
        m = self.n * self.n
        self._scratch = np.empty(m)
        self._out = np.empty(m)
        self.should_stop: Any = None
        if planner.algorithm == "team-search":
            self._team: Any = TeamSearch(SearchProblem(model), self.drones, seed=planner.seed)
        else:
            self._team = SectorLawnmower(self.n, self.levels, self.drones, seed=planner.seed)
        self.reset(starts)

    def reset(self, starts: Sequence[Sequence[int]]) -> None:
        """A new search from the drones' start cells ([x, y, z] each, pairwise distinct)."""
        cells = check_cells(self.n, self.levels, starts, drones=self.drones)
        self.probabilities = start_belief(self.model, cells)
        self.cells: list[Cell | None] = list(cells)
        self.reservations: list[Cell | None] = [None] * self.drones
        self.steps = [0] * self.drones
        self.decisions = 0
        self.done = False
        self.found_by: int | None = None
        if isinstance(self._team, TeamSearch):
            self._team.reset()
        else:
            self._team.reset(cells)

    def _check_drone(self, drone: object) -> int:
        if isinstance(drone, bool) or not isinstance(drone, int | np.integer) \
                or not 0 <= drone < self.drones:
            raise ValueError(f"drone: {drone!r} is outside [0, {self.drones - 1}]")
        if self.cells[int(drone)] is None:
            raise ValueError(f"drone: drone {drone} has landed")
        return int(drone)

    def update(self, drone: int, action: int | str,
               observation: Mapping[str, Any] | Observation) -> None:
        """Fold drone `drone`'s report after `action` into the belief; `ValueError`, changing
        nothing, for a report that cannot happen (module docstring)."""
        i = self._check_drone(drone)
        a = action_index(action)
        obs = Observation.from_dict(observation)
        if self.done:
            raise ValueError("observation: the search has ended (target found)")
        before = self.cells[i]
        assert before is not None
        if obs.found:
            x = before[0] if obs.x is None else obs.x
            y = before[1] if obs.y is None else obs.y
            if not (0 <= x < self.n and 0 <= y < self.n):
                raise ValueError(f"observation: ({x}, {y}) is outside the field")
            self.probabilities[:] = 0.0
            self.probabilities[y * self.n + x] = 1.0
            self.cells[i] = (x, y, 1)
            self.reservations[i] = None
            self.steps[i] += 1
            self.done = True
            self.found_by = i
            return
        if obs.x is None or obs.y is None or obs.z is None:
            raise ValueError("observation: a field drone reports its cell x, y and z")
        after = (obs.x, obs.y, obs.z)
        if after not in _reachable(self.n, self.levels, before, a):
            raise ValueError(f"observation: drone {i} cannot be at {list(after)} after "
                             f"{ACTION_NAMES[a]} from {list(before)}")
        for j, cell in enumerate(self.cells):
            if j != i and cell == after:
                raise ValueError(f"observation: drone {i} reports {list(after)}, the cell "
                                 f"drone {j} holds: two drones never share a cell and level")
        if a == LOOK and obs.detection is None:
            raise ValueError("observation.detection: a look reports true or false")
        if a != LOOK and obs.detection is not None:
            raise ValueError("observation.detection: a move reports no detection (null)")
        m = self.n * self.n
        ground = np.array([m if c is None or c[2] != 1 or j == i else where_of(self.n, c)
                           for j, c in enumerate(self.cells)], dtype=np.int64)
        ground[i] = where_of(self.n, after) if after[2] == 1 else m
        looked = np.zeros(self.drones, dtype=np.bool_)
        looked[i] = a == LOOK
        detections = np.full(self.drones, DET_NONE, dtype=np.int64)
        if a == LOOK:
            detections[i] = DET_POSITIVE if obs.detection else DET_NEGATIVE
        looked_from = np.zeros(self.drones, dtype=np.int64)
        looked_from[i] = where_of(self.n, before)
        total = team_belief_update(self.n, float(self.model.obs_accuracy),
                                   float(self.model.p_target_move) / self.drones,
                                   self.probabilities, ground, looked, detections, looked_from,
                                   self._out, self._scratch)
        if not total > 0.0:
            raise ValueError("observation: impossible under the belief")
        self.probabilities, self._out = self._out, self.probabilities
        self.cells[i] = after
        self.reservations[i] = None
        self.steps[i] += 1

    def others(self, drone: int) -> list[list[int]]:
        """The cells drone `drone` may not enter: every other drone's cell and reservation."""
        out: list[list[int]] = []
        for j in range(self.drones):
            if j == drone:
                continue
            for cell in (self.cells[j], self.reservations[j]):
                if cell is not None and list(cell) not in out:
                    out.append(list(cell))
        return out

    def act(self, drone: int) -> Decision:
        """Drone `drone`'s next action, reserving its next cell (module docstring)."""
        i = self._check_drone(drone)
        if self.done:
            raise RuntimeError("the search has ended: the target was found")
        wheres = [None if c is None else where_of(self.n, c) for c in self.cells]
        steps_left = max(self.model.max_steps - self.steps[i], 1)
        if isinstance(self._team, TeamSearch):
            action, stats = self._team.plan_drone(self.probabilities, wheres,
                                                  self.reservations, i, steps_left,
                                                  self.config.time_ms, self.config.simulations)
        else:
            action, stats = self._team.plan_drone(wheres, self.reservations, i)
        cell = self.cells[i]
        assert cell is not None
        reserved = self.others(i)
        self.reservations[i] = intended_cell(self.n, self.levels, cell, action)
        self.decisions += 1
        stats = {**stats, "action": ACTION_NAMES[action], "drone": i, "reserved": reserved,
                 "reservation": list(self.reservations[i])}
        return Decision(action, stats)

    def release(self, drone: int) -> None:
        """Drone `drone` has landed: its cell and reservation are free, and the others stop
        planning around it. It takes no more decisions."""
        i = self._check_drone(drone)
        self.cells[i] = None
        self.reservations[i] = None
        if isinstance(self._team, TeamSearch):
            self._team.forget(i)

    def belief(self) -> np.ndarray:
        """The (n, n) belief over the target's ground cell, indexed [y, x]."""
        return self.probabilities.reshape(self.n, self.n).copy()

    @property
    def memory_bytes(self) -> int:
        team = getattr(self._team, "searches", [])
        return 3 * self.probabilities.nbytes + sum(s.nbytes for s in team)
