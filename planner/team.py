"""A team of drones over one belief in the field variant: the world, the filter, the rule.

k drones (1..`MAX_DRONES`) fly one field mission; each has its own cell (x, y, z). One
decision round is every drone taking one action. The round is resolved in drone order
(drone 0 first), with the field model's rules for each drone (`docs/model.md`):

- a look reports a detection for that drone's footprint, taken before the target walks;
- a move goes as commanded with p_move, else one of the other in-bounds displacements;
- the target is found when any drone is at its cell at level 1 after the moves; if not,
  a walking target then takes its one step of the round (p_target_move, a uniform in-field
  4-neighbour), and is found if it walks under a drone at level 1.

The world draws from the same stream in the same order as the single-drone model's step
(`planner.models.search_step`), drone after drone, so a team of one replays the field
model's episode exactly. With `noise="keyed"` (for paired comparisons of policies) each
draw is instead keyed by what it decides: a look's by its cell and how many looks that
cell has had, a drone's move noise by the drone and the round, the target's walk by the
round. Two policies that take the same look get the same answer, whatever they did
before, and a walking target walks the same path under every policy until it is found.

The belief is one (`TeamBelief`): every drone's look multiplies it by that look's
likelihood, every drone at level 1 empties its cell (it is there and has not found the
target), in drone order; then the round's target motion is predicted once, and the
level-1 cells are emptied again.

Deconfliction (`docs/team-search.md`): no two drones ever hold the same cell at the same
level. Each command reserves its drone's intended next cell: the cell itself for a look
or a move against the geofence, else the commanded landing. A round is legal when every
drone's reservation differs from every other drone's current cell and from every other
drone's reservation (`check_round`): so no two drones aim at one cell, none enters a cell
another holds now (it may not leave), and none swap. The world refuses an illegal round
(`ValueError` naming the drone) and changes nothing. Move noise is resolved under the
same rule: a landing that would enter a cell another drone holds, has reserved, or has
just landed in (drones resolved earlier in the round) is not flown, and the drone holds
its cell, as its collision avoidance would keep it. A look (hovering) is always legal:
a drone's own cell is nobody's reservation, since reservations avoid every current cell.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner._numba import jit, make_rng, rng_int, rng_uniform, sample_cdf
from planner.belief import _predict_target_motion
from planner.config import LOOK, MAX_DRONES, ModelConfig
from planner.models import (
    DET_FOUND,
    DET_NEGATIVE,
    DET_NONE,
    DET_POSITIVE,
    MOVE_DX,
    MOVE_DY,
    MOVE_DZ,
    _target_neighbours,
    detector_accuracy,
)

Cell = tuple[int, int, int]

# TeamWorld's noise: "stream" (the single-drone model's order of draws) or "keyed".
WORLD_NOISE = ("stream", "keyed")
# `keyed`: the first number of each kind of draw's key.
_LOOK_DRAW, _SLIP_DRAW, _ASTRAY_DRAW, _WALK_DRAW, _WALK_TO_DRAW = range(5)


def check_drones(drones: object) -> int:
    """The team's size, 1..MAX_DRONES; `ValueError` naming `drones` otherwise."""
    if isinstance(drones, bool) or not isinstance(drones, int | np.integer) \
            or not 1 <= drones <= MAX_DRONES:
        raise ValueError(f"drones: {drones!r} is outside [1, {MAX_DRONES}]")
    return int(drones)


def check_cells(n: int, levels: int, cells: Sequence[Sequence[int]], name: str = "starts",
                drones: int | None = None) -> list[Cell]:
    """Drone cells as (x, y, z) tuples, in the field and pairwise distinct; `ValueError`
    naming `name[i]` otherwise."""
    if isinstance(cells, str | bytes) or not isinstance(cells, Sequence):
        raise ValueError(f"{name}: expected one cell [x, y, z] per drone")
    if drones is None:
        check_drones(len(cells))
    elif len(cells) != drones:
        raise ValueError(f"{name}: {len(cells)} cells for {drones} drones")
    out: list[Cell] = []
    for i, cell in enumerate(cells):
        if isinstance(cell, str | bytes) or not isinstance(cell, Sequence) or len(cell) != 3:
            raise ValueError(f"{name}[{i}]: expected a cell [x, y, z], got {cell!r}")
        for axis, value, low, high in zip("xyz", cell, (0, 0, 1), (n - 1, n - 1, levels),
                                          strict=True):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) \
                    or not low <= value <= high:
                raise ValueError(f"{name}[{i}].{axis}: {value!r} is outside [{low}, {high}]")
        here = (int(cell[0]), int(cell[1]), int(cell[2]))
        if here in out:
            raise ValueError(f"{name}[{i}]: drone {i} starts in the cell and level of drone "
                             f"{out.index(here)}, {list(here)}: two drones never share one")
        out.append(here)
    return out


