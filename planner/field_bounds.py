"""A lower bound on any policy's mean steps for a static target: coverage with a perfect sensor.

The oracle (`planner.field_baselines`) knows the target's cell and pays only its flight.
This bound makes every policy pay for its search too, at the price of two gifts.

**Relaxation R**: the field model with exact moves and a perfect detector (a look at level
z says without error whether the target is in its (2z - 1) x (2z - 1) footprint). R can
play any policy of the real model: a noisy move always lands one exact move away (or
stays), so R can draw the landing itself and fly it, and it can garble its perfect
detection into the real one with the detector's accuracy a(z). So R's optimal
E[min(T, max_steps)] is at most any real policy's mean steps (an unfound episode counted
at max_steps), and E[min(T, H)] = sum over t < H of (1 - P(T <= t)).

**P(T <= t) for any policy of R.** Fix R's own randomness and follow the branch on which
every look sees nothing: the drone's path on it is fixed. A target at cell c is found by
step t only if that path stands on c at level 1 by step t, or a look at step s from
(p, z) has c in its footprint and s + (z - 1) + |c - p| <= t (after the look the drone
still has to descend and fly there): c - p lies in the look's shape
S_z(r) = {max(|dx|, |dy|) <= z - 1 and |dx| + |dy| <= r - z}, r = t - s + 1 (at level 1,
the cell under the drone).

Let Q_z(r) be the union over the levels z' of S_z'(r - |z' - z|): what a look from the
drone's place, after changing level, could lead to. Let F_j be the cells made findable by
the first j steps, and W_j = F_j with p_j + Q_z(t - j) added (z the level after step j).
A look adds to F only cells W already holds, and a look or a level change grows W by
nothing (the new shape lies inside the old one). A horizontal move adds to F only its
landing, which the new W holds, and grows W by at most the cells of the shape shifted by
one that the old one lacks: every row of Q is an interval centred on the drone's column
that widens with r, so one cell per row that did not widen, and by symmetry the same for
a column. So |F_t| <= A = |Q_z0(t)| + the moves' growths. W pretends the drone could look
anywhere, so a second count is smaller for a path that looks rarely: |F_t| <= B = the
steps that land on level 1 (each flies over at most one new cell) + the looks' shapes
|S_z(r)|. Both are sums along the path, and |F_t| <= min(A, B) <= w A + (1 - w) B for
every w in [0, 1]: `findable_counts` takes, for each number of looks k, the largest blend
over every path of t steps with k looks, by dynamic programming over (steps left, level,
looks), once per w of a grid, and N(t) = the largest over k of the least over w. Every
cell of F_t is also within exact-move distance t of the launch. So P(T <= t) is at most
the N(t) largest prior masses within that distance (at most 1, and 0 at t = 0), and since
P(T <= t) never falls as t grows, at most the least of these caps from t on.

The bound ignores the detector's noise and the move noise, so it is far from tight when
looks are unreliable; it needs a static target (a walking one can come to the drone).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from planner._numba import jit
from planner.config import ModelConfig, Observation
from planner.problem import SearchProblem

# --- kernels ---------------------------------------------------------------------------------


@jit
def _look_half_width(z: int, r: int, v: int) -> int:
    """Half-width of row |dy| = v of S_z(r), the offsets a look at level z with r steps left
    can lead to (-1: the row is empty). At level 1, the cell under the drone, r >= 0 (being
    there is finding it)."""
    if z == 1:
        return 0 if v == 0 and r >= 0 else -1
    if v > z - 1 or r - z - v < 0:
        return -1
    return min(z - 1, r - z - v)


@jit
def _reach_half_width(levels: int, z: int, r: int, v: int) -> int:
    """Half-width of row |dy| = v of Q_z(r), the union of S_z'(r - |z' - z|) over the levels
    z': what a look from the drone's place, after changing level, could lead to (-1: empty)."""
    best = -1
    for level in range(1, min(levels, r + 1) + 1):
        best = max(best, _look_half_width(level, r - abs(level - z), v))
    return best


@jit
def shape_tables(levels: int, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per level z (row z - 1) and steps left r (column r, 0..horizon): |S_z(r)|, |Q_z(r)| and
    the growth of W by a horizontal move that leaves r steps, |Q_z(r) shifted by one cell,
    minus Q_z(r + 1)|. Every row of these shapes is an interval centred on the drone's
    column, growing with r, so the shift adds a row's cell only where the row did not grow."""
    look_size = np.zeros((levels, horizon + 1), dtype=np.int64)
    reach_size = np.zeros((levels, horizon + 1), dtype=np.int64)
    across = np.zeros((levels, horizon + 1), dtype=np.int64)
    for z in range(1, levels + 1):
        for r in range(horizon + 1):
            looked = 0
            reached = 0
            shifted = 0
            for dy in range(-(levels - 1), levels):
                v = abs(dy)
                width = _look_half_width(z, r, v)
                if width >= 0:
                    looked += 2 * width + 1
                width = _reach_half_width(levels, z, r, v)
                if width >= 0:
                    reached += 2 * width + 1
                    if _reach_half_width(levels, z, r + 1, v) == width:
                        shifted += 1
            look_size[z - 1, r] = looked
            reach_size[z - 1, r] = reached
            across[z - 1, r] = shifted
    return look_size, reach_size, across


