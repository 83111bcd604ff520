"""A receding-horizon planner over macro-actions for the field variant (the search that flies).

Each decision values, from the exact belief over the target's cell, a small set of
macro-actions and takes the first step of the best:

- `tour`: descend where the drone is, then visit at level 1 the `tour_cells` likeliest
  cells in the greedy order of mass discounted by travel. Its value is the leaf value
  below; its first step is down, or toward the tour's first cell.
- `look(c, z)`: fly to cell c at level z (z >= 2; climb first, then across, then down)
  and look. Candidates: for every level, the centres whose footprint's detection tells
  the most about the target (mutual information of the detection with "in view",
  discounted by travel), one per neighbourhood (centres closer than the footprint's
  half-width to a better one at the same level are skipped), plus a look straight
  above or below the drone at every level and the macro the drone is flying.

A look is valued by expectimax over its outcomes: with `repeats` (the default, 3), up to
that many looks from the same cell, after each the better of the tour and one more look
(after k looks of which s saw the target, the posterior is one look's with the factors
a^s (1 - a)^(k - s) and (1 - a)^s a^(k - s), so a node costs one leaf); with `repeats` 1
the expected leaf value of its two posteriors (`depth` 1), or to depth two, after the
first look's outcome the better of the tour and the best second look (itself valued by
its outcomes' tours). The posterior after at most two looks is never written out: a cell's
weight is its root weight times one factor per look (the detector's accuracy or its
complement, inside or outside the footprint), the normaliser comes from a summed-area
table of the root belief in O(1) (rectangles and their intersection), and the
likeliest cells of a posterior are among the cells of the two footprints and the
first root-likeliest cells outside them (those share one factor, so their order is
the root's; each footprint's cells are ranked once per decision, so a class stops at
its first cell that does not place). One leaf costs at most O(footprint + tour_cells^2
+ sweep_cells), whatever the field's size.

The leaf value of a belief b from a drone cell (x, y, z) at elapsed time t0 is
r_found times the discounted probability of finding the target: first on a tour,
descending and then visiting the `tour_cells` likeliest cells greedily (mass discounted
by travel), each at t = t0 + move_cost (z - 1 + distance walked); then on a sweep
of `sweep_cells` more cells, one per move, in the order of posterior weight (the
cells of a footprint class taken as uniform over the class, the others in the root's
order, which is theirs); the rest found, pessimistically, a field's width after that.
Anything found later than the steps left of the flight budget is worth nothing, so a
plan that cannot be flown in time is not chosen. `move_cost` is the expected steps
per intended move under the model's move noise, 1 + 2 (1 - p_move) / p_move.

Target motion (p_target_move > 0): the root belief is the filter's, predicted every
step (`planner.belief`). Inside the plan, a cell's weight at the time t it is
visited is that of the posterior moved once with probability 1 - (1 - p)^t, the
probability that the target has moved at least once by then (to one of its
in-field 4-neighbours, as the model moves it): the mass a look located drains
away from where it was seen, so the plan prefers acting on fresh information.

Budgets: `simulations` caps the leaves valued (deterministic: the same decision every
time; it lowers `repeats` until the candidates' repeated looks, repeats (repeats + 3) / 2
leaves each, fit), except that every candidate is always valued to one look (two leaves);
`time_ms` is a ceiling: the candidates are valued in batches of `VALUING_BATCH` (the
macro being flown and the looks from the drone's own cell first, then by score), and a
batch, or a second-level expansion (in the order of the candidates' one-level values),
that would likely end past it is not started; the first batch always runs. A decision on
a free core ends well inside 100 ms and values every candidate, so the deadline changes
nothing there; a loaded machine, or a team round's small share per drone, gets a decision
on time from fewer candidates (`stats["valued"]`). Without either budget, every candidate
is valued and expanded.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from planner._numba import jit
from planner.models import (
    FP_OBS_ACCURACY,
    FP_P_MOVE,
    FP_P_TARGET_MOVE,
    FP_R_FOUND,
    IP_LEVELS,
    IP_N,
    KIND_FIELD,
    LOOK_ACTION,
    detector_accuracy,
)

NORTH, SOUTH, EAST, WEST, UP, DOWN = range(6)
MAX_LOOKS = 2  # looks a posterior carries: the depth of the expectimax
MAX_SWEEP_TILES = 64
TEMPER_OF = ("belief", "prior", "evidence")  # FieldSearchSettings.temper_of
VALUING_BATCH = 8  # candidates valued between two checks of a decision's deadline
FALSE_ALARM_STEPS = 3.0  # a look sweep's cost of a false alarm: looks and moves to clear it
# The coverage tail's cost of a false alarm: the steps flown inside a false alarm's clearing
# at 41x41 (the field-search diagnosis study in docs/studies/).
COVERAGE_FALSE_ALARM_STEPS = 18.0

# Part of every stored result's key (research.field_bench): raised whenever a change alters
# the decisions on given settings, so that episodes flown by older code are never counted
# as this code's.
FIELD_SEARCH_VERSION = 3


@dataclass(frozen=True)
class FieldSearchSettings:
    """Knobs of the macro-action search.

    candidates: look candidates chosen by information per travel (the drone's own
        column and the macro being flown are added to these).
    tour_cells: cells the leaf's level-1 tour visits. 32 rather than 16: 6.7-14.6 fewer mean
        steps on each of three field-bench scenarios over 80 paired searches (no single
        difference resolved): the field-search tuning study in docs/studies/.
    sweep_cells: cells the leaf's sweep after the tour finds, one per move.
    depth: 1 (one look, then the tour) or 2 (a second look after each outcome). Depth 1
        with 96 candidates flew as well as depth 2 with 32 (no difference resolved over 12
        searches in each of five scenarios; lower means in four) at a twentieth of the CPU
        (2-10 ms a decision against 50-90): docs/field-planner.md.
    planning_discount: gamma of the plan's values; None: the model's discount.
    motion: whether the plan models the target's walk (the root belief always does,
        as the filter is the model's); False is the motion-blind planner.
    repeats: at depth 1, looks a macro may take from its cell, choosing after each between
        the tour and one more (`repeated_look_values`; 1 is the one-look expectimax; depth 2
        expands one look at a time). 3 rather than
        1: 12.7 and 9.1 fewer mean steps at 41x41 (static, walking), 26.7 at 81x81, level
        at 21x21, over 20-40 paired searches each (none resolved alone), at 3x the CPU
        (10-30 ms a decision): the field-search repeated-looks study in docs/studies/.
    sweep_levels: how many levels (the top ones from 3 up, at most MAX_SWEEP_TILES stops)
        a node may also be valued by a look sweep at (`look_sweep_value`); 0, none, the
        default: the sweep's fixed cost of finding a seen target misleads the plan (the
        same study).
    sweep_halving_steps: that cost's steps per halving of the footprint's cells.
    zoom_levels: after a look at z >= 3 that saw the target, the repeated looks may also
        value one look from a lower level z' (z - zoom_levels <= z' < z, z' >= 2) at the
        footprint's centre or one of its four corners (`zoom_looks`): the zoom-in that
        the plan flies after a sighting from high up, which the level-1 tour alone does not
        credit to a wide look. 0, none, the default: 1 was 29.9 and 8.3 mean steps worse at
        41x41 (static, walking) over 20 paired searches, more false alarms and a slower
        localisation (the field-search diagnosis study in docs/studies/).
    coverage_level: after the leaf's level-1 tour, the better of the level-1 sweep (and its
        tail a field's width later) and a coverage by looks at this level over the mass the
        tour leaves, tile by tile at their real cost (the crossing, the look, a false alarm's
        clearing, a fixed localisation of `sweep_localise_steps` with sweep_halving_steps):
        a term for the area a wide look clears, which the level-1 sweep values at almost
        nothing at the model's discount. Clipped to the problem's levels; 0, none, the
        default (the field-search diagnosis study in docs/studies/).
    budget_reward: value a find at t steps from now by the share of the flight budget left,
        (steps_left - t) / steps_left, rather than gamma^t (`_worth`): the plan then
        minimises the expected steps capped at the budget, the benchmark's measure, with no
        discount (the tour's order and the candidates' scores still use it). False, the
        default (the same study).
    lowest_look_level: the lowest level a look candidate may have (clipped to the problem's
        levels): wider looks only, so that a crossing clears more of the field. 2, every
        level, the default: 5 was 29.5 mean steps worse at 41x41 with the static target and
        level with the walking one, over 20 paired searches (the field-search measurements
        study in docs/studies/).
    planning_temper: the plan sees the belief raised to this power (renormalised); the
        filter's own belief is unchanged. 0.5 rather than 1 (the model's belief): over the
        benchmark's 100 searches a scenario, paired, 22.7 fewer mean steps at 21x21-uniform,
        6.4 at 21x21-dementia-edge, 20.4 at 41x41-static and 21.2 at 41x41-walking (resolved
        at 21x21-uniform and both 41x41) and more found in all four, level at 81x81 (+2.6),
        and 7.4 fewer at 41x41-static on other seeds (unresolved). The flattened belief
        makes the prior's low ground, where the targets of the searches not found in the
        budget lie, count for more than the discount gives it, and makes one look's
        evidence count for less, so that the plan verifies before it commits: an
        objective nearer the benchmark's (steps capped at the budget) than the model's
        discounted one (the field-search measurements study in docs/studies/). 0.3 and 0.7
        were worse at 41x41, by 12-52 mean steps (the field-search temper study).
    temper_of: what the temper flattens, with k = planning_temper. "belief" (the default):
        the whole belief, b^k. "prior": the prior only, b * prior^(k - 1), which for a
        static target is prior^k times the looks' likelihood (one look's odds are the
        model's). "evidence": the evidence only, b^k * prior^(1 - k), prior times the
        likelihood^k. For a walking target the belief is not prior times likelihood, and
        both are the same reweighting by a fixed map of the prior. They tell the temper's
        two effects apart: each alone was 8-29 mean steps worse than both at 41x41 (the
        field-search temper study).
    temper_horizon: 0 (off): the power is planning_temper all flight long. H > 0 (with
        temper_of "belief" only): the power rises from planning_temper to 1 over the last H
        steps of the flight budget, k = 1 - (1 - planning_temper) * min(1, steps_left / H).
        The temper stands in for a horizon longer than the discount's, which matters while
        much of the budget is left; near its end the budget's own horizon is short, and a
        flattened plan keeps looking where the evidence has already said enough (the
        temper study's k = 0.3 found a third of its walking targets in the last 25 steps).
        Measured in the tempers-and-sightings study in docs/studies/: level at H = 150, 13.3
        mean steps worse at 41x41-static at H = 300; the temper helps all flight long.
    """

    candidates: int = 96
    tour_cells: int = 32
    sweep_cells: int = 256
    depth: int = 1
    planning_discount: float | None = None
    motion: bool = True
    repeats: int = 3
    sweep_levels: int = 0
    sweep_halving_steps: float = 2.0
    zoom_levels: int = 0
    coverage_level: int = 0
    budget_reward: bool = False
    lowest_look_level: int = 2
    planning_temper: float = 0.5
    temper_of: str = "belief"
    temper_horizon: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.candidates, bool) or not isinstance(self.candidates, int) \
                or not 1 <= self.candidates <= 1024:
            raise ValueError(f"candidates: {self.candidates!r} is outside [1, 1024]")
        if isinstance(self.tour_cells, bool) or not isinstance(self.tour_cells, int) \
                or not 1 <= self.tour_cells <= 256:
            raise ValueError(f"tour_cells: {self.tour_cells!r} is outside [1, 256]")
        if isinstance(self.sweep_cells, bool) or not isinstance(self.sweep_cells, int) \
                or not 0 <= self.sweep_cells <= 100_000:
            raise ValueError(f"sweep_cells: {self.sweep_cells!r} is outside [0, 100000]")
        if self.depth not in (1, 2):
            raise ValueError(f"depth: {self.depth!r} is not 1 or 2")
        if self.planning_discount is not None and not 0.0 < self.planning_discount < 1.0:
            raise ValueError(f"planning_discount: {self.planning_discount!r} is outside (0, 1)")
        if isinstance(self.repeats, bool) or not isinstance(self.repeats, int) \
                or not 1 <= self.repeats <= 8:
            raise ValueError(f"repeats: {self.repeats!r} is outside [1, 8]")
        if isinstance(self.sweep_levels, bool) or not isinstance(self.sweep_levels, int) \
                or not 0 <= self.sweep_levels <= 8:
            raise ValueError(f"sweep_levels: {self.sweep_levels!r} is outside [0, 8]")
        if not isinstance(self.sweep_halving_steps, int | float) \
                or not 0.0 <= self.sweep_halving_steps <= 100.0:
            raise ValueError(f"sweep_halving_steps: {self.sweep_halving_steps!r} is outside [0, 100]")
        if isinstance(self.zoom_levels, bool) or not isinstance(self.zoom_levels, int) \
                or not 0 <= self.zoom_levels <= 4:
            raise ValueError(f"zoom_levels: {self.zoom_levels!r} is outside [0, 4]")
        if isinstance(self.coverage_level, bool) or not isinstance(self.coverage_level, int) \
                or not (self.coverage_level == 0 or 2 <= self.coverage_level <= 16):
            raise ValueError(f"coverage_level: {self.coverage_level!r} is not 0 or in [2, 16]")
        if self.sweep_levels > 0 and self.depth != 1:
            raise ValueError("sweep_levels: look sweeps need depth 1")
        if isinstance(self.lowest_look_level, bool) or not isinstance(self.lowest_look_level, int) \
                or not 2 <= self.lowest_look_level <= 16:
            raise ValueError(f"lowest_look_level: {self.lowest_look_level!r} is outside [2, 16]")
        if isinstance(self.planning_temper, bool) or not isinstance(self.planning_temper, int | float) \
                or not 0.0 < self.planning_temper <= 1.0:
            raise ValueError(f"planning_temper: {self.planning_temper!r} is outside (0, 1]")
        if not isinstance(self.budget_reward, bool):
            raise ValueError("budget_reward: expected true or false")
        if self.temper_of not in TEMPER_OF:
            raise ValueError(f"temper_of: {self.temper_of!r} is not one of {list(TEMPER_OF)}")
        if isinstance(self.temper_horizon, bool) or not isinstance(self.temper_horizon, int) \
                or not 0 <= self.temper_horizon <= 100_000:
            raise ValueError(f"temper_horizon: {self.temper_horizon!r} is outside [0, 100000]")
        if self.temper_horizon > 0 and self.temper_of != "belief":
            raise ValueError("temper_horizon: a temper that changes with the steps left needs "
                             "temper_of 'belief'")
        if self.budget_reward and self.sweep_levels > 0:
            raise ValueError("budget_reward: the look sweeps value finds by the discount only")
        if not isinstance(self.motion, bool):
            raise ValueError("motion: expected true or false")


# --- root tables -----------------------------------------------------------------------------

@jit
def summed_area(belief: np.ndarray, n: int, sat: np.ndarray) -> None:
    """sat[(y + 1) * (n + 1) + x + 1] = mass of cells x' <= x, y' <= y (zero first row/column)."""
    w = n + 1
    for i in range(w):
        sat[i] = 0.0
    for y in range(n):
        sat[(y + 1) * w] = 0.0
        row = 0.0
        for x in range(n):
            row += belief[y * n + x]
            sat[(y + 1) * w + x + 1] = sat[y * w + x + 1] + row


@jit
def rect_mass(sat: np.ndarray, n: int, x_lo: int, x_hi: int, y_lo: int, y_hi: int) -> float:
    """Mass of the cells x_lo..x_hi, y_lo..y_hi (inclusive; empty if lo > hi), from `summed_area`."""
    if x_lo > x_hi or y_lo > y_hi:
        return 0.0
    w = n + 1
    value = (sat[(y_hi + 1) * w + x_hi + 1] - sat[y_lo * w + x_hi + 1]
             - sat[(y_hi + 1) * w + x_lo] + sat[y_lo * w + x_lo])
    return min(max(value, 0.0), 1.0)


@jit
def footprint(n: int, cx: int, cy: int, z: int) -> tuple[int, int, int, int]:
    """The cells a look from (cx, cy, z) sees, clipped to the field: (x_lo, x_hi, y_lo, y_hi)."""
    return max(cx - z + 1, 0), min(cx + z - 1, n - 1), max(cy - z + 1, 0), min(cy + z - 1, n - 1)


@jit
def _entropy(p: float) -> float:
    if p <= 0.0 or p >= 1.0:
        return 0.0
    return -(p * math.log(p) + (1.0 - p) * math.log(1.0 - p))


@jit
def look_information(mass: float, accuracy: float) -> float:
    """Mutual information (nats) between a look's detection and whether the target is in view,
    for a footprint holding `mass` of the belief."""
    seen = accuracy * mass + (1.0 - accuracy) * (1.0 - mass)
    return max(_entropy(seen) - _entropy(accuracy), 0.0)


@jit
def choose_candidates(sat: np.ndarray, n: int, levels: int, x0: int, y0: int, z0: int,
                      obs_accuracy: float, log_gamma: float, move_cost: float, count: int,
                      out: np.ndarray, lowest: int = 2) -> int:
    """Up to `count` look candidates (cx, cy, z) into `out`, best information per travel first,
    one per neighbourhood per level; then the drone's own column at every level. Returns
    how many (at most count + levels - 1)."""
    m = n * n
    scores = np.empty(m * levels)
    for z in range(1, levels + 1):
        accuracy = detector_accuracy(obs_accuracy, z)
        for c in range(m):
            k = (z - 1) * m + c
            if z < lowest:
                scores[k] = -1.0
                continue
            cx = c % n
            cy = c // n
            x_lo, x_hi, y_lo, y_hi = footprint(n, cx, cy, z)
            info = look_information(rect_mass(sat, n, x_lo, x_hi, y_lo, y_hi), accuracy)
            if info <= 1e-12:
                scores[k] = -1.0
                continue
            travel = abs(cx - x0) + abs(cy - y0) + abs(z - z0)
            scores[k] = info * math.exp(log_gamma * (move_cost * travel + 1.0))
    ranked = np.argsort(-scores)
    chosen = 0
    for r in range(ranked.shape[0]):
        if chosen >= count:
            break
        k = ranked[r]
        if scores[k] <= 0.0:
            break
        z = k // m + 1
        cx = (k % m) % n
        cy = (k % m) // n
        near = False
        for j in range(chosen):
            if out[j, 2] == z and max(abs(out[j, 0] - cx), abs(out[j, 1] - cy)) < z - 1:
                near = True
                break
        if near:
            continue
        out[chosen, 0] = cx
        out[chosen, 1] = cy
        out[chosen, 2] = z
        chosen += 1
    for z in range(max(2, lowest), levels + 1):
        present = False
        for j in range(chosen):
            if out[j, 0] == x0 and out[j, 1] == y0 and out[j, 2] == z:
                present = True
        if not present:
            out[chosen, 0] = x0
            out[chosen, 1] = y0
            out[chosen, 2] = z
            chosen += 1
    return chosen


@jit
def footprint_lists(belief: np.ndarray, n: int, candidates: np.ndarray, count: int,
                    lists: np.ndarray, lengths: np.ndarray) -> None:
    """lists[u, :lengths[u]] <- the cells with belief in candidate u's footprint, likeliest first."""
    width = lists.shape[1]
    cells = np.empty(width, dtype=np.int64)
    weights = np.empty(width)
    for u in range(count):
        x_lo, x_hi, y_lo, y_hi = footprint(n, candidates[u, 0], candidates[u, 1], candidates[u, 2])
        k = 0
        for y in range(y_lo, y_hi + 1):
            for x in range(x_lo, x_hi + 1):
                c = y * n + x
                if belief[c] > 0.0:
                    cells[k] = c
                    weights[k] = -belief[c]
                    k += 1
        ranked = np.argsort(weights[:k], kind="mergesort")
        for i in range(k):
            lists[u, i] = cells[ranked[i]]
        lengths[u] = k


# --- the posterior after up to two looks -----------------------------------------------------

@jit
def _in_rect(rects: np.ndarray, j: int, x: int, y: int) -> bool:
    return rects[j, 0] <= x <= rects[j, 1] and rects[j, 2] <= y <= rects[j, 3]


@jit
def posterior_weight(belief: np.ndarray, n: int, c: int, looks: int, rects: np.ndarray,
                     f_in: np.ndarray, f_out: np.ndarray) -> float:
    """Unnormalised posterior weight of cell c: its root weight times each look's factor."""
    w = belief[c]
    if w == 0.0:
        return 0.0
    x = c % n
    y = c // n
    for j in range(looks):
        w *= f_in[j] if _in_rect(rects, j, x, y) else f_out[j]
    return w


@jit
def moved_weight(belief: np.ndarray, n: int, c: int, looks: int, rects: np.ndarray,
                 f_in: np.ndarray, f_out: np.ndarray, p: float) -> float:
    """Weight of cell c after the target moved once with probability p (to a uniform in-field
    4-neighbour), from the posterior of `posterior_weight`."""
    w = (1.0 - p) * posterior_weight(belief, n, c, looks, rects, f_in, f_out)
    if p <= 0.0:
        return w
    x = c % n
    y = c // n
    for k in range(4):
        nx = x + (1 if k == 0 else -1 if k == 1 else 0)
        ny = y + (1 if k == 2 else -1 if k == 3 else 0)
        if nx < 0 or nx >= n or ny < 0 or ny >= n:
            continue
        degree = (nx > 0) + (nx < n - 1) + (ny > 0) + (ny < n - 1)
        w += p * posterior_weight(belief, n, ny * n + nx, looks, rects, f_in, f_out) / degree
    return w


@jit
def _offer(sel_c: np.ndarray, sel_w: np.ndarray, k: int, cap: int, c: int, w: float) -> tuple[int, bool]:
    """Keep the `cap` heaviest offers in sel (unsorted); returns (count, whether w was kept)."""
    if w <= 0.0:
        return k, False
    if k < cap:
        sel_c[k] = c
        sel_w[k] = w
        return k + 1, True
    low = 0
    for j in range(1, k):
        if sel_w[j] < sel_w[low]:
            low = j
    if w <= sel_w[low]:
        return k, False
    sel_c[low] = c
    sel_w[low] = w
    return k, True


@jit
def _class_of(rects: np.ndarray, looks: int, x: int, y: int) -> int:
    """Which footprints hold (x, y), as bits (bit j: look j's)."""
    bits = 0
    for j in range(looks):
        if _in_rect(rects, j, x, y):
            bits |= 1 << j
    return bits


@jit
def _class_blocks(sat: np.ndarray, n: int, looks: int, rects: np.ndarray, f_in: np.ndarray,
                  f_out: np.ndarray, inverse_z: float, mass: np.ndarray,
                  cells: np.ndarray) -> None:
    """Normalised posterior mass and cell count of each footprint class (bits 1..3; class 0,
    outside every footprint, is swept cell by cell instead)."""
    for k in range(4):
        mass[k] = 0.0
        cells[k] = 0
    if looks == 0:
        return
    a_mass = rect_mass(sat, n, rects[0, 0], rects[0, 1], rects[0, 2], rects[0, 3])
    a_cells = (rects[0, 1] - rects[0, 0] + 1) * (rects[0, 3] - rects[0, 2] + 1)
    if looks == 1:
        mass[1] = a_mass * f_in[0] * inverse_z
        cells[1] = a_cells
        return
    b_mass = rect_mass(sat, n, rects[1, 0], rects[1, 1], rects[1, 2], rects[1, 3])
    b_cells = (rects[1, 1] - rects[1, 0] + 1) * (rects[1, 3] - rects[1, 2] + 1)
    x_lo, x_hi = max(rects[0, 0], rects[1, 0]), min(rects[0, 1], rects[1, 1])
    y_lo, y_hi = max(rects[0, 2], rects[1, 2]), min(rects[0, 3], rects[1, 3])
    both_mass = rect_mass(sat, n, x_lo, x_hi, y_lo, y_hi)
    both_cells = max(x_hi - x_lo + 1, 0) * max(y_hi - y_lo + 1, 0)
    mass[1] = max(a_mass - both_mass, 0.0) * f_in[0] * f_out[1] * inverse_z
    cells[1] = a_cells - both_cells
    mass[2] = max(b_mass - both_mass, 0.0) * f_out[0] * f_in[1] * inverse_z
    cells[2] = b_cells - both_cells
    mass[3] = both_mass * f_in[0] * f_in[1] * inverse_z
    cells[3] = both_cells


@jit
def _worth(t: float, log_gamma: float, remaining: float, budget_reward: bool) -> float:
    """What finding the target t steps from now is worth (times r_found): gamma^t, or with
    budget_reward the share of the flight budget left, (remaining - t) / remaining, whose
    expectation is one minus the expected steps (capped at the budget) over the budget: the
    benchmark's measure, undiscounted. Nothing past the budget."""
    if t > remaining:
        return 0.0
    if budget_reward:
        return (remaining - t) / remaining
    return math.exp(log_gamma * t)


@jit
def leaf_value(belief: np.ndarray, order: np.ndarray, sat: np.ndarray, n: int, looks: int,
               rects: np.ndarray, f_in: np.ndarray, f_out: np.ndarray, inverse_z: float, x: int,
               y: int, z: int, t0: float, tour_cells: int, sweep_cells: int, move_cost: float,
               log_gamma: float, remaining: float, p_target_move: float, r_found: float,
               sel_c: np.ndarray, sel_w: np.ndarray, first: np.ndarray, stamp: np.ndarray,
               tokens: np.ndarray, ids: np.ndarray, lists: np.ndarray,
               lengths: np.ndarray, coverage_level: int = 0, coverage_accuracy: float = 1.0,
               coverage_localise: float = 0.0,
        budget_reward: bool = False) -> float:
    """The tour-and-sweep value of the posterior (see the module docstring); first[0] <- the
    tour's first cell (-1 if none). `order` is the root's cells, likeliest first; `stamp`
    (n*n) marks the tour's cells with a token (tokens[0], counted up on each call); look j's
    footprint is candidate ids[j]'s, whose cells `footprint_lists` ranked. With
    coverage_level >= 2, what follows the tour is the better of the level-1 sweep (and its
    tail) and a look coverage at that level (`coverage_tail_value`) over the mass the tour
    leaves."""
    tokens[0] += 1
    token = tokens[0]
    k = 0
    # Each footprint's cells, likeliest first: within one of its classes (in or out of the
    # other footprint) the factor is the same, so the first cell a class fails to place
    # closes the class.
    for j in range(looks):
        u = ids[j]
        two = j == 0 and looks == 2
        closed_in = False
        closed_out = False
        for i in range(lengths[u]):
            c = lists[u, i]
            xx = c % n
            yy = c // n
            if j == 1 and _in_rect(rects, 0, xx, yy):
                continue
            other = two and _in_rect(rects, 1, xx, yy)
            if (other and closed_in) or (not other and closed_out):
                continue
            k, kept = _offer(sel_c, sel_w, k, tour_cells, c,
                             posterior_weight(belief, n, c, looks, rects, f_in, f_out))
            if not kept:
                if other:
                    closed_in = True
                else:
                    closed_out = True
                if closed_out and (closed_in or not two):
                    break
    taken = 0
    for r in range(order.shape[0]):
        c = order[r]
        if _class_of(rects, looks, c % n, c // n) != 0:
            continue
        w = posterior_weight(belief, n, c, looks, rects, f_in, f_out)
        if w <= 0.0:
            break
        k, kept = _offer(sel_c, sel_w, k, tour_cells, c, w)
        # The rest share this cell's factor and have less root weight: none would be kept.
        if not kept:
            break
        taken += 1
        if taken >= tour_cells:
            break
    # The footprint classes' mass and cells left for the sweep, without the tour's cells.
    block_mass = np.empty(4)
    block_cells = np.empty(4, dtype=np.int64)
    _class_blocks(sat, n, looks, rects, f_in, f_out, inverse_z, block_mass, block_cells)
    for j in range(k):
        c = sel_c[j]
        stamp[c] = token
        bits = _class_of(rects, looks, c % n, c // n)
        if bits != 0:
            block_mass[bits] -= sel_w[j] * inverse_z
            block_cells[bits] -= 1
    # The coverage's tiles: their posterior mass without the tour's cells.
    per_row = (n + 2 * coverage_level - 2) // (2 * coverage_level - 1) if coverage_level >= 2 else 0
    tile_mass = np.empty(per_row * per_row)
    if per_row > 0:
        side = 2 * coverage_level - 1
        for i in range(per_row * per_row):
            x_lo = (i % per_row) * side
            y_lo = (i // per_row) * side
            tile_mass[i] = posterior_rect_mass(sat, n, looks, rects, f_in, f_out, inverse_z,
                                               x_lo, min(x_lo + side - 1, n - 1), y_lo,
                                               min(y_lo + side - 1, n - 1))
        for j in range(k):
            c = sel_c[j]
            i = ((c // n) // side) * per_row + (c % n) // side
            tile_mass[i] = max(tile_mass[i] - sel_w[j] * inverse_z, 0.0)
    elapsed = t0 + move_cost * (z - 1)
    cx = x
    cy = y
    value = 0.0
    first[0] = -1
    found = 0.0
    # The tour picks by w * gamma^(move_cost d), compared as logarithms: no power per pair.
    log_step = log_gamma * move_cost
    for j in range(k):
        found += sel_w[j] * inverse_z
        sel_w[j] = math.log(sel_w[j])
    for _ in range(k):
        best = -1
        best_score = -np.inf
        best_distance = 0
        for j in range(k):
            if sel_c[j] < 0:
                continue
            d = abs(sel_c[j] % n - cx) + abs(sel_c[j] // n - cy)
            score = sel_w[j] + log_step * d
            # Ties (equal weights at equal distance, common on a prior's flat rings) go to the
            # lower cell: the tour is then a function of its cells, not of the order `_offer`
            # left them in, so a look that tells nothing is never worth more than no look.
            if score > best_score or (score == best_score and sel_c[j] < sel_c[best]):
                best_score = score
                best = j
                best_distance = d
        c = sel_c[best]
        if first[0] < 0:
            first[0] = c
        elapsed += move_cost * best_distance
        sel_c[best] = -1
        cx = c % n
        cy = c // n
        if elapsed > remaining:
            continue
        if p_target_move > 0.0:
            p = 1.0 - (1.0 - p_target_move) ** elapsed
            w = moved_weight(belief, n, c, looks, rects, f_in, f_out, p)
        else:
            w = posterior_weight(belief, n, c, looks, rects, f_in, f_out)
        value += w * inverse_z * _worth(elapsed, log_gamma, remaining, budget_reward)
    tour_end_value = value
    tour_end_time = elapsed
    tour_end_x = cx
    tour_end_y = cy
    # The sweep: one cell per move, in the order of posterior weight, the footprint classes
    # taken as uniform over their cells; cells outside every footprint in the root's order
    # (they all carry the same factor).
    outside_factor = inverse_z
    for j in range(looks):
        outside_factor *= f_out[j]
    step_discount = math.exp(log_step)
    discount = math.exp(log_gamma * elapsed)
    r = 0
    for _ in range(sweep_cells):
        outside = -1.0
        while r < order.shape[0]:
            c = order[r]
            if stamp[c] == token or (looks > 0 and _class_of(rects, looks, c % n, c // n) != 0):
                r += 1
                continue
            outside = belief[c] * outside_factor
            break
        block = 0
        density = -1.0
        for bits in range(1, 4):
            if block_cells[bits] > 0:
                d = max(block_mass[bits], 0.0) / block_cells[bits]
                if d > density:
                    density = d
                    block = bits
        if outside <= 0.0 and density <= 0.0:
            break
        if outside >= density:
            w = outside
            r += 1
        else:
            w = density
            block_mass[block] -= density
            block_cells[block] -= 1
        elapsed += move_cost
        discount *= step_discount
        found += w
        if elapsed <= remaining:
            value += w * (remaining - elapsed) / remaining if budget_reward else w * discount
    # The rest: found, pessimistically, a field's width after the sweep.
    tail_time = elapsed + n
    if tail_time <= remaining:
        value += max(1.0 - found, 0.0) * _worth(tail_time, log_gamma, remaining, budget_reward)
    if per_row > 0:
        value = max(value, tour_end_value + coverage_tail_value(
            tile_mass, n, coverage_level, tour_end_x, tour_end_y, 1, tour_end_time,
            coverage_accuracy, coverage_localise, COVERAGE_FALSE_ALARM_STEPS, move_cost,
            log_gamma, remaining, budget_reward))
    return r_found * value


@jit
def coverage_tile(n: int, level: int, i: int) -> tuple[int, int, int, int, int, int]:
    """Tile i of the field cut into squares of a look's footprint side at `level` (row-major,
    the last of a row or column narrower): (stop x, stop y, x_lo, x_hi, y_lo, y_hi), the stop
    being the footprint centre that covers the tile, pulled in from the field's edge."""
    side = 2 * level - 1
    per_row = (n + side - 1) // side
    x_lo = (i % per_row) * side
    y_lo = (i // per_row) * side
    stop_x = min(x_lo + level - 1, max(n - level, 0), n - 1)
    stop_y = min(y_lo + level - 1, max(n - level, 0), n - 1)
    return stop_x, stop_y, x_lo, min(x_lo + side - 1, n - 1), y_lo, min(y_lo + side - 1, n - 1)


@jit
def coverage_tail_value(tile_mass: np.ndarray, n: int, level: int, x: int, y: int, z: int,
                        t0: float, accuracy: float, localise: float, false_alarm: float,
                        move_cost: float, log_gamma: float, remaining: float,
                        budget_reward: bool = False) -> float:
    """The discounted probability of finding the target by looks at `level` over the tiles of
    `coverage_tile` (tile_mass[i]: the mass left in tile i; overwritten), from (x, y, z) at
    time t0: climb, then each tile once in the greedy order of mass discounted by travel, at
    its real cost (the crossing to its stop and the look); a target in the tile is seen with
    the detector's accuracy and found `localise` steps later; each look costs `false_alarm`
    more steps times the chance of a false alarm. What a look misses is not counted. The
    worth of a find is `_worth`'s."""
    count = tile_mass.shape[0]
    log_step = log_gamma * move_cost
    elapsed = t0 + move_cost * abs(level - z)
    cx = x
    cy = y
    value = 0.0
    seen_before = 0.0
    for _ in range(count):
        best = -1
        best_score = -np.inf
        best_distance = 0
        for i in range(count):
            if tile_mass[i] <= 0.0:
                continue
            sx, sy, _x_lo, _x_hi, _y_lo, _y_hi = coverage_tile(n, level, i)
            d = abs(sx - cx) + abs(sy - cy)
            score = math.log(tile_mass[i]) + log_step * d
            if score > best_score:
                best_score = score
                best = i
                best_distance = d
        if best < 0:
            break
        sx, sy, _x_lo, _x_hi, _y_lo, _y_hi = coverage_tile(n, level, best)
        elapsed += move_cost * best_distance + 1.0
        if elapsed > remaining:
            break
        cx = sx
        cy = sy
        found_at = elapsed + localise
        if found_at <= remaining:
            value += tile_mass[best] * accuracy * _worth(found_at, log_gamma, remaining,
                                                         budget_reward)
        seen_before += tile_mass[best]
        elapsed += false_alarm * (1.0 - accuracy) * max(1.0 - seen_before, 0.0)
        tile_mass[best] = 0.0
    return value


@jit
def posterior_rect_mass(sat: np.ndarray, n: int, looks: int, rects: np.ndarray, f_in: np.ndarray,
                        f_out: np.ndarray, inverse_z: float, x_lo: int, x_hi: int, y_lo: int,
                        y_hi: int) -> float:
    """Normalised posterior mass of a rectangle after `looks` (<= 2) looks, from the root's
    summed-area table: the rectangle's parts in and out of each footprint, weighted."""
    whole = rect_mass(sat, n, x_lo, x_hi, y_lo, y_hi)
    if looks == 0:
        return whole * inverse_z
    a_lo, a_hi = max(x_lo, rects[0, 0]), min(x_hi, rects[0, 1])
    b_lo, b_hi = max(y_lo, rects[0, 2]), min(y_hi, rects[0, 3])
    in_a = rect_mass(sat, n, a_lo, a_hi, b_lo, b_hi)
    if looks == 1:
        return (f_out[0] * (whole - in_a) + f_in[0] * in_a) * inverse_z
    in_b = rect_mass(sat, n, max(x_lo, rects[1, 0]), min(x_hi, rects[1, 1]),
                     max(y_lo, rects[1, 2]), min(y_hi, rects[1, 3]))
    in_ab = rect_mass(sat, n, max(a_lo, rects[1, 0]), min(a_hi, rects[1, 1]),
                      max(b_lo, rects[1, 2]), min(b_hi, rects[1, 3]))
    neither = max(whole - in_a - in_b + in_ab, 0.0)
    return (f_out[0] * f_out[1] * neither + f_in[0] * f_out[1] * max(in_a - in_ab, 0.0)
            + f_out[0] * f_in[1] * max(in_b - in_ab, 0.0) + f_in[0] * f_in[1] * in_ab) * inverse_z


@jit
def look_sweep_value(sat: np.ndarray, n: int, looks: int, rects: np.ndarray, f_in: np.ndarray,
                     f_out: np.ndarray, inverse_z: float, x: int, y: int, z: int, t0: float,
                     level: int, accuracy: float, tiles: np.ndarray, count: int,
                     localise: float, false_alarm: float, move_cost: float, log_gamma: float,
                     remaining: float, r_found: float, tile_mass: np.ndarray,
                     first: np.ndarray) -> float:
    """The value of sweeping the field with looks at `level`: one look over each of `count`
    tiles (tiles[i] = stop x, stop y, then the tile's x_lo, x_hi, y_lo, y_hi: a partition of
    the field), in the greedy order of the tile's posterior mass discounted by travel. A
    target in tile i is seen there with the detector's accuracy and found `localise` steps
    later; every stop costs `false_alarm` more steps times the chance of a false alarm. What
    a look misses is not counted. first[0] <- the first tile (-1 if none)."""
    for i in range(count):
        tile_mass[i] = posterior_rect_mass(sat, n, looks, rects, f_in, f_out, inverse_z,
                                           tiles[i, 2], tiles[i, 3], tiles[i, 4], tiles[i, 5])
    log_step = log_gamma * move_cost
    elapsed = t0 + move_cost * abs(level - z)
    cx = x
    cy = y
    value = 0.0
    first[0] = -1
    seen_before = 0.0
    for _ in range(count):
        best = -1
        best_score = -np.inf
        best_distance = 0
        for i in range(count):
            if tile_mass[i] < 0.0:
                continue
            d = abs(tiles[i, 0] - cx) + abs(tiles[i, 1] - cy)
            score = (math.log(tile_mass[i]) if tile_mass[i] > 0.0 else -1e300) + log_step * d
            if score > best_score:
                best_score = score
                best = i
                best_distance = d
        if best < 0 or tile_mass[best] <= 0.0:
            break
        if first[0] < 0:
            first[0] = best
        elapsed += move_cost * best_distance + 1.0
        cx = tiles[best, 0]
        cy = tiles[best, 1]
        found_at = elapsed + localise
        if found_at <= remaining:
            value += tile_mass[best] * accuracy * math.exp(log_gamma * found_at)
        seen_before += tile_mass[best]
        elapsed += false_alarm * (1.0 - accuracy) * max(1.0 - seen_before, 0.0)
        tile_mass[best] = -1.0
    return r_found * value


# --- macro values ----------------------------------------------------------------------------

@jit
def _look_factors(accuracy: float, seen: bool) -> tuple[float, float]:
    return (accuracy, 1.0 - accuracy) if seen else (1.0 - accuracy, accuracy)


@jit
def _second_look(belief: np.ndarray, order: np.ndarray, sat: np.ndarray, n: int,
                 candidates: np.ndarray, lo: int, hi: int, accuracies: np.ndarray,
                 rects: np.ndarray, f_in: np.ndarray, f_out: np.ndarray, z1: float,
                 mass1: float, x: int, y: int, z: int, t0: float, tour_cells: int,
                 sweep_cells: int, move_cost: float, log_gamma: float, remaining: float,
                 p_target_move: float, r_found: float, sel_c: np.ndarray, sel_w: np.ndarray,
                 first: np.ndarray, stamp: np.ndarray, tokens: np.ndarray, ids: np.ndarray,
                 lists: np.ndarray, lengths: np.ndarray, leaves: np.ndarray,
                 coverage_level: int = 0, coverage_accuracy: float = 1.0,
                 coverage_localise: float = 0.0,
        budget_reward: bool = False) -> float:
    """max over second looks (candidates lo..hi-1) of their expected tour value, after one
    look (rects[0], f[0]) whose posterior has normaliser z1."""
    best = -1.0
    for u in range(lo, hi):
        cx = candidates[u, 0]
        cy = candidates[u, 1]
        cz = candidates[u, 2]
        t = t0 + move_cost * (abs(cx - x) + abs(cy - y) + abs(cz - z)) + 1.0
        if t > remaining:
            continue
        ids[1] = u
        x_lo, x_hi, y_lo, y_hi = footprint(n, cx, cy, cz)
        rects[1, 0] = x_lo
        rects[1, 1] = x_hi
        rects[1, 2] = y_lo
        rects[1, 3] = y_hi
        mass2 = rect_mass(sat, n, x_lo, x_hi, y_lo, y_hi)
        both = rect_mass(sat, n, max(x_lo, rects[0, 0]), min(x_hi, rects[0, 1]),
                         max(y_lo, rects[0, 2]), min(y_hi, rects[0, 3]))
        only1 = max(mass1 - both, 0.0)
        only2 = max(mass2 - both, 0.0)
        neither = max(1.0 - mass1 - mass2 + both, 0.0)
        value = 0.0
        for outcome in range(2):
            f_in[1], f_out[1] = _look_factors(accuracies[cz], outcome == 1)
            z12 = (f_in[0] * f_in[1] * both + f_in[0] * f_out[1] * only1
                   + f_out[0] * f_in[1] * only2 + f_out[0] * f_out[1] * neither)
            if z12 <= 0.0:
                continue
            leaves[0] += 1
            value += (z12 / z1) * leaf_value(belief, order, sat, n, 2, rects, f_in, f_out,
                                             1.0 / z12, cx, cy, cz, t, tour_cells, sweep_cells,
                                             move_cost, log_gamma, remaining, p_target_move,
                                             r_found, sel_c, sel_w, first, stamp, tokens,
                                             ids, lists, lengths, coverage_level,
                                             coverage_accuracy, coverage_localise, budget_reward)
        if value > best:
            best = value
    return best


@jit
def look_values(belief: np.ndarray, order: np.ndarray, sat: np.ndarray, n: int,
                candidates: np.ndarray, n_candidates: int, which: np.ndarray,
                accuracies: np.ndarray, x0: int, y0: int, z0: int, depth: int,
                tour_cells: int, sweep_cells: int, move_cost: float, log_gamma: float,
                remaining: float, p_target_move: float, r_found: float, stamp: np.ndarray,
                tokens: np.ndarray, lists: np.ndarray, lengths: np.ndarray, out: np.ndarray,
                leaves: np.ndarray, coverage_level: int = 0, coverage_accuracy: float = 1.0,
                coverage_localise: float = 0.0,
        budget_reward: bool = False) -> None:
    """out[u] <- the expected value of look candidate u, for u in `which`, by expectimax to
    `depth` looks (see the module docstring); leaves[0] += the leaves valued."""
    rects = np.zeros((MAX_LOOKS, 4), dtype=np.int64)
    f_in = np.ones(MAX_LOOKS)
    f_out = np.ones(MAX_LOOKS)
    sel_c = np.empty(tour_cells, dtype=np.int64)
    sel_w = np.empty(tour_cells)
    first = np.empty(1, dtype=np.int64)
    ids = np.zeros(MAX_LOOKS, dtype=np.int64)
    for i in range(which.shape[0]):
        u = which[i]
        ids[0] = u
        cx = candidates[u, 0]
        cy = candidates[u, 1]
        cz = candidates[u, 2]
        t = move_cost * (abs(cx - x0) + abs(cy - y0) + abs(cz - z0)) + 1.0
        if t > remaining:
            out[u] = 0.0
            continue
        x_lo, x_hi, y_lo, y_hi = footprint(n, cx, cy, cz)
        rects[0, 0] = x_lo
        rects[0, 1] = x_hi
        rects[0, 2] = y_lo
        rects[0, 3] = y_hi
        mass = rect_mass(sat, n, x_lo, x_hi, y_lo, y_hi)
        value = 0.0
        for outcome in range(2):
            f_in[0], f_out[0] = _look_factors(accuracies[cz], outcome == 1)
            z1 = f_in[0] * mass + f_out[0] * (1.0 - mass)
            if z1 <= 0.0:
                continue
            leaves[0] += 1
            branch = leaf_value(belief, order, sat, n, 1, rects, f_in, f_out, 1.0 / z1, cx, cy,
                                cz, t, tour_cells, sweep_cells, move_cost, log_gamma,
                                remaining, p_target_move, r_found, sel_c, sel_w, first, stamp,
                                tokens, ids, lists, lengths, coverage_level, coverage_accuracy,
                                coverage_localise, budget_reward)
            if depth >= 2:
                branch = max(branch, _second_look(
                    belief, order, sat, n, candidates, 0, n_candidates, accuracies, rects, f_in,
                    f_out, z1, mass, cx, cy, cz, t, tour_cells, sweep_cells, move_cost,
                    log_gamma, remaining, p_target_move, r_found, sel_c, sel_w, first, stamp,
                    tokens, ids, lists, lengths, leaves, coverage_level, coverage_accuracy,
                    coverage_localise, budget_reward))
            value += z1 * branch
        out[u] = value


@jit
def repeated_look_values(belief: np.ndarray, order: np.ndarray, sat: np.ndarray, n: int,
                         candidates: np.ndarray, which: np.ndarray, accuracies: np.ndarray,
                         x0: int, y0: int, z0: int, repeats: int, tour_cells: int,
                         sweep_cells: int, move_cost: float, log_gamma: float, remaining: float,
                         p_target_move: float, r_found: float, stamp: np.ndarray,
                         tokens: np.ndarray, lists: np.ndarray, lengths: np.ndarray,
                         sweep_tiles: np.ndarray, sweep_counts: np.ndarray,
                         sweep_levels: np.ndarray, sweep_localise: np.ndarray,
                         false_alarm: float, zoom_lo: np.ndarray, zoom_hi: np.ndarray,
                         out: np.ndarray, leaves: np.ndarray, coverage_level: int = 0,
                         coverage_accuracy: float = 1.0,
                         coverage_localise: float = 0.0,
        budget_reward: bool = False) -> None:
    """out[u] <- the value of look candidate u, for u in `which`, when the drone may look up
    to `repeats` times from the same cell, choosing after each look between the tour and one
    more look (an exact expectimax over the counts: after k looks of which s saw the target, a cell in the
    footprint has the factor a^s (1 - a)^(k - s) and one outside (1 - a)^s a^(k - s), so the
    posterior is one look's with those factors); leaves[0] += the leaves valued. With sweep
    levels (sweep_levels[j], its tiles sweep_tiles[j, :sweep_counts[j]]), a node is worth the
    better of the tour and the best look sweep (`look_sweep_value`). After a first look that
    saw the target, the node may also take the best zoom look, candidates
    zoom_lo[u]..zoom_hi[u]-1 (`zoom_looks`), valued by its outcomes' tours."""
    rects = np.zeros((MAX_LOOKS, 4), dtype=np.int64)
    f_in = np.ones(MAX_LOOKS)
    f_out = np.ones(MAX_LOOKS)
    sel_c = np.empty(tour_cells, dtype=np.int64)
    sel_w = np.empty(tour_cells)
    first = np.empty(1, dtype=np.int64)
    ids = np.zeros(MAX_LOOKS, dtype=np.int64)
    later = np.zeros(repeats + 2)
    now = np.zeros(repeats + 2)
    tile_mass = np.empty(sweep_tiles.shape[1])
    for i in range(which.shape[0]):
        u = which[i]
        ids[0] = u
        cx = candidates[u, 0]
        cy = candidates[u, 1]
        cz = candidates[u, 2]
        t_first = move_cost * (abs(cx - x0) + abs(cy - y0) + abs(cz - z0)) + 1.0
        if t_first > remaining:
            out[u] = 0.0
            continue
        x_lo, x_hi, y_lo, y_hi = footprint(n, cx, cy, cz)
        rects[0, 0] = x_lo
        rects[0, 1] = x_hi
        rects[0, 2] = y_lo
        rects[0, 3] = y_hi
        mass = rect_mass(sat, n, x_lo, x_hi, y_lo, y_hi)
        a = accuracies[cz]
        for k in range(repeats, 0, -1):
            t = t_first + (k - 1)
            for s in range(k + 1):
                f_in[0] = a ** s * (1.0 - a) ** (k - s)
                f_out[0] = (1.0 - a) ** s * a ** (k - s)
                z_k = f_in[0] * mass + f_out[0] * (1.0 - mass)
                if z_k <= 0.0:
                    now[s] = 0.0
                    continue
                leaves[0] += 1
                value = leaf_value(belief, order, sat, n, 1, rects, f_in, f_out, 1.0 / z_k, cx,
                                   cy, cz, t, tour_cells, sweep_cells, move_cost, log_gamma,
                                   remaining, p_target_move, r_found, sel_c, sel_w, first,
                                   stamp, tokens, ids, lists, lengths, coverage_level,
                                   coverage_accuracy, coverage_localise, budget_reward)
                for j in range(sweep_levels.shape[0]):
                    level = sweep_levels[j]
                    value = max(value, look_sweep_value(
                        sat, n, 1, rects, f_in, f_out, 1.0 / z_k, cx, cy, cz, t, level,
                        accuracies[level], sweep_tiles[j], sweep_counts[j], sweep_localise[j],
                        false_alarm, move_cost, log_gamma, remaining, r_found, tile_mass, first))
                if k < repeats and t + 1.0 <= remaining:
                    seen = (a * f_in[0] * mass + (1.0 - a) * f_out[0] * (1.0 - mass)) / z_k
                    value = max(value, seen * later[s + 1] + (1.0 - seen) * later[s])
                if k == 1 and s == 1 and zoom_hi[u] > zoom_lo[u]:
                    value = max(value, _second_look(
                        belief, order, sat, n, candidates, zoom_lo[u], zoom_hi[u], accuracies,
                        rects, f_in, f_out, z_k, mass, cx, cy, cz, t, tour_cells, sweep_cells,
                        move_cost, log_gamma, remaining, p_target_move, r_found, sel_c, sel_w,
                        first, stamp, tokens, ids, lists, lengths, leaves, coverage_level,
                        coverage_accuracy, coverage_localise, budget_reward))
                now[s] = value
            for s in range(k + 1):
                later[s] = now[s]
        seen = a * mass + (1.0 - a) * (1.0 - mass)
        out[u] = seen * later[1] + (1.0 - seen) * later[0]


@jit
def tour_value(belief: np.ndarray, order: np.ndarray, sat: np.ndarray, n: int, x0: int, y0: int,
               z0: int, tour_cells: int, sweep_cells: int, move_cost: float, log_gamma: float,
               remaining: float, p_target_move: float, r_found: float, stamp: np.ndarray,
               tokens: np.ndarray, first: np.ndarray, coverage_level: int = 0,
               coverage_accuracy: float = 1.0, coverage_localise: float = 0.0,
        budget_reward: bool = False) -> float:
    """The root's tour value; first[0] <- its first cell."""
    rects = np.zeros((MAX_LOOKS, 4), dtype=np.int64)
    ones = np.ones(MAX_LOOKS)
    sel_c = np.empty(tour_cells, dtype=np.int64)
    sel_w = np.empty(tour_cells)
    ids = np.zeros(MAX_LOOKS, dtype=np.int64)
    lists = np.zeros((1, 1), dtype=np.int64)
    lengths = np.zeros(1, dtype=np.int64)
    return leaf_value(belief, order, sat, n, 0, rects, ones, ones, 1.0, x0, y0, z0, 0.0,
                      tour_cells, sweep_cells, move_cost, log_gamma, remaining, p_target_move,
                      r_found, sel_c, sel_w, first, stamp, tokens, ids, lists, lengths,
                      coverage_level, coverage_accuracy, coverage_localise, budget_reward)


def sweep_tiles(n: int, level: int) -> np.ndarray:
    """A look sweep's stops at `level`: the field cut into squares of the footprint's side
    (the last of a row or column narrower), each with the stop whose footprint covers it
    (pulled in from the edge): rows of (stop x, stop y, x_lo, x_hi, y_lo, y_hi)."""
    side = 2 * level - 1
    spans = []
    for lo in range(0, n, side):
        hi = min(lo + side - 1, n - 1)
        stop = min(lo + level - 1, max(n - level, 0), n - 1)
        spans.append((stop, lo, hi))
    return np.array([(sx, sy, xl, xh, yl, yh) for (sy, yl, yh) in spans for (sx, xl, xh) in spans],
                    dtype=np.int64)


def sweep_localise_steps(level: int, move_cost: float, halving_steps: float) -> float:
    """Steps from a look that saw the target at `level` to finding it: the descent, and
    `halving_steps` (moves and looks) per halving of the footprint's cells."""
    return move_cost * (level - 1) + halving_steps * math.log2((2 * level - 1) ** 2)


def zoom_looks(n: int, cx: int, cy: int, z: int, zoom_levels: int) -> list[tuple[int, int, int]]:
    """The looks that zoom into the footprint of a look at (cx, cy, z): from each level z'
    with z - zoom_levels <= z' < z and z' >= 2, at the footprint's centre and at its four
    corners (the lower footprint's edge on the upper one's, offset z - z'), kept in the field."""
    looks = []
    for level in range(z - 1, max(2, z - zoom_levels) - 1, -1):
        offset = z - level
        for dx, dy in ((0, 0), (-1, -1), (1, -1), (-1, 1), (1, 1)):
            looks.append((min(max(cx + dx * offset, 0), n - 1),
                          min(max(cy + dy * offset, 0), n - 1), level))
    return looks


def step_toward(x0: int, y0: int, z0: int, cx: int, cy: int, cz: int) -> int:
    """The first primitive action of flying to (cx, cy, cz): climb, then across (the longer
    axis first), then down; LOOK_ACTION when already there."""
    if cz > z0:
        return UP
    dx, dy = cx - x0, cy - y0
    if dx != 0 or dy != 0:
        if abs(dx) >= abs(dy):
            return EAST if dx > 0 else WEST
        return NORTH if dy > 0 else SOUTH
    if cz < z0:
        return DOWN
    return LOOK_ACTION


class FieldSearch:
    """The macro-action planner of the field variant for one problem (see the module docstring).

    `plan(belief, where, steps_left, simulations, time_ms)` returns (action, stats). The
    arrays it owns are sized by the field (n*n floats for the summed-area table and the
    root's order, one score per cell and level for the candidates) and by the settings.
    """

    def __init__(self, problem, settings: FieldSearchSettings | None = None) -> None:  # noqa: ANN001
        if problem.kind != KIND_FIELD:
            raise ValueError("variant: the field search plans the field variant only")
        self.problem = problem
        self.settings = settings or FieldSearchSettings()
        ip, fp = problem.ip, problem.fp
        self.n = int(ip[IP_N])
        self.levels = int(ip[IP_LEVELS])
        p = float(fp[FP_P_MOVE])
        self.move_cost = 1.0 + 2.0 * (1.0 - p) / p
        gamma = self.settings.planning_discount or float(problem.discount)
        self.log_gamma = math.log(gamma)
        self.p_target_move = float(fp[FP_P_TARGET_MOVE]) if self.settings.motion else 0.0
        self.r_found = float(fp[FP_R_FOUND])
        self.accuracies = np.array([1.0] + [detector_accuracy(float(fp[FP_OBS_ACCURACY]), z)
                                            for z in range(1, self.levels + 1)])
        m = self.n * self.n
        self._sat = np.zeros((self.n + 1) ** 2)
        # The drone's column at every level, the macro flown, and after a sighting with
        # zoom_levels the zoom looks from where it looked.
        capacity = self.settings.candidates + self.levels + 1 + 5 * self.settings.zoom_levels
        self._capacity = capacity
        # Rows past `capacity`: the zoom looks of each candidate (at most 5 per level zoomed).
        zooms = capacity * 5 * self.settings.zoom_levels if self.settings.depth == 1 else 0
        self._zoom_lo = np.zeros(capacity, dtype=np.int64)
        self._zoom_hi = np.zeros(capacity, dtype=np.int64)
        capacity += zooms
        self._candidates = np.zeros((capacity, 3), dtype=np.int64)
        self._values = np.zeros(capacity)
        self._leaves = np.zeros(1, dtype=np.int64)
        self._first = np.zeros(1, dtype=np.int64)
        self._stamp = np.zeros(m, dtype=np.int64)
        self._lists = np.zeros((capacity, (2 * self.levels - 1) ** 2), dtype=np.int64)
        self._lengths = np.zeros(capacity, dtype=np.int64)
        self._tokens = np.zeros(1, dtype=np.int64)
        # The look sweeps: the top `sweep_levels` levels from 3 up whose tiling has at most
        # MAX_SWEEP_TILES stops (a sweep's leaf costs the square of its stops).
        levels = [z for z in range(self.levels, 2, -1)
                  if len(sweep_tiles(self.n, z)) <= MAX_SWEEP_TILES][: self.settings.sweep_levels]
        tiles = [sweep_tiles(self.n, z) for z in levels]
        width = max((len(t) for t in tiles), default=1)
        self._sweep_levels = np.array(levels, dtype=np.int64)
        self._sweep_tiles = np.zeros((len(levels), width, 6), dtype=np.int64)
        self._sweep_counts = np.zeros(len(levels), dtype=np.int64)
        for j, t in enumerate(tiles):
            self._sweep_tiles[j, : len(t)] = t
            self._sweep_counts[j] = len(t)
        self._sweep_localise = np.array([sweep_localise_steps(z, self.move_cost, self.settings.sweep_halving_steps)
                                        for z in levels])
        self._sweep_scratch = np.zeros(width)
        level = min(self.settings.coverage_level, self.levels)
        self._coverage = (level, float(self.accuracies[level]),
                          sweep_localise_steps(level, self.move_cost, self.settings.sweep_halving_steps)) \
            if level >= 2 else (0, 1.0, 0.0)
        self._coverage = (*self._coverage, self.settings.budget_reward)
        # The kernels' scratch: the candidates' scores and ranks (one per cell and level),
        # the root's order of cells.
        self._scratch_bytes = m * self.levels * 16 + m * 8
        # temper_of's map of the prior: prior^(k - 1) ("prior") or prior^(1 - k) ("evidence"),
        # the prior scaled to its largest, and a cell it leaves empty (the target may walk
        # there) taken at its least positive weight, so that the map keeps every cell.
        prior = np.asarray(problem.prior, dtype=np.float64)
        scaled = np.where(prior > 0.0, prior, prior[prior > 0.0].min()) / prior.max()
        power = self.settings.planning_temper - 1.0
        self._prior_weight = scaled ** (power if self.settings.temper_of == "prior" else -power)
        self.macro: tuple[int, int, int] | None = None
        self._valued = 0  # candidates the last plan valued (their values in self._values)

    @property
    def nbytes(self) -> int:
        """Memory the planner uses, its kernels' scratch included (bounded by n, levels and
        the settings)."""
        owned = (self._sat, self._candidates, self._values, self._leaves, self._first, self._prior_weight,
                 self._stamp, self._tokens, self._lists, self._lengths, self.accuracies,
                 self._sweep_levels, self._sweep_tiles, self._sweep_counts,
                 self._sweep_localise, self._sweep_scratch, self._zoom_lo, self._zoom_hi)
        return sum(a.nbytes for a in owned) + self._scratch_bytes

    def reset(self) -> None:
        self.macro = None
        self._valued = 0

    def temper(self, steps_left: int) -> float:
        """The power the plan raises the belief to with `steps_left` steps of budget
        (`planning_temper`, rising to 1 over the last `temper_horizon` steps when set)."""
        power, horizon = self.settings.planning_temper, self.settings.temper_horizon
        if horizon == 0:
            return power
        return 1.0 - (1.0 - power) * min(1.0, steps_left / horizon)

    def look_value(self, look: tuple[int, int, int]) -> float | None:
        """The value the last `plan` gave flying to `look` (x, y, z) and looking there; None
        when it was not one of that plan's candidates (a team planner compares the macro a
        drone is flying with the plan's best)."""
        for j in range(self._valued):
            if tuple(int(v) for v in self._candidates[j]) == tuple(look):
                value = float(self._values[j])
                return value if value >= 0.0 else None
        return None

    def plan(self, belief: np.ndarray, where: int, steps_left: int, simulations: int | None,
             time_ms: float | None, sighted: bool = False) -> tuple[int, dict]:
        """The action to take from `where` with `belief` over the target (normalised n*n), with
        `steps_left` steps of flight budget; `sighted`: the last step was a look from `where`
        that saw the target (with zoom_levels, its zoom looks are then candidates: the plan
        flies the zoom it valued)."""
        began = time.perf_counter_ns()
        deadline = None if time_ms is None else began + int(time_ms * 1e6)
        n, levels, settings = self.n, self.levels, self.settings
        m = n * n
        if belief.shape != (m,) or not np.isfinite(belief).all() or belief.min() < 0.0:
            raise ValueError(f"belief: expected {m} finite non-negative weights")
        total = float(belief.sum())
        if not total > 0.0:
            raise ValueError("belief: all zero, nothing to plan from")
        if steps_left < 1:
            raise ValueError(f"steps_left: {steps_left} leaves no step to fly")
        belief = np.ascontiguousarray(belief / total)
        if settings.planning_temper != 1.0:
            if settings.temper_of != "prior":
                belief = belief ** self.temper(steps_left)
            if settings.temper_of != "belief":
                belief = belief * self._prior_weight
            belief /= belief.sum()
        x0, y0 = where % n, (where // n) % n
        z0 = where // m + 1
        remaining = float(steps_left)
        summed_area(belief, n, self._sat)
        support = int(np.count_nonzero(belief))
        order = np.argsort(-belief, kind="stable")[:support].astype(np.int64)
        count = choose_candidates(self._sat, n, levels, x0, y0, z0,
                                  float(self.problem.fp[FP_OBS_ACCURACY]), self.log_gamma,
                                  self.move_cost, settings.candidates, self._candidates,
                                  min(settings.lowest_look_level, levels))
        if self.macro is not None and self.macro[2] >= 2:
            cx, cy, cz = self.macro
            if not any(tuple(self._candidates[j]) == self.macro for j in range(count)):
                self._candidates[count] = (cx, cy, cz)
                count += 1
        if sighted and settings.zoom_levels > 0 and settings.depth == 1:
            present = {tuple(int(v) for v in self._candidates[j]) for j in range(count)}
            for look in zoom_looks(n, x0, y0, z0, settings.zoom_levels):
                if look not in present:
                    present.add(look)
                    self._candidates[count] = look
                    count += 1
        self._zoom_lo[:] = 0
        self._zoom_hi[:] = 0
        rows = count
        zoomed = settings.zoom_levels > 0 and settings.depth == 1
        if zoomed:
            for u in range(count):
                cx, cy, cz = (int(v) for v in self._candidates[u])
                looks = zoom_looks(n, cx, cy, cz, settings.zoom_levels)
                self._zoom_lo[u] = rows
                if looks:
                    self._candidates[rows: rows + len(looks)] = looks
                    rows += len(looks)
                self._zoom_hi[u] = rows
        footprint_lists(belief, n, self._candidates, rows, self._lists, self._lengths)
        args = (settings.sweep_cells, self.move_cost, self.log_gamma, remaining,
                self.p_target_move, self.r_found, self._stamp, self._tokens)
        self._leaves[0] = 1
        tour = tour_value(belief, order, self._sat, n, x0, y0, z0, settings.tour_cells, *args,
                          self._first, *self._coverage)
        args = (*args, self._lists, self._lengths)
        tour_first = int(self._first[0])
        values = self._values
        values[:] = -1.0
        everyone = np.arange(count, dtype=np.int64)
        repeats = settings.repeats
        # A simulation budget caps the repeats so that the leaves stay within it (at least one
        # look per candidate is always valued).
        zoom_leaves = 2 * (rows - count)
        if simulations is not None and zoomed \
                and 1 + count * repeats * (repeats + 3) // 2 + zoom_leaves > simulations:
            # The zoom looks go first: the repeated looks are the default's.
            self._zoom_hi[:] = self._zoom_lo
            zoomed = False
        while simulations is not None and repeats > 1 \
                and 1 + count * repeats * (repeats + 3) // 2 > simulations:
            repeats -= 1
        repeated = settings.depth == 1 and (repeats > 1 or settings.sweep_levels > 0 or zoomed)

        def value(which: np.ndarray) -> None:
            if repeated:
                repeated_look_values(belief, order, self._sat, n, self._candidates, which,
                                     self.accuracies, x0, y0, z0, repeats,
                                     settings.tour_cells, *args, self._sweep_tiles,
                                     self._sweep_counts, self._sweep_levels,
                                     self._sweep_localise, FALSE_ALARM_STEPS, self._zoom_lo,
                                     self._zoom_hi, values, self._leaves, *self._coverage)
            else:
                look_values(belief, order, self._sat, n, self._candidates, count, which,
                            self.accuracies, x0, y0, z0, 1, settings.tour_cells, *args,
                            values, self._leaves, *self._coverage)

        if deadline is None:
            value(everyone)
            valued = count
        else:
            # With a deadline the candidates are valued a few at a time, and valuing stops
            # before a batch that would likely end past it: a loaded machine, or a team round
            # that leaves a drone a small share, gets a decision on time from fewer
            # candidates (at least one batch) rather than a late one. The macro being flown
            # and the looks from the drone's own cell go first (a look again after a
            # sighting is one of them), then the rest in the order of their scores. On a
            # free core a decision ends long before 100 ms and values every candidate.
            candidates = self._candidates[:count]
            first = (candidates[:, 0] == x0) & (candidates[:, 1] == y0)
            if self.macro is not None:
                first |= (candidates == np.array(self.macro)).all(axis=1)
            ranking = np.concatenate([np.flatnonzero(first), np.flatnonzero(~first)])
            valued, batches = 0, 0
            valuing_since = time.perf_counter_ns()
            while valued < count:
                if batches:
                    now = time.perf_counter_ns()
                    if now + (now - valuing_since) / batches >= deadline:
                        break
                value(ranking[valued: valued + VALUING_BATCH])
                valued = min(valued + VALUING_BATCH, count)
                batches += 1
        expanded = 0
        if settings.depth >= 2:
            per_expansion = 2 + 4 * count
            expanding_since = time.perf_counter_ns()
            for u in np.argsort(-values[:count], kind="stable"):
                if values[u] < 0.0:
                    break  # not valued before the deadline
                if simulations is not None and self._leaves[0] + per_expansion > simulations:
                    break
                if deadline is not None:
                    # Stop before an expansion that would likely end past the deadline.
                    now = time.perf_counter_ns()
                    mean = (now - expanding_since) / expanded if expanded else 0.0
                    if now + mean >= deadline:
                        break
                look_values(belief, order, self._sat, n, self._candidates, count,
                            np.array([u], dtype=np.int64), self.accuracies, x0, y0, z0, 2,
                            settings.tour_cells, *args, values, self._leaves, *self._coverage)
                expanded += 1
        self._valued = count
        best = int(np.argmax(values[:count])) if count else -1
        if best >= 0 and values[best] > tour:
            cx, cy, cz = (int(v) for v in self._candidates[best])
            self.macro = (cx, cy, cz)
            action = step_toward(x0, y0, z0, cx, cy, cz)
            value = float(values[best])
            macro = f"look ({cx}, {cy}) at z={cz}"
        else:
            self.macro = None
            value = tour
            if z0 > 1 or tour_first < 0:
                action = DOWN if z0 > 1 else NORTH if y0 < n - 1 else SOUTH
            else:
                action = step_toward(x0, y0, 1, tour_first % n, tour_first // n, 1)
            macro = "tour" if tour_first < 0 else f"tour from ({tour_first % n}, {tour_first // n})"
        elapsed_ms = (time.perf_counter_ns() - began) / 1e6
        return action, {"simulations": int(self._leaves[0]), "elapsed_ms": elapsed_ms,
                        "value": value, "macro": macro, "candidates": count,
                        "valued": valued,
                        "expanded": expanded, "tour_value": float(tour)}
