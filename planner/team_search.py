"""The team search: k drones planned one after another over the one belief.

A joint plan over 7^k actions per step does not scale; this one is sequential. In drone
order, each drone plans with `planner.field_search.FieldSearch` (the single-drone
planner, unchanged) on the team's belief conditioned on the *expected misses* of the
drones planned before it in the round: for the case where they find nothing, which is
the only case in which its own plan matters. Conditioning on a miss is a multiply and a
renormalise: a look from (c, z) that does not see the target multiplies its footprint's
cells by 1 - a(z) and the rest by a(z); a pass at level 1 empties a cell.

What a drone's intention leaves to the others as expected misses (`coordination`); its
intention is its next step's look or level-1 cell, plus what it is flying to: the
footprint of the look its macro-action aims at, or, on a level-1 tour, the cells of a
greedy tour from its next cell (mass discounted by travel, as the planner's own tour;
`greedy_tour`) that it reaches within `tour_horizon` steps.

- `arrival` (the default): every other drone's intention, each part of it a miss for
  drone i only where that drone gets there first (expected steps; ties to the lower
  index): the drones planned before i in the same decision with their new intentions,
  those after it with the ones they planned at the decision before. So a drone that plans first does not
  claim an area that a later one would reach sooner, and the first drone, too, plans
  around the others.
- `arrival-commit`: `arrival`, and a drone flying to a look keeps it, rather than turning to
  the plan's new best, while the look's value is at least (1 - `commit_margin`) times the
  best's (`FieldSearch.look_value`): the others' intentions change every round, and with
  them each drone's best, which turns drones away from looks they are flying to.
- `arrival-sweep`: `arrival`, then `sweeps` re-planning passes over the team within the
  round, each drone (its macro as it was before the round) against every other's newest
  intention, legal against every other's newest reservation; a re-plan starts only while
  what is left of the round's budget holds one as long as the slowest so far. In
  `plan_drone` (one drone's step) it is `arrival`.
- `yield_weight` (a knob of the `arrival` family, not a coordination): in drone i's view,
  after the others' intentions, the cells another drone reaches sooner at level 1 weigh
  `yield_weight` times their mass. An intention holds only what a drone flies to next;
  beyond it, drone i's own tour would count the ground nearer the others as its own, and
  drones launched side by side would leave for the same ground. `balance` moves that split
  so that each drone's ground holds an equal share of the belief; `spare_looks` exempts the
  footprints of a drone's own sightings from it.
- `macro`: the intentions of the drones planned before it in the same decision, whoever
  gets there first.
- `next`: their next step's look or level-1 cell only.
- `sector`: no conditioning; each drone plans on the belief restricted to its strip of
  columns (the field cut into k strips, drones assigned left to right by their x at
  the first decision), the whole belief if its strip holds no mass.
- `voronoi`: no conditioning; each drone plans on the belief restricted to the cells it
  reaches first at level 1 (a split of the field that moves with the drones), the whole
  belief if those hold no mass.
- `none`: no conditioning: every drone plans on the team's belief alone.

The choice among them was measured (`docs/team-search.md`; the two `arrival` variants in
the team-planner study in docs/studies/, where neither beat `arrival`).

Deconfliction (`planner.team`'s rule): each drone's action is checked against the cells
the team holds and the reservations of the drones planned before it; a refused action is
replaced by the legal move whose reserved cell is nearest (steps in x, y and z) to where
the drone was going (its macro's look cell, or the refused cell), ties broken by the
planner's seeded generator; a look (hovering, always legal) only when no move is. So
the plan never breaks the rule, which the world enforces.

Budget: `time_ms` is the round's, for all k drones: each drone gets what is left of it
divided by the drones still to plan.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from planner._numba import jit
from planner.config import LOOK, MAX_DRONES, TEAM_COORDINATIONS
from planner.field_search import FieldSearch, FieldSearchSettings, step_toward
from planner.models import (
    FP_OBS_ACCURACY,
    FP_P_MOVE,
    IP_LEVELS,
    IP_N,
    KIND_FIELD,
    detector_accuracy,
)
from planner.team import (
    Cell,
    cell_of,
    check_drones,
    conflict,
    intended_cell,
    others_reservations,
    where_of,
)


@dataclass(frozen=True)
class TeamSearchSettings:
    """Knobs of the team search.

    coordination: how a drone takes the others' intentions (module docstring): `arrival`,
        `arrival-commit`, `arrival-sweep`, `macro`, `next`, `sector`, `voronoi` or `none`.
        `arrival`: measured against the others in the team-search studies in docs/studies/.
    tour_horizon: steps of a touring drone's projected tour whose cells are taken as misses
        (the `arrival` family, `macro`): the cells it reaches within that many expected steps.
    commit_margin: `arrival-commit`: a drone keeps flying to the look it is flying to while
        that look's value is at least (1 - commit_margin) times the plan's best.
    sweeps: `arrival-sweep`: re-planning sweeps over the team after its first pass, each
        drone against the others' newest intentions, as the round's budget allows.
    yield_weight: the `arrival` family: in a drone's view, the weight of the cells another
        drone reaches sooner at level 1 (1: no weighting; 0: the `voronoi` split on top of
        the intentions). The intentions leave the others only what each drone flies to
        next; the weight leaves them, softly, the ground nearer them, which a drone's own
        tour would otherwise count as its own. 0.5: measured against 1, 0.75 and 0.25 in
        the team-yield study in docs/studies/.
    spare_looks: with the weight, how many of a drone's latest looks are kept to spare its
        sightings: the footprint of one that holds more of the belief now than when the
        drone chose it (it saw something) keeps its full mass in that drone's view. 0: none.
        Measured in the team-balance study in docs/studies/ (no resolved gain: off).
    balance: with the weight, 0 (off), or a power p in (0, 1]: the ground each drone is
        nearest is taken by straight-line distance plus z - 1 with an offset for each drone
        (`balance_offsets`), so that every drone's ground holds an equal share of the
        belief raised to p (1: of the belief; towards 0: of the area the belief covers):
        drones launched side by side otherwise split the field by a line between them,
        whatever the prior. Off: steps, no offsets. Measured in the team-balance study in
        docs/studies/.
    lead: the `arrival` family: drone 0 plans on the team's belief alone, as one drone
        would (neither the others' intentions nor the weight), and the others plan around
        it: a hedge between the targets one drone finds soon, near the prior's heart, which
        the leader flies to as one drone does, and those far from it, which the others'
        yield sends them to. Off: every drone plans around the others.
    alone_after_sighting: the `arrival` family: a drone whose looks from its latest look's
        cell saw something on balance (the footprint holds more of the team's belief now than
        when the drone chose the first of them: a repeated look that misses after a sighting
        does not end it) plans on the team's belief alone, as one drone would (as `lead`'s
        leader does), until that share falls back. Off: the drone plans around the others
        throughout. Measured in the tempers-and-sightings study in docs/studies/: level at 2
        and 4 drones; the slow confirmation it was built for was mostly the detector's misses.
    drone_tempers: empty (the default): every drone's planner plans on the belief raised to
        `field.planning_temper`. Else one power in (0, 1] per drone, in drone order, that
        drone's planner's temper: a hedge by temper, a sharper view for the prior's heart and
        a flatter one for its low ground. 0.5 / 0.3 at 2 drones: level, and slower on the
        targets far from the heart (the same study).
    field: the single-drone planner's settings.
    """

    coordination: str = "arrival"
    tour_horizon: int = 8
    commit_margin: float = 0.1
    sweeps: int = 1
    yield_weight: float = 0.5
    spare_looks: int = 0
    balance: float = 0.0
    lead: bool = False
    alone_after_sighting: bool = False
    drone_tempers: tuple[float, ...] = ()
    field: FieldSearchSettings = field(default_factory=FieldSearchSettings)

    def __post_init__(self) -> None:
        if self.coordination not in TEAM_COORDINATIONS:
            raise ValueError(f"coordination: {self.coordination!r} is not one of "
                             f"{TEAM_COORDINATIONS}")
        if isinstance(self.tour_horizon, bool) or not isinstance(self.tour_horizon, int) \
                or not 0 <= self.tour_horizon <= 256:
            raise ValueError(f"tour_horizon: {self.tour_horizon!r} is outside [0, 256]")
        if isinstance(self.commit_margin, bool) \
                or not isinstance(self.commit_margin, int | float) \
                or not 0.0 <= self.commit_margin < 1.0:
            raise ValueError(f"commit_margin: {self.commit_margin!r} is outside [0, 1)")
        if isinstance(self.sweeps, bool) or not isinstance(self.sweeps, int) \
                or not 0 <= self.sweeps <= 4:
            raise ValueError(f"sweeps: {self.sweeps!r} is outside [0, 4]")
        if isinstance(self.yield_weight, bool) \
                or not isinstance(self.yield_weight, int | float) \
                or not 0.0 <= self.yield_weight <= 1.0 or math.isnan(self.yield_weight):
            raise ValueError(f"yield_weight: {self.yield_weight!r} is outside [0, 1]")
        if isinstance(self.spare_looks, bool) or not isinstance(self.spare_looks, int) \
                or not 0 <= self.spare_looks <= 64:
            raise ValueError(f"spare_looks: {self.spare_looks!r} is outside [0, 64]")
        if isinstance(self.balance, bool) or not isinstance(self.balance, int | float) \
                or not 0.0 <= self.balance <= 1.0 or math.isnan(self.balance):
            raise ValueError(f"balance: {self.balance!r} is outside [0, 1]")
        if not isinstance(self.lead, bool):
            raise ValueError(f"lead: {self.lead!r} is not true or false")
        if not isinstance(self.alone_after_sighting, bool):
            raise ValueError(f"alone_after_sighting: {self.alone_after_sighting!r} is not true "
                             "or false")
        if not isinstance(self.drone_tempers, tuple) or len(self.drone_tempers) > MAX_DRONES \
                or any(isinstance(t, bool) or not isinstance(t, int | float) or not 0.0 < t <= 1.0
                       for t in self.drone_tempers):
            raise ValueError(f"drone_tempers: {self.drone_tempers!r} is not a tuple of at most "
                             f"{MAX_DRONES} powers in (0, 1]")
        if self.drone_tempers and self.field.temper_of != "belief":
            raise ValueError("drone_tempers: a temper per drone needs the field settings' "
                             "temper_of 'belief'")


# Coordinations that plan on the others' intentions with their arrival times.
ARRIVAL_FAMILY = ("arrival", "arrival-commit", "arrival-sweep")
# `balance`: corrections of the drones' offsets; the last step is 0.85^32, 0.6%, of the first.
BALANCE_ROUNDS = 32


# --- kernels ---------------------------------------------------------------------------------

@jit
def condition_look_miss(belief: np.ndarray, n: int, cx: int, cy: int, z: int,
                        accuracy: float) -> bool:
    """belief <- belief given that a look from (cx, cy, z) does not see the target (in place,
    normalised); False, and the belief unchanged, when that cannot happen."""
    miss_in = 1.0 - accuracy
    miss_out = accuracy
    total = 0.0
    for t in range(n * n):
        inside = abs(t % n - cx) <= z - 1 and abs(t // n - cy) <= z - 1
        total += belief[t] * (miss_in if inside else miss_out)
    if total <= 0.0:
        return False
    inverse = 1.0 / total
    for t in range(n * n):
        inside = abs(t % n - cx) <= z - 1 and abs(t // n - cy) <= z - 1
        belief[t] *= (miss_in if inside else miss_out) * inverse
    return True


@jit
def condition_pass_miss(belief: np.ndarray, cells: np.ndarray, count: int) -> bool:
    """belief <- belief given that passes over `cells[:count]` at level 1 find nothing (in
    place, normalised); False, and the belief unchanged, when that cannot happen."""
    kept = np.empty(count)
    for j in range(count):
        kept[j] = belief[cells[j]]
        belief[cells[j]] = 0.0
    rest = 0.0
    for t in range(belief.shape[0]):
        rest += belief[t]
    if rest <= 0.0:
        for j in range(count - 1, -1, -1):
            belief[cells[j]] = kept[j]
        return False
    inverse = 1.0 / rest
    for t in range(belief.shape[0]):
        belief[t] *= inverse
    return True


@jit
def greedy_tour(belief: np.ndarray, n: int, x: int, y: int, z: int, horizon: float,
                log_gamma: float, move_cost: float, out: np.ndarray, arrival: np.ndarray) -> int:
    """The cells (into `out`, at most its size) of a greedy level-1 tour from (x, y, z) that it
    reaches within `horizon` expected steps: each next cell the unvisited one of most mass
    discounted by travel, b(c) gamma^(move_cost d), d the moves from the previous cell (the
    descent first); ties to the lower cell; arrival[j] <- the expected steps to out[j].
    Returns how many."""
    m = n * n
    taken = np.zeros(m, dtype=np.bool_)
    cx, cy, descent = x, y, z - 1
    chosen = 0
    elapsed = 0.0
    while chosen < out.shape[0]:
        best = -1
        best_score = 0.0
        best_d = 0
        for c in range(m):
            w = belief[c]
            if w <= 0.0 or taken[c]:
                continue
            d = abs(c % n - cx) + abs(c // n - cy) + descent
            score = w * math.exp(log_gamma * move_cost * d)
            if score > best_score:
                best_score = score
                best = c
                best_d = d
        if best < 0:
            break
        elapsed += move_cost * best_d
        if elapsed > horizon:
            break
        taken[best] = True
        out[chosen] = best
        arrival[chosen] = elapsed
        chosen += 1
        cx, cy, descent = best % n, best // n, 0
    return chosen


@jit
def restrict_to_columns(belief: np.ndarray, n: int, x_lo: int, x_hi: int,
                        out: np.ndarray) -> float:
    """out <- belief on the columns x_lo..x_hi, zero elsewhere, normalised; returns the mass
    kept (0: out is all zero)."""
    total = 0.0
    for t in range(n * n):
        x = t % n
        out[t] = belief[t] if x_lo <= x <= x_hi else 0.0
        total += out[t]
    if total > 0.0:
        inverse = 1.0 / total
        for t in range(n * n):
            out[t] *= inverse
    return total


@jit
def reach(x: int, y: int, dx: int, dy: int, dz: int, straight: bool) -> float:
    """How far cell (x, y) at level 1 is from a drone at (dx, dy, dz): its steps
    |x - dx| + |y - dy| + dz - 1, or with `straight` the straight-line distance in x, y
    plus dz - 1."""
    if straight:
        return math.sqrt((x - dx) ** 2 + (y - dy) ** 2) + dz - 1
    return float(abs(x - dx) + abs(y - dy) + dz - 1)


@jit
def weigh_by_nearest(belief: np.ndarray, n: int, xs: np.ndarray, ys: np.ndarray,
                     zs: np.ndarray, offsets: np.ndarray, straight: bool, i: int,
                     weight: float, spared: np.ndarray, out: np.ndarray) -> float:
    """out <- belief with the cells another drone reaches before drone i at level 1
    (`reach`: steps |dx| + |dy| + z - 1, or with `straight` the straight-line distance plus
    z - 1; plus each drone's `offsets`; ties to the lower index) weighted by `weight`, but
    not the `spared` cells; normalised (`out` may be `belief`); returns the mass kept (0: out
    is all zero). Weight 0 restricts the belief to the cells drone i reaches first."""
    total = 0.0
    k = xs.shape[0]
    for t in range(n * n):
        x = t % n
        y = t // n
        mine = reach(x, y, xs[i], ys[i], zs[i], straight) + offsets[i]
        nearest = True
        for j in range(k):
            if j == i:
                continue
            theirs = reach(x, y, xs[j], ys[j], zs[j], straight) + offsets[j]
            if theirs < mine or (theirs == mine and j < i):
                nearest = False
                break
        out[t] = belief[t] if nearest or spared[t] else belief[t] * weight
        total += out[t]
    if total > 0.0:
        inverse = 1.0 / total
        for t in range(n * n):
            out[t] *= inverse
    return total


def restrict_to_nearest(belief: np.ndarray, n: int, xs: np.ndarray, ys: np.ndarray,
                        zs: np.ndarray, i: int, out: np.ndarray) -> float:
    """out <- belief on the cells drone i reaches first at level 1 (steps |dx| + |dy| + z - 1;
    ties to the lower index), zero elsewhere, normalised; returns the mass kept."""
    return weigh_by_nearest(belief, n, xs, ys, zs, np.zeros(xs.shape[0]), False, i, 0.0,
                            np.zeros(n * n, dtype=np.bool_), out)


@jit
def balance_offsets(belief: np.ndarray, n: int, xs: np.ndarray, ys: np.ndarray,
                    zs: np.ndarray, power: float, rounds: int, offsets: np.ndarray) -> None:
    """offsets <- steps added to each drone's distance to a cell (straight-line in x, y,
    plus z - 1) so that the cells each drone is nearest (ties to the lower index) hold
    about equal shares of the belief raised to `power` (0 < power <= 1).

    Straight-line, not steps: two drones side by side are one step nearer their own side
    everywhere, and no offset could turn the split between them; the straight-line
    difference varies with the bearing, so an offset turns the boundary through them.
    `rounds` corrections: each drone's offset moves by a step (from half the widest spread
    of the drones, shrinking by 0.85 a round) in the direction of its excess share, scaled
    by that excess, so a drone whose ground holds more than 1/k cedes its edge."""
    k = xs.shape[0]
    m = n * n
    offsets[:] = 0.0
    mass = belief.copy() if power == 1.0 else belief ** power
    total = 0.0
    for t in range(m):
        total += mass[t]
    if total <= 0.0 or k < 2:
        return
    spread = 1.0
    for a in range(k):
        for b in range(a + 1, k):
            d = math.sqrt((xs[a] - xs[b]) ** 2 + (ys[a] - ys[b]) ** 2) + abs(zs[a] - zs[b])
            spread = max(spread, d)
    step = spread / 2.0
    share = np.zeros(k)
    for _ in range(rounds):
        share[:] = 0.0
        for t in range(m):
            x = t % n
            y = t // n
            best = 0
            best_distance = np.inf
            for j in range(k):
                distance = reach(x, y, xs[j], ys[j], zs[j], True) + offsets[j]
                if distance < best_distance:
                    best_distance = distance
                    best = j
            share[best] += mass[t] / total
        for j in range(k):
            excess = (share[j] - 1.0 / k) * k
            offsets[j] += step * max(-1.0, min(1.0, excess))
        step *= 0.85


def drone_axes(cells: Sequence[Cell]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The drones' x, y and z as three integer arrays, for the kernels that take them."""
    return tuple(np.array([c[axis] for c in cells], dtype=np.int64)  # type: ignore[return-value]
                 for axis in range(3))