# The weights w of the two counts' blend w * (by the path's shape) + (1 - w) * (by its looks).
BLEND_WEIGHTS = np.linspace(0.0, 1.0, 21)
NO_PATH = -1e18


@jit
def _path_layer(previous: np.ndarray, r: int, weights: np.ndarray, look_size: np.ndarray,
                across: np.ndarray, out: np.ndarray) -> None:
    """One layer of the path DP: out[i, z - 1, k] = the largest blend (weight weights[i]) of the
    two counts' gains over r steps from level z with exactly k looks, from previous = the
    same over r - 1 steps (NO_PATH: none). A look gains nothing in W and its shape in the
    looks' count; a horizontal move its growth of W and, at level 1, its landing; a level
    change nothing in W and, onto level 1, its landing."""
    levels = out.shape[1]
    out[:] = NO_PATH
    for i in range(weights.shape[0]):
        w = weights[i]
        for z in range(levels):
            landing = 1.0 - w if z == 0 else 0.0
            for k in range(r + 1):
                best = NO_PATH
                if k > 0 and previous[i, z, k - 1] > NO_PATH:
                    best = previous[i, z, k - 1] + (1.0 - w) * look_size[z, r]
                if k < r:
                    if previous[i, z, k] > NO_PATH:
                        best = max(best, previous[i, z, k] + w * across[z, r - 1] + landing)
                    if z + 1 < levels and previous[i, z + 1, k] > NO_PATH:
                        best = max(best, previous[i, z + 1, k])
                    if z > 0 and previous[i, z - 1, k] > NO_PATH:
                        best = max(best, previous[i, z - 1, k] + (1.0 - w if z == 1 else 0.0))
                out[i, z, k] = best


@jit
def findable_counts(levels: int, z0: int, horizon: int) -> np.ndarray:
    """N(t), t = 0..horizon: at most this many cells can be found by step t by any policy of
    relaxation R launched at level z0, on any field (see the module's docstring)."""
    if levels == 1:
        # A look sees only the cell under the drone, which it stands on: one cell a step.
        return np.arange(horizon + 1)
    look_size, reach_size, across = shape_tables(levels, horizon)
    weights = BLEND_WEIGHTS
    paths = np.full((weights.shape[0], levels, horizon + 1), NO_PATH)
    paths[:, :, 0] = 0.0
    layer = np.empty_like(paths)
    counts = np.zeros(horizon + 1, dtype=np.int64)
    for t in range(1, horizon + 1):
        _path_layer(paths, t, weights, look_size, across, layer)
        paths, layer = layer, paths
        count = 0
        for k in range(t + 1):
            if paths[0, z0 - 1, k] <= NO_PATH:
                continue
            least = np.inf
            for i in range(weights.shape[0]):
                least = min(least, weights[i] * reach_size[z0 - 1, t] + paths[i, z0 - 1, k])
            # Counts are whole: the blend's rounding error must not lose a cell.
            count = max(count, int(np.floor(least + 1e-6)))
        counts[t] = count
    return counts


