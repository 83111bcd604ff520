"""The coverage bound against the exact optimum of its relaxation, a brute-force count of the
findable cells, hand-worked cases, real policies, and bad input."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from planner._numba import make_rng
from planner.config import ModelConfig, Observation, PlannerConfig
from planner.field_baselines import oracle_mean_steps
from planner.field_bounds import coverage_bound_steps, coverage_success_bound, findable_counts
from planner.models import model_step, search_encode
from planner.policy import make_policy
from planner.problem import SearchProblem
from research.episodes import run_episode

MOVES = ((0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0), (0, 0, 1), (0, 0, -1))


def _field(n: int, levels: int, **extra: object) -> ModelConfig:
    return ModelConfig(variant="field", n=n, levels=levels, p_move=extra.pop("p_move", 0.9),
                       obs_accuracy=extra.pop("obs_accuracy", 0.85), **extra)


def _start_belief(model: ModelConfig, start: dict[str, int]) -> np.ndarray:
    problem = SearchProblem(model)
    return problem.start_belief(problem.where_of(Observation(**start)))


def relaxation_optimum(model: ModelConfig, start: dict[str, int]) -> float:
    """The exact optimal E[min(T, max_steps)] of relaxation R (exact moves, a perfect
    detector, a static target drawn as the episodes draw it), by dynamic programming over
    (steps left, drone cell, the set of cells the target may still be in)."""
    n, levels = model.n, model.n_levels
    weights = [float(w) for w in _start_belief(model, start)]

    @cache
    def mass(mask: int) -> float:
        return sum(weights[c] for c in range(n * n) if mask >> c & 1)

    def footprint(x: int, y: int, z: int) -> int:
        mask = 0
        for cy in range(max(0, y - z + 1), min(n, y + z)):
            for cx in range(max(0, x - z + 1), min(n, x + z)):
                mask |= 1 << (cy * n + cx)
        return mask

    @cache
    def value(left: int, x: int, y: int, z: int, mask: int) -> float:
        if left == 0 or mask == 0:
            return 0.0
        total = mass(mask)
        best = np.inf
        for dx, dy, dz in MOVES:
            nx, ny, nz = x + dx, y + dy, z + dz
            if not (0 <= nx < n and 0 <= ny < n and 1 <= nz <= levels):
                nx, ny, nz = x, y, z  # a move against a bound stays
            rest = mask & ~(1 << (ny * n + nx)) if nz == 1 else mask
            best = min(best, 1.0 + mass(rest) / total * value(left - 1, nx, ny, nz, rest))
        seen = mask & footprint(x, y, z)
        unseen = mask & ~seen
        look = 1.0 + (mass(seen) * value(left - 1, x, y, z, seen)
                      + mass(unseen) * value(left - 1, x, y, z, unseen)) / total
        return min(best, look)

    support = sum(1 << c for c in range(n * n) if weights[c] > 0.0)
    return value(model.max_steps, start["x"], start["y"], start["z"], support)


# Tightness on these cases (the bound / R's exact optimum): 0.62 to 0.98, median 0.66; on
# fields this small the bound is mostly the distance cap, near the oracle with exact moves.
RELAXATION_CASES = [(3, 2, 10), (4, 2, 9), (3, 3, 10)]


@pytest.mark.parametrize(("n", "levels", "max_steps"), RELAXATION_CASES)
def test_the_bound_is_below_the_exact_optimum_of_its_relaxation(n: int, levels: int,
                                                                  max_steps: int) -> None:
    generator = np.random.default_rng(n * 10 + levels)
    for _ in range(4):
        weights = generator.exponential(size=n * n) * (generator.random(n * n) < 0.8)
        weights[generator.integers(n * n)] += 1.0
        start = {"x": int(generator.integers(n)), "y": int(generator.integers(n)),
                 "z": int(generator.integers(1, levels + 1))}
        model = _field(n, levels, prior=tuple(weights), max_steps=max_steps)
        bound = coverage_bound_steps(model, start)
        optimum = relaxation_optimum(model, start)
        assert bound <= optimum + 1e-9, (start, weights)
        # Sanity of the reference: the oracle with exact moves (it knows the target) needs
        # no more than R, and the bound is at least that oracle (its distance cap).
        exact_oracle = oracle_mean_steps(dataclasses.replace(model, p_move=1.0), start)
        assert exact_oracle <= optimum + 1e-9
        assert exact_oracle <= bound + 1e-9


def _most_findable(steps: int, levels: int, z0: int) -> int:
    """The most cells any path of R makes findable by step `steps` on an unbounded field
    (its looks all seeing nothing), by trying every sequence of actions."""
    best = 0

    def walk(done: int, x: int, y: int, z: int, found: frozenset) -> None:
        nonlocal best
        if done == steps:
            best = max(best, len(found))
            return
        step = done + 1
        seen = {(x + dx, y + dy) for dx in range(1 - z, z) for dy in range(1 - z, z)
                if step + (z - 1) + abs(dx) + abs(dy) <= steps}
        walk(step, x, y, z, found | seen)
        for dx, dy, dz in MOVES:
            if 1 <= z + dz <= levels:
                landed = {(x + dx, y + dy)} if z + dz == 1 else set()
                walk(step, x + dx, y + dy, z + dz, found | landed)

    walk(0, 0, 0, z0, frozenset())
    return best


@pytest.mark.parametrize(("levels", "z0", "steps"), [(1, 1, 6), (2, 1, 6), (2, 2, 6),
                                                     (3, 2, 6), (3, 3, 6)])
def test_the_count_of_findable_cells_is_at_least_any_paths(levels: int, z0: int,
                                                           steps: int) -> None:
    counts = findable_counts(levels, z0, steps)
    for t in range(steps + 1):
        assert counts[t] >= _most_findable(t, levels, z0), t


def test_all_the_mass_on_one_cell_costs_its_distance() -> None:
    # R flies straight there: (1, 2) at level 4 to (7, 6) is 6 + 4 across and 3 down.
    weights = [0.0] * 81
    weights[6 * 9 + 7] = 1.0
    model = _field(9, 4, prior=tuple(weights), max_steps=40)
    assert coverage_bound_steps(model, {"x": 1, "y": 2, "z": 4}) == pytest.approx(13.0)
    success = coverage_success_bound(model, {"x": 1, "y": 2, "z": 4})
    assert np.all(success[:13] == 0.0) and np.all(success[13:] == 1.0)
    # From level 1 next to it: one step.
    assert coverage_bound_steps(model, {"x": 7, "y": 5, "z": 1}) == pytest.approx(1.0)
    # A horizon shorter than the distance: every step is paid.
    short = dataclasses.replace(model, max_steps=10)
    assert coverage_bound_steps(short, {"x": 1, "y": 2, "z": 4}) == pytest.approx(10.0)


def test_the_success_bound_is_a_distribution_function() -> None:
    model = _field(21, 5, max_steps=300)
    success = coverage_success_bound(model, {"x": 10, "y": 10, "z": 5})
    assert success.shape == (301,)
    assert success[0] == 0.0 and success[-1] == 1.0
    assert np.all(np.diff(success) >= 0.0)
    assert coverage_bound_steps(model, {"x": 10, "y": 10, "z": 5}) == \
        pytest.approx(float(np.sum(1.0 - success[:-1])))


def _exact_mean_steps(model: ModelConfig, name: str, start: dict[str, int]) -> float:
    """A policy's exact mean steps where nothing is random (exact moves, one level, so every
    look is exact): one flight per cell the target may be in."""
    belief = _start_belief(model, start)
    total = 0.0
    for cell in np.flatnonzero(belief > 0.0):
        policy = make_policy(model, name, start=start)
        problem = policy.problem
        state = search_encode(problem.ip, start["x"], start["y"], start["z"], int(cell % model.n),
                              int(cell // model.n))
        rng = make_rng(0, 0)
        steps = model.max_steps
        for step in range(model.max_steps):
            action = policy.act().action
            state, observation, _, done = model_step(problem.ip, problem.fp, state, action, rng)
            if done:
                steps = step + 1
                break
            policy.update_encoded(action, observation)
        total += belief[cell] * steps
    return total


def test_one_level_with_exact_moves_the_lawnmower_meets_the_bound() -> None:
    # Uniform over the 48 cells other than the launch corner: by step t at most t of them
    # are flown over, so P(T <= t) <= t / 48 and the bound is sum over t < 48 of
    # (1 - t / 48) = 24.5, the mean of a sweep that flies over a new cell every step.
    model = _field(7, 1, p_move=1.0, max_steps=100)
    start = {"x": 0, "y": 0, "z": 1}
    assert coverage_bound_steps(model, start) == pytest.approx(24.5)
    assert _exact_mean_steps(model, "lawnmower", start) == pytest.approx(24.5)


@pytest.mark.parametrize("name", ["prior-greedy", "pos-greedy"])
def test_a_deterministic_flight_is_never_better_than_the_bound(name: str) -> None:
    weights = np.ones(49)
    weights[[3, 10, 40, 41]] = 8.0
    model = _field(7, 1, p_move=1.0, prior=tuple(weights), max_steps=100)
    start = {"x": 3, "y": 3, "z": 1}
    assert _exact_mean_steps(model, name, start) >= coverage_bound_steps(model, start) - 1e-9


@pytest.mark.parametrize("name", ["prior-greedy", "pos-greedy"])
def test_a_real_policy_is_never_better_than_the_bound(name: str) -> None:
    # With move and detector noise, by simulation: the mean less a statistical margin.
    model = _field(9, 2, p_move=0.95, obs_accuracy=0.9, max_steps=200)
    start = {"x": 0, "y": 0, "z": 1}
    planner = PlannerConfig(algorithm=name, time_ms=None, seed=6)
    steps = [run_episode(model, planner, index, start=start).steps for index in range(60)]
    bound = coverage_bound_steps(model, start)
    margin = 3.0 * np.std(steps) / np.sqrt(len(steps))
    assert np.mean(steps) >= bound - margin, (np.mean(steps), bound)


def test_bad_input_is_refused_by_name() -> None:
    model = _field(5, 3)
    with pytest.raises(ValueError, match="p_target_move"):
        coverage_bound_steps(dataclasses.replace(model, p_target_move=0.05),
                             {"x": 2, "y": 2, "z": 3})
    with pytest.raises(ValueError, match="variant"):
        coverage_success_bound(ModelConfig(variant="paper", n=5), {"x": 2, "y": 2, "z": 3})
    for start, field in (({"x": 5, "y": 2, "z": 3}, "x"), ({"x": 2, "y": -1, "z": 3}, "y"),
                         ({"x": 2, "y": 2, "z": 4}, "z"), ({"x": 2, "y": 2, "z": 0}, "z")):
        with pytest.raises(ValueError, match=f"start.{field}: .* is outside"):
            coverage_bound_steps(model, start)
    with pytest.raises(ValueError, match="start.x: .* not an integer"):
        coverage_bound_steps(model, {"x": 2.5, "y": 2, "z": 3})
    with pytest.raises(ValueError, match="start: expected a cell"):
        coverage_bound_steps(model, {"x": 2, "y": 2})
    # All the prior's weight under a launch at level 1: nothing to search for.
    weights = [0.0] * 25
    weights[12] = 1.0
    with pytest.raises(ValueError, match="start"):
        coverage_bound_steps(_field(5, 3, prior=tuple(weights)), {"x": 2, "y": 2, "z": 1})