def strips(n: int, k: int) -> list[tuple[int, int]]:
    """The field's columns cut into k strips as even as can be: (x_lo, x_hi), west to east."""
    return [(i * n // k, (i + 1) * n // k - 1) for i in range(k)]


def strip_order(cells: Sequence[Cell]) -> list[int]:
    """strip_order[i]: the strip of drone i, drones taken west to east by x (ties: index)."""
    ranked = sorted(range(len(cells)), key=lambda i: (cells[i][0], i))
    order = [0] * len(cells)
    for strip, i in enumerate(ranked):
        order[i] = strip
    return order


def legal_action(n: int, levels: int, cells: Sequence[Cell], reserved: Sequence[Cell | None],
                 i: int, proposed: int, goal: Cell, rng: np.random.Generator) -> tuple[int, bool]:
    """Drone i's action under the rule: `proposed` if legal, else the legal move whose reserved
    cell is nearest `goal` (ties: `rng`), else a look. Returns (action, whether replaced)."""
    if conflict(cells, reserved, i, intended_cell(n, levels, cells[i], proposed)) is None:
        return proposed, False
    options = []
    for a in range(LOOK):
        wanted = intended_cell(n, levels, cells[i], a)
        if wanted == cells[i] or conflict(cells, reserved, i, wanted) is not None:
            continue
        distance = sum(abs(p - q) for p, q in zip(wanted, goal, strict=True))
        options.append((distance, a))
    if not options:
        return LOOK, True
    nearest = min(d for d, _ in options)
    ties = [a for d, a in options if d == nearest]
    return int(ties[int(rng.integers(len(ties)))] if len(ties) > 1 else ties[0]), True


class TeamSearch:
    """The sequential team planner of a field problem for `drones` drones (module docstring).

    `plan(belief, wheres, steps_left, time_ms, simulations)` returns the round's actions in
    drone order and its stats. It owns one `FieldSearch` per drone (each keeps the macro its
    drone is flying), the conditioned belief and its scratch (n*n floats each), and the
    seeded generator that breaks the ties of a replaced action; `reset()` starts an episode
    and re-seeds it.
    """

    def __init__(self, problem, drones: int, settings: TeamSearchSettings | None = None,  # noqa: ANN001
                 seed: int = 0) -> None:
        if problem.kind != KIND_FIELD:
            raise ValueError("variant: the team search plans the field variant only")
        self.problem = problem
        self.drones = check_drones(drones)
        self.settings = settings or TeamSearchSettings()
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed: {seed!r} is not a non-negative integer")
        self.seed = seed
        self.n = int(problem.ip[IP_N])
        self.levels = int(problem.ip[IP_LEVELS])
        self.accuracies = [1.0] + [detector_accuracy(float(problem.fp[FP_OBS_ACCURACY]), z)
                                   for z in range(1, self.levels + 1)]
        p = float(problem.fp[FP_P_MOVE])
        self.move_cost = 1.0 + 2.0 * (1.0 - p) / p
        gamma = self.settings.field.planning_discount or float(problem.discount)
        self.log_gamma = math.log(gamma)
        tempers = self.settings.drone_tempers
        if tempers and len(tempers) != self.drones:
            raise ValueError(f"drone_tempers: {len(tempers)} powers for {self.drones} drones")
        fields = [replace(self.settings.field, planning_temper=float(t)) for t in tempers] \
            or [self.settings.field] * self.drones
        self.searches = [FieldSearch(problem, settings) for settings in fields]
        m = self.n * self.n
        self._work = np.empty(m)
        self._sector = np.empty(m)
        self._yielded = np.empty(m)
        self._spared = np.zeros(m, dtype=np.bool_)
        self._offsets = np.zeros(self.drones)
        self._balanced = False
        self._tour = np.empty(max(self.settings.tour_horizon, 1), dtype=np.int64)  # a cell a step
        self._arrival = np.empty(self._tour.shape[0])
        self.reset()

    def reset(self) -> None:
        for search in self.searches:
            search.reset()
        self.rng = np.random.default_rng(self.seed)
        self._strips: list[int] | None = None
        # `arrival`: each drone's last intention, as misses with their expected arrival:
        # looks (x, y, z, steps) and level-1 cells (cell, steps).
        self._intents: list[tuple[list[tuple[int, int, int, float]], list[tuple[int, float]]]
                            | None] = [None] * self.drones
        # Each drone's latest looks, newest last: (x, y, z, the share of the team's belief in
        # the footprint when the look was chosen); a sighting's footprint escapes the yield.
        self._looks: list[list[tuple[int, int, int, float]]] = [[] for _ in range(self.drones)]
        # `alone_after_sighting`: each drone's first look of its latest run of looks from one
        # cell, with the share of the team's belief its footprint held when chosen.
        self._first_look: list[tuple[int, int, int, float] | None] = [None] * self.drones

    def _leave_misses(self, cell: Cell, action: int, macro: tuple[int, int, int] | None) -> None:
        """Condition the working belief on drone's expected misses (see `coordination`)."""
        n = self.n
        work = self._work
        x, y, z = cell
        if action == LOOK:
            condition_look_miss(work, n, x, y, z, self.accuracies[z])
        nx, ny, nz = intended_cell(n, self.levels, cell, action)
        if nz == 1:
            condition_pass_miss(work, np.array([ny * n + nx], dtype=np.int64), 1)
        if self.settings.coordination != "macro":
            return
        if macro is not None and macro[2] >= 2:
            if action != LOOK or macro != cell:
                condition_look_miss(work, n, macro[0], macro[1], macro[2],
                                    self.accuracies[macro[2]])
        elif self.settings.tour_horizon > 0:
            count = greedy_tour(work, n, nx, ny, nz, float(self.settings.tour_horizon),
                                self.log_gamma, self.move_cost, self._tour, self._arrival)
            condition_pass_miss(work, self._tour, count)

    def _travel(self, cell: Cell, to: Cell) -> float:
        return self.move_cost * (abs(cell[0] - to[0]) + abs(cell[1] - to[1]) + abs(cell[2] - to[2]))

    def _intent(self, view: np.ndarray, cell: Cell, action: int,
                macro: tuple[int, int, int] | None) -> tuple[list, list]:
        """A drone's intention as misses with arrival times (`arrival`; see `_leave_misses`)."""
        n = self.n
        looks: list[tuple[int, int, int, float]] = []
        cells: list[tuple[int, float]] = []
        if action == LOOK:
            looks.append((*cell, 1.0))
        nx, ny, nz = intended_cell(n, self.levels, cell, action)
        if nz == 1:
            cells.append((ny * n + nx, 1.0))
        if macro is not None and macro[2] >= 2:
            if action != LOOK or macro != cell:
                looks.append((*macro, self._travel(cell, macro) + 1.0))
        elif self.settings.tour_horizon > 0:
            count = greedy_tour(view, n, nx, ny, nz, float(self.settings.tour_horizon),
                                self.log_gamma, self.move_cost, self._tour, self._arrival)
            cells += [(int(self._tour[j]), 1.0 + float(self._arrival[j])) for j in range(count)]
        return looks, cells

    def _arrival_view(self, cells: Sequence[Cell], i: int) -> np.ndarray:
        """The belief for drone i given the misses of every other drone's intention that it
        reaches first (ties: the lower index)."""
        view = self._sector
        view[:] = self._work
        n = self.n
        for j, intent in enumerate(self._intents):
            if j == i or intent is None:
                continue
            looks, passes = intent
            for cx, cy, cz, t_j in looks:
                t_i = self._travel(cells[i], (cx, cy, cz)) + 1.0
                if t_j < t_i or (t_j == t_i and j < i):
                    condition_look_miss(view, n, cx, cy, cz, self.accuracies[cz])
            first = [c for c, t_j in passes
                     if (t_i := self._travel(cells[i], (c % n, c // n, 1))) > t_j
                     or (t_i == t_j and j < i)]
            if first:
                condition_pass_miss(view, np.array(first, dtype=np.int64), len(first))
        return view

    def _check(self, belief: np.ndarray, wheres: Sequence[int | None]) -> list[Cell]:
        """The drones' cells from `wheres` (None: a drone that has landed, in `plan_drone`),
        after checking them and the belief; the belief into the working copy as given (the
        kernels that condition it and the single-drone planner normalise it): normalised
        here as well, its weights would move by an ulp and reorder the cells of equal weight,
        which the planner reads, so that a drone the others leave as it is would not plan
        as field-search does on the same belief."""
        n, k = self.n, self.drones
        m = n * n
        if belief.shape != (m,) or not np.isfinite(belief).all() or belief.min() < 0.0:
            raise ValueError(f"belief: expected {m} finite non-negative weights")
        total = float(belief.sum())
        if not total > 0.0:
            raise ValueError("belief: all zero, nothing to plan from")
        if len(wheres) != k:
            raise ValueError(f"wheres: expected {k} drone cells")
        present = [int(w) for w in wheres if w is not None]
        if len(set(present)) != len(present) \
                or any(not 0 <= w < m * self.levels for w in present):
            raise ValueError("wheres: drone cells must be in the field and pairwise distinct")
        if len(present) < k and self.settings.coordination in ("sector", "voronoi"):
            raise ValueError(f"wheres: coordination {self.settings.coordination!r} needs "
                             "every drone's cell")
        cells = [None if w is None else cell_of(n, int(w)) for w in wheres]
        self._work[:] = belief
        self._balanced = False  # the offsets of `balance`, for this belief and these cells
        if self.settings.coordination == "sector" and self._strips is None:
            self._strips = strip_order(cells)
        return cells  # type: ignore[return-value]

    def _plan_drone(self, i: int, cells: Sequence[Cell], reserved: Sequence[Cell | None],
                    steps_left: int, share: float | None, simulations: int | None
                    ) -> tuple[int, dict, bool]:
        """Drone i's action on the working belief, legal against `cells` and the others'
        `reserved`; its intention recorded as `coordination` says. Returns (action, the
        single-drone planner's stats, whether the rule replaced its proposal)."""
        n, k = self.n, self.drones
        coordination = self.settings.coordination
        view = self._work
        if coordination in ARRIVAL_FAMILY and not (self.settings.lead and i == 0) \
                and not (self.settings.alone_after_sighting and self._sighting(i)):
            view = self._arrival_view(cells, i)
            # Landed drones (None) reach nothing. A drone alone in the air is left as it is:
            # even a renormalisation by 1 moves weights by an ulp and reorders tied cells.
            present = [c for c in cells if c is not None]
            if self.settings.yield_weight < 1.0 and len(present) > 1:
                # At weight 0 nothing may be left to drone i: then its view stays unweighted.
                spared = self._spared_cells(i)
                axes = drone_axes(present)
                offsets = self._offsets[:len(present)]
                if not self._balanced:
                    # Once a decision: the team's belief and cells are the same for every drone.
                    offsets[:] = 0.0
                    if self.settings.balance > 0.0:
                        balance_offsets(self._work, n, *axes, float(self.settings.balance),
                                        BALANCE_ROUNDS, offsets)
                    self._balanced = True
                if weigh_by_nearest(view, n, *axes, offsets, self.settings.balance > 0.0,
                                    present.index(cells[i]),
                                    float(self.settings.yield_weight), spared,
                                    self._yielded) > 0.0:
                    view = self._yielded
        if coordination == "voronoi":
            if restrict_to_nearest(self._work, n, *drone_axes(cells), i, self._sector) > 0.0:
                view = self._sector
        if coordination == "sector":
            x_lo, x_hi = strips(n, k)[self._strips[i]]  # type: ignore[index]
            if restrict_to_columns(self._work, n, x_lo, x_hi, self._sector) > 0.0:
                view = self._sector
        search = self.searches[i]
        flying = search.macro
        proposed, stats = search.plan(view, where_of(n, cells[i]), steps_left, simulations, share)
        if coordination == "arrival-commit" and flying is not None and flying[2] >= 2 \
                and search.macro != flying and cells[i] != flying:
            # Another drone's new intention or a look's outcome tilts the plan a little: keep
            # the look the drone is flying to unless the best is clearly better, so that it
            # gets there rather than turning every round.
            kept = search.look_value(flying)
            best = float(stats["value"])
            if kept is not None and best > 0.0 and kept >= (1.0 - self.settings.commit_margin) * best:
                search.macro = flying
                proposed = step_toward(*cells[i], *flying)
                stats = {**stats, "value": kept, "macro": f"look ({flying[0]}, {flying[1]}) at "
                         f"z={flying[2]} (kept)"}
        macro = search.macro
        goal = macro if macro is not None else intended_cell(n, self.levels, cells[i], proposed)
        action, replaced = legal_action(n, self.levels, cells, reserved, i, proposed, goal,
                                        self.rng)
        if coordination in ("macro", "next") and i + 1 < k:
            self._leave_misses(cells[i], action, macro)
        if coordination in ARRIVAL_FAMILY:
            self._intents[i] = self._intent(view, cells[i], action, macro)
            if action == LOOK and self.settings.spare_looks > 0:
                look = (*cells[i], self._footprint_share(*cells[i]))
                self._looks[i] = (self._looks[i] + [look])[-self.settings.spare_looks:]
            if action == LOOK and self.settings.alone_after_sighting \
                    and (self._first_look[i] is None or self._first_look[i][:3] != cells[i]):
                self._first_look[i] = (*cells[i], self._footprint_share(*cells[i]))
        return action, stats, replaced

    @staticmethod
    def _footprint(x: int, y: int, z: int) -> tuple[slice, slice]:
        """The footprint of a look from (x, y, z) as slices of the [y, x] grid."""
        return slice(max(y - z + 1, 0), y + z), slice(max(x - z + 1, 0), x + z)

    def _footprint_share(self, x: int, y: int, z: int) -> float:
        """The share of the team's belief (as given this decision) in a look's footprint."""
        grid = self._work.reshape(self.n, self.n)
        return float(grid[self._footprint(x, y, z)].sum() / self._work.sum())

    def _spared_cells(self, i: int) -> np.ndarray:
        """The footprints of drone i's sightings, as a mask (`spare_looks`): of its latest
        looks, those whose footprint holds more of the belief now than when it chose them
        (the look saw something). A miss lowers that share, so a miss is not spared."""
        spared = self._spared
        spared[:] = False
        grid = spared.reshape(self.n, self.n)
        for x, y, z, share in self._looks[i]:
            if self._footprint_share(x, y, z) > share:
                grid[self._footprint(x, y, z)] = True
        return spared

    def _sighting(self, i: int) -> bool:
        """Whether drone i's looks from its latest look's cell saw something on balance: the
        footprint holds more of the team's belief now than when the drone chose the first of
        them (`alone_after_sighting`)."""
        if self._first_look[i] is None:
            return False
        x, y, z, share = self._first_look[i]
        return self._footprint_share(x, y, z) > share

    def _age_intents(self, rounds: float) -> None:
        """`rounds` of time pass: every intention's expected arrivals come that much sooner."""
        self._intents = [None if intent is None else
                         ([(x, y, z, t - rounds) for x, y, z, t in intent[0]],
                          [(c, t - rounds) for c, t in intent[1]]) for intent in self._intents]

    def plan(self, belief: np.ndarray, wheres: Sequence[int], steps_left: int,
             time_ms: float | None = 100.0,
             simulations: int | None = None) -> tuple[list[int], dict]:
        """The round's actions, drone by drone, from the team's belief (n*n) and the drones'
        cells (encoded as the model's `where`)."""
        began = time.perf_counter_ns()
        k = self.drones
        cells = self._check(belief, wheres)
        reserved: list[Cell | None] = [None] * k
        actions: list[int] = [LOOK] * k
        macros: list[str] = [""] * k
        flying = [search.macro for search in self.searches]
        leaves = 0
        refused = [False] * k
        cut = 0
        slowest = 0.0  # ms: the longest one drone has taken to plan in this decision
        order = list(range(k))
        if self.settings.coordination == "arrival-sweep":
            order += list(range(k)) * self.settings.sweeps
        replans = 0
        for turn, i in enumerate(order):
            share = None
            spent = (time.perf_counter_ns() - began) / 1e6
            if time_ms is not None:
                share = max(time_ms - spent, 0.0) / max(k - turn, 1)
            if turn >= k:
                # A re-plan only when what is left of the budget holds another plan as long
                # as the slowest so far, so that the round still ends within time_ms.
                if time_ms is not None and time_ms - spent < slowest:
                    break
                self.searches[i].macro = flying[i]
                reserved[i] = None
                replans += 1
            planning = time.perf_counter_ns()
            action, stats, replaced = self._plan_drone(i, cells, reserved, steps_left, share,
                                                       simulations)
            slowest = max(slowest, (time.perf_counter_ns() - planning) / 1e6)
            leaves += int(stats["simulations"])
            # A drone's share of the round ran out before it valued all its candidates.
            cut += int(stats["valued"] < stats["candidates"])
            refused[i] = replaced
            reserved[i] = intended_cell(self.n, self.levels, cells[i], action)
            actions[i] = action
            macros[i] = str(stats.get("macro"))
        if self.settings.coordination in ARRIVAL_FAMILY:
            # A round passes before the later drones' intentions are read again.
            self._age_intents(1.0)
        elapsed_ms = (time.perf_counter_ns() - began) / 1e6
        return actions, {"simulations": leaves, "elapsed_ms": elapsed_ms,
                         "refused": sum(refused), "macros": macros, "replans": replans,
                         "cut": cut}

    def forget(self, i: int) -> None:
        """Drone i has landed: its intention no longer counts for the others."""
        self._intents[i] = None
        self._looks[i] = []
        self._first_look[i] = None

    def plan_drone(self, belief: np.ndarray, wheres: Sequence[int | None],
                   reserved: Sequence[Cell | None], i: int, steps_left: int,
                   time_ms: float | None = 100.0, simulations: int | None = None
                   ) -> tuple[int, dict]:
        """Drone i's action alone, when drones decide at their own pace (the service): on
        the team's belief, legal against every drone's cell (`wheres`) and the others'
        standing reservations (`reserved[i]` is ignored); a landed drone's `wheres` entry is
        None. The whole budget is drone i's; the others' intentions age by 1/k of a round,
        one drone's step of time."""
        began = time.perf_counter_ns()
        others = others_reservations(self.drones, i, wheres, reserved)
        cells = self._check(belief, wheres)
        action, stats, replaced = self._plan_drone(i, cells, others, steps_left, time_ms,
                                                   simulations)
        if self.settings.coordination in ARRIVAL_FAMILY:
            self._age_intents(1.0 / self.drones)
        stats = {**stats, "replaced": bool(replaced),
                 "elapsed_ms": (time.perf_counter_ns() - began) / 1e6}
        return action, stats