def where_of(n: int, cell: Cell) -> int:
    """The model's encoding of a drone cell: ((z - 1) * n + y) * n + x."""
    x, y, z = cell
    return ((z - 1) * n + y) * n + x


def cell_of(n: int, where: int) -> Cell:
    m = n * n
    return where % n, (where // n) % n, where // m + 1


def intended_cell(n: int, levels: int, cell: Cell, action: int) -> Cell:
    """The cell a command reserves: its own for a look or a move against the geofence, else
    the commanded landing."""
    if action == LOOK:
        return cell
    x, y, z = cell
    nx, ny, nz = x + int(MOVE_DX[action]), y + int(MOVE_DY[action]), z + int(MOVE_DZ[action])
    if 0 <= nx < n and 0 <= ny < n and 1 <= nz <= levels:
        return nx, ny, nz
    return cell


def conflict(cells: Sequence[Cell], reserved: Sequence[Cell | None], i: int,
             wanted: Cell) -> str | None:
    """Why drone i may not reserve `wanted` (another drone holds it, or reserved it), or None."""
    for j, other in enumerate(cells):
        if j != i and other == wanted:
            return f"drone {j} holds {list(wanted)}"
    for j, other in enumerate(reserved):
        if j != i and other is not None and other == wanted:
            return f"drone {j} has reserved {list(wanted)}"
    return None


def others_reservations(drones: int, i: int, wheres: Sequence[int | None],
                        reserved: Sequence[Cell | None]) -> list[Cell | None]:
    """The standing reservations drone i decides against, when drones decide at their own
    pace: the others' (its own left out); `ValueError` for a drone index outside the team,
    a deciding drone with no cell (landed), or not one reservation per drone."""
    if not 0 <= i < drones:
        raise ValueError(f"drone: {i!r} is outside [0, {drones - 1}]")
    if len(wheres) == drones and wheres[i] is None:
        raise ValueError(f"wheres[{i}]: the drone that decides needs its cell")
    if len(reserved) != drones:
        raise ValueError(f"reserved: expected {drones} entries, one per drone")
    return [None if j == i else cell for j, cell in enumerate(reserved)]


def check_actions(actions: Sequence[int], drones: int) -> list[int]:
    if isinstance(actions, str | bytes) or not isinstance(actions, Sequence) \
            or len(actions) != drones:
        raise ValueError(f"actions: expected one action per drone ({drones})")
    out = []
    for i, a in enumerate(actions):
        if isinstance(a, bool) or not isinstance(a, int | np.integer) or not 0 <= a <= LOOK:
            raise ValueError(f"actions[{i}]: {a!r} is not an action index 0..6")
        out.append(int(a))
    return out


def check_round(n: int, levels: int, cells: Sequence[Cell], actions: Sequence[int]) -> list[Cell]:
    """The round's reservations, in drone order; `ValueError` naming the first drone whose
    command breaks the rule (see the module docstring)."""
    reserved: list[Cell | None] = [None] * len(cells)
    for i, (cell, action) in enumerate(zip(cells, actions, strict=True)):
        wanted = intended_cell(n, levels, cell, action)
        why = conflict(cells, reserved, i, wanted)
        if why is not None:
            raise ValueError(f"actions[{i}]: drone {i}'s command from {list(cell)} would take "
                             f"{list(wanted)}, but {why}: two drones never share a cell and level")
        reserved[i] = wanted
    return reserved  # type: ignore[return-value]


@dataclass(frozen=True)
class TeamObservation:
    """What a round tells: every drone's cell (encoded, `where_of`) and detection
    (`planner.models` DET_*), in drone order; whether and by whom the target was found;
    which drones held their cell because noise would have taken them into another's."""

    wheres: tuple[int, ...]
    detections: tuple[int, ...]
    found: bool
    found_by: int
    held: tuple[int, ...]


class TeamWorld:
    """The true world of a team episode: k drone cells and the target's ground cell.

    `step(actions)` plays one round (module docstring) and returns a `TeamObservation`;
    an illegal round raises `ValueError` and changes nothing. Seeded by (seed, stream) on
    the kernels' RNG (`planner._numba.make_rng`); the target is drawn from the prior
    without the start cells at level 1 (as the single-drone episode draws it) unless given.
    """

    def __init__(self, model: ModelConfig, starts: Sequence[Sequence[int]], seed: int = 0,
                 stream: int = 0, target: tuple[int, int] | None = None,
                 noise: str = "stream") -> None:
        if model.variant != "field":
            raise ValueError("variant: a team flies the field variant only")
        if noise not in WORLD_NOISE:
            raise ValueError(f"noise: {noise!r} is not one of {list(WORLD_NOISE)}")
        self.noise = noise
        self._key = (int(seed), int(stream))
        self._looks_from: dict[Cell, int] = {}  # `keyed`: looks taken from each cell
        self.model = model
        self.n = model.n
        self.levels = model.n_levels
        self.cells = check_cells(self.n, self.levels, starts)
        self.drones = len(self.cells)
        self.rng = make_rng(seed, stream)
        self.accuracies = [1.0] + [detector_accuracy(model.obs_accuracy, z)
                                   for z in range(1, self.levels + 1)]
        if target is None:
            belief = start_belief(model, self.cells)
            support = np.flatnonzero(belief > 0.0)
            cdf = np.cumsum(belief[support])
            t = int(support[sample_cdf(self.rng, cdf)])
            target = (t % self.n, t // self.n)
        tx, ty = target
        if not (0 <= tx < self.n and 0 <= ty < self.n):
            raise ValueError(f"target: {target!r} is outside the field")
        if (tx, ty, 1) in self.cells:
            raise ValueError("target: a drone starts on the target")
        self.target = (int(tx), int(ty))
        self.rounds = 0
        self.done = False

    @property
    def wheres(self) -> list[int]:
        return [where_of(self.n, c) for c in self.cells]

    def _draw(self, *key: int) -> float:
        """A uniform in [0, 1): the stream's next (`noise` "stream"), or one fixed by the
        episode's seed and `key` (`noise` "keyed")."""
        if self.noise == "stream":
            return rng_uniform(self.rng)
        return float(np.random.default_rng([*self._key, *key]).random())

    def _choose(self, count: int, *key: int) -> int:
        """One of `count` choices, uniformly: from the stream, or fixed by `key`."""
        if self.noise == "stream":
            return rng_int(self.rng, count)
        return int(self._draw(*key) * count)

    def _found_by(self) -> int:
        tx, ty = self.target
        for i, (x, y, z) in enumerate(self.cells):
            if z == 1 and x == tx and y == ty:
                return i
        return -1

    def step(self, actions: Sequence[int]) -> TeamObservation:
        if self.done:
            raise RuntimeError("the episode has ended")
        actions = check_actions(actions, self.drones)
        n, levels = self.n, self.levels
        reserved = check_round(n, levels, self.cells, actions)
        p_move = self.model.p_move
        tx, ty = self.target
        detections = []
        held = []
        for i, a in enumerate(actions):
            x, y, z = self.cells[i]
            if a == LOOK:
                inside = abs(x - tx) <= z - 1 and abs(y - ty) <= z - 1
                count = 0
                if self.noise == "keyed":
                    count = self._looks_from.get((x, y, z), 0)
                    self._looks_from[(x, y, z)] = count + 1
                right = self._draw(_LOOK_DRAW, x, y, z, count) < self.accuracies[z]
                detections.append(DET_POSITIVE if inside == right else DET_NEGATIVE)
                continue
            detections.append(DET_NONE)
            others = [d for d in range(6) if d != a
                      and 0 <= x + MOVE_DX[d] < n and 0 <= y + MOVE_DY[d] < n
                      and 1 <= z + MOVE_DZ[d] <= levels]
            attempted = a
            if others and self._draw(_SLIP_DRAW, i, self.rounds) >= p_move:
                attempted = others[self._choose(len(others), _ASTRAY_DRAW, i, self.rounds)]
            landing = intended_cell(n, levels, (x, y, z), attempted)
            if landing != (x, y, z) and conflict(self.cells, reserved, i, landing) is not None:
                held.append(i)  # its avoidance keeps it where it is
                continue
            self.cells[i] = landing
        self.rounds += 1
        found_by = self._found_by()
        if found_by < 0 and self.model.p_target_move > 0.0:
            if self._draw(_WALK_DRAW, self.rounds) < self.model.p_target_move:
                neighbours = np.empty(4, dtype=np.int64)
                count = _target_neighbours(n, tx, ty, neighbours)
                t = int(neighbours[self._choose(count, _WALK_TO_DRAW, self.rounds)])
                self.target = (t % n, t // n)
            found_by = self._found_by()
        if found_by >= 0:
            detections[found_by] = DET_FOUND
            self.done = True
        return TeamObservation(tuple(self.wheres), tuple(detections), found_by >= 0, found_by,
                               tuple(held))


def start_belief(model: ModelConfig, cells: Sequence[Cell]) -> np.ndarray:
    """The prior over the target's cell without the drones' start cells at level 1,
    normalised (as `planner.problem.SearchProblem.start_belief` for one drone)."""
    n = model.n
    belief = np.full(n * n, 1.0) if model.prior is None else \
        np.asarray(model.prior, dtype=np.float64).copy()
    belief /= belief.sum()
    for x, y, z in cells:
        if z == 1:
            belief[y * n + x] = 0.0
    total = belief.sum()
    if not total > 0.0:
        raise ValueError("starts: the prior puts all its weight under the drones' start cells")
    return belief / total


# --- the one belief --------------------------------------------------------------------------

@jit
def team_belief_update(n: int, obs_accuracy: float, p_target_move: float, belief: np.ndarray,
                       wheres: np.ndarray, looked: np.ndarray, detections: np.ndarray,
                       looked_from: np.ndarray, out: np.ndarray, scratch: np.ndarray) -> float:
    """out <- the belief after a round without a find: in drone order, each look's
    likelihood (from `looked_from[i]`, the drone's cell when it looked) and each level-1
    drone's cell emptied (`wheres[i]`, its cell after the round); then the target's motion,
    and the level-1 cells emptied again; normalised. Returns the total before normalising
    (0: the round cannot happen under the belief, `out` undefined)."""
    m = n * n
    k = wheres.shape[0]
    for t in range(m):
        out[t] = belief[t]
    for i in range(k):
        if looked[i]:
            where = looked_from[i]
            x = where % n
            y = (where // n) % n
            z = where // m + 1
            accuracy = 0.5 * (1.0 + obs_accuracy ** (z - 1))
            seen = detections[i] == DET_POSITIVE
            for t in range(m):
                inside = abs(x - t % n) <= z - 1 and abs(y - t // n) <= z - 1
                out[t] *= accuracy if inside == seen else 1.0 - accuracy
        if wheres[i] < m:
            out[wheres[i]] = 0.0
    if p_target_move > 0.0:
        _predict_target_motion(n, p_target_move, out, scratch)
        for i in range(k):
            if wheres[i] < m:
                out[wheres[i]] = 0.0
    total = 0.0
    for t in range(m):
        total += out[t]
    if total <= 0.0:
        return 0.0
    inverse = 1.0 / total
    for t in range(m):
        out[t] *= inverse
    return total


class TeamBelief:
    """The one belief over the target's cell that every drone's observations update.

    `update(before, actions, observation)` takes the round's cells before it (encoded),
    its actions and its `TeamObservation`; an observation the belief cannot explain raises
    `ValueError` and leaves the belief as it was.
    """

    def __init__(self, model: ModelConfig, starts: Sequence[Cell]) -> None:
        self.n = model.n
        self.obs_accuracy = float(model.obs_accuracy)
        self.p_target_move = float(model.p_target_move)
        self.probabilities = start_belief(model, starts)
        self.done = False
        m = self.n * self.n
        self._out = np.empty(m)
        self._scratch = np.empty(m)

    def update(self, before: Sequence[int], actions: Sequence[int],
               observation: TeamObservation) -> float:
        if self.done:
            raise ValueError("observation: the episode has ended (target found)")
        if observation.found:
            self.probabilities[:] = 0.0
            x, y, _ = cell_of(self.n, observation.wheres[observation.found_by])
            self.probabilities[y * self.n + x] = 1.0
            self.done = True
            return 1.0
        k = len(observation.wheres)
        if len(before) != k or len(actions) != k:
            raise ValueError("observation: one cell, action and detection per drone")
        looked = np.array([a == LOOK for a in actions], dtype=np.bool_)
        detections = np.asarray(observation.detections, dtype=np.int64)
        for i in range(k):
            if looked[i] and detections[i] not in (DET_POSITIVE, DET_NEGATIVE):
                raise ValueError(f"observation.detections[{i}]: a look reports seen or not seen")
            if not looked[i] and detections[i] != DET_NONE:
                raise ValueError(f"observation.detections[{i}]: a move reports no detection")
        m = self.n * self.n
        # Level-1 cells as ground indices; other levels as m (nothing to empty).
        ground = np.array([w if w < m else m for w in observation.wheres], dtype=np.int64)
        total = team_belief_update(self.n, self.obs_accuracy, self.p_target_move,
                                   self.probabilities, ground, looked, detections,
                                   np.asarray(before, dtype=np.int64), self._out, self._scratch)
        if not total > 0.0:
            raise ValueError("observation: impossible under the belief")
        self.probabilities, self._out = self._out, self.probabilities
        return float(total)