@jit
def coverage_kernel(mass: np.ndarray, distance: np.ndarray, counts: np.ndarray, max_steps: int,
                    out: np.ndarray) -> None:
    """The bound on P(T <= t), t = 0..max_steps, into `out`. `mass` holds the prior's positive
    masses in descending order, `distance[i]` the exact-move distance of mass i's cell from
    the launch, `counts` N(t) up to max_steps or up to a step by which every cell is in reach
    and countable (the cap is 1 from there on)."""
    cells = mass.shape[0]
    out[0] = 0.0
    reached = False
    for t in range(1, max_steps + 1):
        if reached or t >= counts.shape[0]:
            out[t] = 1.0
            continue
        total = 0.0
        taken = 0
        for i in range(cells):
            if taken >= counts[t]:
                break
            if distance[i] <= t:
                total += mass[i]
                taken += 1
        if taken == cells:
            reached = True  # every cell counted: 1, whatever the rounding of the masses' sum
            total = 1.0
        out[t] = min(1.0, total)
    # P(T <= t) never falls as t grows: a later cap holds for every earlier t.
    for t in range(max_steps - 1, -1, -1):
        out[t] = min(out[t], out[t + 1])


# --- public ----------------------------------------------------------------------------------


def _cell_coordinate(start: Mapping[str, int], key: str, low: int, high: int) -> int:
    value = start[key]
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"start.{key}: {value!r} is not an integer")
    if not low <= value <= high:
        raise ValueError(f"start.{key}: {value} is outside [{low}, {high}]")
    return int(value)


def coverage_success_bound(model: ModelConfig, start: Mapping[str, int]) -> np.ndarray:
    """Upper bounds on P(found by step t), t = 0..max_steps, that hold for every policy of
    the field model with a static target drawn from its prior (as the episodes draw it:
    not under the launch cell at level 1), launched from `start` ({"x", "y", "z"}).

    The bound is that of relaxation R (exact moves, a perfect detector; see the module's
    docstring for why no real policy can do better than R, and how P(T <= t) is bounded
    for R by counting the cells a path of t steps can make findable)."""
    if model.variant != "field":
        raise ValueError("variant: the coverage bound is defined for the field variant")
    if model.p_target_move != 0.0:
        raise ValueError("p_target_move: the coverage bound needs a static target "
                         f"(got {model.p_target_move})")
    if not isinstance(start, Mapping) or any(key not in start for key in ("x", "y", "z")):
        raise ValueError("start: expected a cell {'x', 'y', 'z'}")
    n = model.n
    x, y, z0 = (_cell_coordinate(start, key, low, high)
                for key, low, high in (("x", 0, n - 1), ("y", 0, n - 1), ("z", 1, model.n_levels)))
    problem = SearchProblem(model)
    belief = problem.start_belief(problem.where_of(Observation(x=x, y=y, z=z0)))
    cells = np.flatnonzero(belief > 0.0)
    order = cells[np.argsort(-belief[cells], kind="mergesort")]
    distance = (np.abs(order % n - x) + np.abs(order // n - y) + (z0 - 1)).astype(np.int64)
    # N(t) >= t - (z0 - 1) (descend, then fly at level 1), so by step `latest` every cell is
    # in reach and countable; N(t) grows faster with levels, so a shorter horizon, doubled
    # until it holds, usually suffices.
    latest = min(model.max_steps, max(int(distance.max()), len(order) + z0 - 1))
    horizon = min(latest, max(64, int(distance.max())))
    while True:
        counts = findable_counts(model.n_levels, z0, horizon)
        if horizon == latest or counts[horizon] >= len(order):
            break
        horizon = min(latest, 2 * horizon)
    out = np.empty(model.max_steps + 1)
    coverage_kernel(np.ascontiguousarray(belief[order]), distance, counts, model.max_steps, out)
    return out


def coverage_bound_steps(model: ModelConfig, start: Mapping[str, int]) -> float:
    """A lower bound on every policy's mean steps (unfound episodes counted at max_steps)
    for a static target: sum over t < max_steps of (1 - `coverage_success_bound`[t])."""
    success = coverage_success_bound(model, start)
    return float(np.sum(1.0 - success[:-1]))
