"""The field variant's macro-action planner: each fast kernel against a slow reference on random
inputs, the motion model, the flight budget, determinism and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.belief import ExactBelief, _predict_target_motion
from planner.config import DOWN, LOOK, ModelConfig, Observation, PlannerConfig
from planner.field_policy import FieldSearchPolicy
from planner.field_search import (
    VALUING_BATCH,
    FieldSearch,
    FieldSearchSettings,
    choose_candidates,
    coverage_tail_value,
    coverage_tile,
    footprint,
    footprint_lists,
    leaf_value,
    look_information,
    look_sweep_value,
    look_values,
    moved_weight,
    posterior_rect_mass,
    posterior_weight,
    rect_mass,
    repeated_look_values,
    step_toward,
    summed_area,
    sweep_tiles,
    zoom_looks,
)
from planner.models import detector_accuracy
from planner.policy import make_policy
from planner.problem import SearchProblem


def _random_belief(rng: np.random.Generator, n: int, zeros: int = 3) -> np.ndarray:
    b = rng.random(n * n) ** 3
    b[rng.choice(n * n, size=zeros, replace=False)] = 0.0
    return b / b.sum()


def _looks(rng: np.random.Generator, n: int, levels: int, count: int, cand=None):
    rects = np.zeros((2, 4), dtype=np.int64)
    f_in, f_out = np.ones(2), np.ones(2)
    for j in range(count):
        cx, cy, z = int(rng.integers(n)), int(rng.integers(n)), int(rng.integers(2, levels + 1))
        if cand is not None:
            cand[j] = (cx, cy, z)
        rects[j] = footprint(n, cx, cy, z)
        a = detector_accuracy(0.9, z)
        seen = bool(rng.integers(2))
        f_in[j], f_out[j] = (a, 1 - a) if seen else (1 - a, a)
    return rects, f_in, f_out


def _explicit_posterior(belief, n, rects, f_in, f_out, count) -> np.ndarray:
    y, x = np.divmod(np.arange(n * n), n)
    post = belief.copy()
    for j in range(count):
        inside = (rects[j, 0] <= x) & (x <= rects[j, 1]) & (rects[j, 2] <= y) & (y <= rects[j, 3])
        post *= np.where(inside, f_in[j], f_out[j])
    return post


def _classes(n, rects, count) -> np.ndarray:
    y, x = np.divmod(np.arange(n * n), n)
    bits = np.zeros(n * n, dtype=np.int64)
    for j in range(count):
        inside = (rects[j, 0] <= x) & (x <= rects[j, 1]) & (rects[j, 2] <= y) & (y <= rects[j, 3])
        bits |= inside.astype(np.int64) << j
    return bits


def _slow_worth(t, log_gamma, remaining, budget):
    if t > remaining:
        return 0.0
    return (remaining - t) / remaining if budget else math.exp(log_gamma * t)


def _slow_leaf(post, n, x, y, z, t0, cells, sweep, move_cost, log_gamma, remaining, p, r_found,
               root=None, rects=None, count=0, coverage=None, budget=False):
    """The leaf value from an explicit normalised posterior: top cells, greedy tour, motion by
    the filter's own prediction kernel, then the sweep over the rest (footprint classes as
    uniform blocks, the cells outside every footprint in the root's order); with `coverage`
    (level, accuracy, localise), the better of that sweep and a look sweep over the tiles of
    the mass the tour leaves; `budget`: a find is worth the share of the budget left."""
    top = [int(c) for c in np.argsort(-post)[:cells] if post[c] > 0]
    elapsed = t0 + move_cost * (z - 1)
    cx, cy = x, y
    value = 0.0
    left = sorted(top)  # the tour's ties go to the lower cell
    while left:
        scores = [post[c] * math.exp(log_gamma * move_cost * (abs(c % n - cx) + abs(c // n - cy)))
                  for c in left]
        c = left.pop(int(np.argmax(scores)))
        elapsed += move_cost * (abs(c % n - cx) + abs(c // n - cy))
        cx, cy = c % n, c // n
        if elapsed > remaining:
            continue
        w = post[c]
        if p > 0:
            moved = post.copy()
            _predict_target_motion(n, 1 - (1 - p) ** elapsed, moved, np.empty_like(moved))
            w = moved[c]
        value += w * _slow_worth(elapsed, log_gamma, remaining, budget)
    tour_end = (value, elapsed, cx, cy)
    found = sum(post[c] for c in top)
    root = post if root is None else root
    bits = _classes(n, rects, count) if count else np.zeros(n * n, dtype=np.int64)
    in_tour = np.zeros(n * n, dtype=bool)
    in_tour[top] = True
    mass = [post[(bits == k) & ~in_tour].sum() for k in range(4)]
    size = [int(((bits == k) & ~in_tour).sum()) for k in range(4)]
    outside = [int(c) for c in np.argsort(-root, kind="stable")
               if root[c] > 0 and bits[c] == 0 and not in_tour[c]]
    for _ in range(sweep):
        w_out = post[outside[0]] if outside else -1.0
        densities = [mass[k] / size[k] if size[k] > 0 else -1.0 for k in (1, 2, 3)]
        block = int(np.argmax(densities)) + 1
        if w_out <= 0 and densities[block - 1] <= 0:
            break
        if w_out >= densities[block - 1]:
            w = w_out
            outside.pop(0)
        else:
            w = densities[block - 1]
            mass[block] -= w
            size[block] -= 1
        elapsed += move_cost
        found += w
        value += w * _slow_worth(elapsed, log_gamma, remaining, budget)
    value += max(1 - found, 0.0) * _slow_worth(elapsed + n, log_gamma, remaining, budget)
    if coverage is not None:
        level, accuracy, localise = coverage
        left = post.copy()
        left[top] = 0.0
        tiles = [tuple(int(v) for v in t) for t in sweep_tiles(n, level)]
        value_at, elapsed_at, x_at, y_at = tour_end
        value = max(value, value_at + _slow_look_sweep(
            left, n, x_at, y_at, 1, elapsed_at, level, accuracy, tiles, localise, 18.0,
            move_cost, log_gamma, remaining, 1.0, budget))
    return r_found * value


def test_summed_area_masses_match_sums_on_random_rectangles() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        n = int(rng.integers(3, 12))
        b = _random_belief(rng, n)
        sat = np.zeros((n + 1) ** 2)
        summed_area(b, n, sat)
        grid = b.reshape(n, n)
        for _ in range(10):
            x_lo, x_hi = sorted(rng.integers(0, n, 2))
            y_lo, y_hi = sorted(rng.integers(0, n, 2))
            expected = grid[y_lo:y_hi + 1, x_lo:x_hi + 1].sum()
            assert rect_mass(sat, n, x_lo, x_hi, y_lo, y_hi) == pytest.approx(expected, abs=1e-12)
        assert rect_mass(sat, n, 3, 2, 0, n - 1) == 0.0


def test_posterior_weights_are_bayes_with_the_look_likelihoods() -> None:
    rng = np.random.default_rng(2)
    problem = SearchProblem(ModelConfig(variant="field", n=9, levels=4, obs_accuracy=0.9))
    for _ in range(10):
        b = _random_belief(rng, 9)
        # One look through the filter itself, at a random cell and level.
        cx, cy, z = int(rng.integers(9)), int(rng.integers(9)), int(rng.integers(2, 5))
        seen = bool(rng.integers(2))
        belief = ExactBelief(problem, ((z - 1) * 9 + cy) * 9 + cx, b)
        belief.update(LOOK, 4 * belief.where + (2 if seen else 1))
        rects = np.zeros((2, 4), dtype=np.int64)
        rects[0] = footprint(9, cx, cy, z)
        a = detector_accuracy(0.9, z)
        f_in = np.array([a if seen else 1 - a, 1.0])
        f_out = np.array([1 - a if seen else a, 1.0])
        weights = np.array([posterior_weight(b, 9, c, 1, rects, f_in, f_out) for c in range(81)])
        np.testing.assert_allclose(weights / weights.sum(), belief.probabilities, atol=1e-12)


def test_moved_weight_matches_the_filters_motion_prediction() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        n = int(rng.integers(3, 10))
        b = _random_belief(rng, n)
        rects, f_in, f_out = _looks(rng, n, 4, 2)
        post = _explicit_posterior(b, n, rects, f_in, f_out, 2)
        p = float(rng.random())
        moved = post.copy()
        _predict_target_motion(n, p, moved, np.empty_like(moved))
        fast = [moved_weight(b, n, c, 2, rects, f_in, f_out, p) for c in range(n * n)]
        np.testing.assert_allclose(fast, moved, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("motion", [0.0, 0.05])
def test_leaf_value_matches_the_slow_tour_on_random_posteriors(motion: float) -> None:
    rng = np.random.default_rng(4)
    stamp, tokens = np.zeros(144, dtype=np.int64), np.zeros(1, dtype=np.int64)
    for trial in range(40):
        n = int(rng.integers(4, 12))
        b = _random_belief(rng, n)
        looks = trial % 3
        cand = np.zeros((2, 3), dtype=np.int64)
        rects, f_in, f_out = _looks(rng, n, 4, looks, cand)
        lists, lengths = np.zeros((2, 49), dtype=np.int64), np.zeros(2, dtype=np.int64)
        footprint_lists(b, n, cand, looks, lists, lengths)
        ids = np.array([0, 1], dtype=np.int64)
        post = _explicit_posterior(b, n, rects, f_in, f_out, looks)
        z_norm = post.sum()
        order = np.argsort(-b, kind="stable")[: np.count_nonzero(b)].astype(np.int64)
        cells = int(rng.integers(1, 12))
        sweep = int(rng.integers(0, n * n))
        x, y, z = int(rng.integers(n)), int(rng.integers(n)), int(rng.integers(1, 4))
        t0 = float(rng.integers(0, 5))
        remaining = float(rng.integers(5, 60))
        args = (x, y, z, t0, cells, sweep, 1.2, math.log(0.95), remaining, motion, 10.0)
        sat = np.zeros((n + 1) ** 2)
        summed_area(b, n, sat)
        fast = leaf_value(b, order, sat, n, looks, rects, f_in, f_out, 1 / z_norm, *args,
                          np.empty(cells, dtype=np.int64), np.empty(cells),
                          np.empty(1, dtype=np.int64), stamp, tokens, ids, lists, lengths)
        slow = _slow_leaf(post / z_norm, n, *args, root=b, rects=rects, count=looks)
        assert fast == pytest.approx(slow, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("budget", [False, True])
@pytest.mark.parametrize("level", [0, 2, 3])
def test_leaf_value_with_a_look_coverage_matches_the_slow_leaf(level: int, budget: bool) -> None:
    rng = np.random.default_rng(31 + level)
    stamp, tokens = np.zeros(196, dtype=np.int64), np.zeros(1, dtype=np.int64)
    for trial in range(30):
        n = int(rng.integers(4, 14))
        b = _random_belief(rng, n)
        looks = trial % 3
        cand = np.zeros((2, 3), dtype=np.int64)
        rects, f_in, f_out = _looks(rng, n, 4, looks, cand)
        lists, lengths = np.zeros((2, 49), dtype=np.int64), np.zeros(2, dtype=np.int64)
        footprint_lists(b, n, cand, looks, lists, lengths)
        ids = np.array([0, 1], dtype=np.int64)
        post = _explicit_posterior(b, n, rects, f_in, f_out, looks)
        z_norm = post.sum()
        order = np.argsort(-b, kind="stable")[: np.count_nonzero(b)].astype(np.int64)
        cells = int(rng.integers(1, 12))
        sweep = int(rng.integers(0, n * n))
        x, y, z = int(rng.integers(n)), int(rng.integers(n)), int(rng.integers(1, 4))
        t0 = float(rng.integers(0, 5))
        remaining = float(rng.integers(5, 120))
        args = (x, y, z, t0, cells, sweep, 1.2, math.log(0.95), remaining, 0.0, 10.0)
        sat = np.zeros((n + 1) ** 2)
        summed_area(b, n, sat)
        accuracy = detector_accuracy(0.9, level) if level else 1.0
        fast = leaf_value(b, order, sat, n, looks, rects, f_in, f_out, 1 / z_norm, *args,
                          np.empty(cells, dtype=np.int64), np.empty(cells),
                          np.empty(1, dtype=np.int64), stamp, tokens, ids, lists, lengths,
                          level, accuracy, 6.5, budget)
        slow = _slow_leaf(post / z_norm, n, *args, root=b, rects=rects, count=looks,
                          coverage=(level, accuracy, 6.5) if level else None, budget=budget)
        assert fast == pytest.approx(slow, rel=1e-9, abs=1e-12)


def test_the_coverage_beats_the_level_one_sweep_on_a_wide_flat_field() -> None:
    # A flat 30x30 field: after a one-cell tour, looks at level 5 (81 cells each) find the
    # mass far sooner than a level-1 sweep of a cell per move, so the leaf takes them.
    n = 30
    b = np.full(n * n, 1.0 / (n * n))
    sat = np.zeros((n + 1) ** 2)
    summed_area(b, n, sat)
    order = np.argsort(-b, kind="stable").astype(np.int64)
    scratch = (np.empty(1, dtype=np.int64), np.empty(1), np.empty(1, dtype=np.int64),
               np.zeros(n * n, dtype=np.int64), np.zeros(1, dtype=np.int64),
               np.zeros(2, dtype=np.int64), np.zeros((1, 1), dtype=np.int64),
               np.zeros(1, dtype=np.int64))
    rects, ones = np.zeros((2, 4), dtype=np.int64), np.ones(2)
    args = (15, 15, 1, 0.0, 1, 200, 1.1, math.log(0.95), 300.0, 0.0, 1.0)
    plain = leaf_value(b, order, sat, n, 0, rects, ones, ones, 1.0, *args, *scratch)
    covered = leaf_value(b, order, sat, n, 0, rects, ones, ones, 1.0, *args, *scratch,
                         5, detector_accuracy(0.9, 5), 10.0, False)
    assert covered > 1.5 * plain
    # The tail alone, from the drone's cell: every tile is looked at, each find worth less.
    mass = np.full(16, 1.0 / 16)
    tail = coverage_tail_value(mass, n, 5, 15, 15, 1, 0.0, detector_accuracy(0.9, 5), 10.0,
                               18.0, 1.1, math.log(0.95), 300.0)
    assert (mass == 0.0).all()
    assert 0.0 < tail < detector_accuracy(0.9, 5) * 0.95 ** (1.1 * 4 + 1 + 10.0)


def test_coverage_tiles_are_the_sweep_tiles() -> None:
    for n in (5, 7, 21, 41):
        for level in (2, 3, 5, 6):
            tiles = sweep_tiles(n, level)
            assert [tuple(coverage_tile(n, level, i)) for i in range(len(tiles))] == \
                [tuple(int(v) for v in t) for t in tiles]


def test_a_look_that_tells_nothing_leaves_the_leaf_value_unchanged_on_flat_rings() -> None:
    # A prior's rings are flat: many cells tie. The tour must not depend on the order in
    # which its cells were gathered (a look's footprint is gathered first), or a look with
    # no information is valued above no look and the drone looks at one spot for ever.
    n = 21
    b = np.full(n * n, 1e-4)
    b[[y * n + x for y in range(11, 15) for x in range(0, 7)]] = 1.0
    b[9 * n + 9: 9 * n + 12] = 1e-14  # the look's footprint, already searched
    b /= b.sum()
    order = np.argsort(-b, kind="stable").astype(np.int64)
    sat = np.zeros((n + 1) ** 2)
    summed_area(b, n, sat)
    cand = np.array([[10, 10, 2], [10, 10, 2]], dtype=np.int64)
    lists, lengths = np.zeros((2, 9), dtype=np.int64), np.zeros(2, dtype=np.int64)
    footprint_lists(b, n, cand, 1, lists, lengths)
    stamp, tokens = np.zeros(n * n, dtype=np.int64), np.zeros(1, dtype=np.int64)
    rects = np.zeros((2, 4), dtype=np.int64)
    rects[0] = footprint(n, 10, 10, 2)
    ones = np.ones(2)
    values = []
    for looks in (0, 1):
        values.append(leaf_value(b, order, sat, n, looks, rects, ones, ones, 1.0, 10, 10, 2, 0.0,
                                 16, 256, 1.2, math.log(0.95), 300.0, 0.0, 10.0,
                                 np.empty(16, dtype=np.int64), np.empty(16),
                                 np.empty(1, dtype=np.int64), stamp, tokens,
                                 np.zeros(2, dtype=np.int64), lists, lengths))
    assert values[1] == pytest.approx(values[0], rel=1e-12)


def _slow_look_value(b, n, cand, u, x0, y0, z0, depth, cells, sweep, move_cost, log_gamma,
                     remaining, p, acc):
    """Expectimax over explicit posteriors: a look's outcomes, then the better of the leaf and
    the best next look, to `depth` looks."""
    def leaf(post, made, pos, t):
        rects = np.zeros((2, 4), dtype=np.int64)
        for j, r in enumerate(made):
            rects[j] = r
        return _slow_leaf(post, n, *pos, t, cells, sweep, move_cost, log_gamma, remaining, p,
                          10.0, root=b, rects=rects, count=len(made))

    def look(post, made, v, pos, t, depth_left, floor):
        cx, cy, cz = (int(c) for c in cand[v])
        t2 = t + move_cost * (abs(cx - pos[0]) + abs(cy - pos[1]) + abs(cz - pos[2])) + 1
        if t2 > remaining:
            return floor
        r = footprint(n, cx, cy, cz)
        yy, xx = np.divmod(np.arange(n * n), n)
        inside = (r[0] <= xx) & (xx <= r[1]) & (r[2] <= yy) & (yy <= r[3])
        a = acc[cz]
        value = 0.0
        for seen in (False, True):
            joint = post * np.where(inside, a if seen else 1 - a, 1 - a if seen else a)
            z = joint.sum()
            if z <= 0:
                continue
            posterior = joint / z
            best = leaf(posterior, made + [r], (cx, cy, cz), t2)
            if depth_left > 0:
                for w in range(len(cand)):
                    best = max(best, look(posterior, made + [r], w, (cx, cy, cz), t2,
                                          depth_left - 1, -1.0))
            value += z * best
        return value

    return look(b, [], u, (x0, y0, z0), 0.0, depth - 1, 0.0)


@pytest.mark.parametrize(("depth", "motion"), [(1, 0.0), (2, 0.0), (2, 0.05)])
def test_look_values_match_a_slow_expectimax(depth: int, motion: float) -> None:
    rng = np.random.default_rng(5 + depth)
    n, levels = 7, 4
    acc = np.array([1.0] + [detector_accuracy(0.85, z) for z in range(1, levels + 1)])
    for _ in range(3):
        b = _random_belief(rng, n)
        sat = np.zeros((n + 1) ** 2)
        summed_area(b, n, sat)
        order = np.argsort(-b, kind="stable")[: np.count_nonzero(b)].astype(np.int64)
        cand = np.array([[int(rng.integers(n)), int(rng.integers(n)), int(rng.integers(2, levels + 1))]
                         for _ in range(4)], dtype=np.int64)
        x0, y0, z0 = int(rng.integers(n)), int(rng.integers(n)), int(rng.integers(1, levels + 1))
        out = np.zeros(4)
        leaves = np.zeros(1, dtype=np.int64)
        lists, lengths = np.zeros((4, 49), dtype=np.int64), np.zeros(4, dtype=np.int64)
        footprint_lists(b, n, cand, 4, lists, lengths)
        look_values(b, order, sat, n, cand, 4, np.arange(4, dtype=np.int64), acc, x0, y0, z0,
                    depth, 6, 30, 1.1, math.log(0.95), 40.0, motion, 10.0,
                    np.zeros(n * n, dtype=np.int64), np.zeros(1, dtype=np.int64), lists,
                    lengths, out, leaves)
        expected = [_slow_look_value(b, n, cand, u, x0, y0, z0, depth, 6, 30, 1.1,
                                     math.log(0.95), 40.0, motion, acc) for u in range(4)]
        np.testing.assert_allclose(out, expected, rtol=1e-9, atol=1e-12)
        assert leaves[0] == 8 if depth == 1 else leaves[0] > 8


def _slow_repeated_look_value(b, n, cand, u, x0, y0, z0, repeats, cells, sweep, move_cost,
                              log_gamma, remaining, p, acc, sweeps=(), zooms=()):
    """Looks from one cell, outcome by outcome on explicit posteriors (the filter's update of
    each look in turn): after each, the better of the leaf and one more look, to `repeats`;
    after a first look that saw the target, also each of the looks `zooms` (x, y, z), valued
    by its two outcomes' leaves."""
    cx, cy, cz = (int(c) for c in cand[u])
    t = move_cost * (abs(cx - x0) + abs(cy - y0) + abs(cz - z0)) + 1
    if t > remaining:
        return 0.0
    r = footprint(n, cx, cy, cz)
    rects = np.zeros((2, 4), dtype=np.int64)
    rects[0] = r
    yy, xx = np.divmod(np.arange(n * n), n)
    inside = (r[0] <= xx) & (xx <= r[1]) & (r[2] <= yy) & (yy <= r[3])
    a = acc[cz]

    def after_look(post, made, t):
        value = 0.0
        for seen in (False, True):
            joint = post * np.where(inside, a if seen else 1 - a, 1 - a if seen else a)
            z = joint.sum()
            if z <= 0:
                continue
            posterior = joint / z
            best = _slow_leaf(posterior, n, cx, cy, cz, t, cells, sweep, move_cost, log_gamma,
                              remaining, p, 10.0, root=b, rects=rects, count=1)
            for level, tiles, localise in sweeps:
                best = max(best, _slow_look_sweep(posterior, n, cx, cy, cz, t, level, acc[level],
                                                  tiles, localise, 3.0, move_cost, log_gamma,
                                                  remaining, 10.0))
            if made + 1 < repeats and t + 1 <= remaining:
                best = max(best, after_look(posterior, made + 1, t + 1))
            if made == 0 and seen:
                for zx, zy, zz in zooms:
                    best = max(best, zoom_value(posterior, zx, zy, zz, t))
            value += z * best
        return value

    def zoom_value(post, zx, zy, zz, t):
        t2 = t + move_cost * (abs(zx - cx) + abs(zy - cy) + abs(zz - cz)) + 1
        if t2 > remaining:
            return -1.0
        rects[1] = footprint(n, zx, zy, zz)
        q = rects[1]
        inner = (q[0] <= xx) & (xx <= q[1]) & (q[2] <= yy) & (yy <= q[3])
        value = 0.0
        for seen in (False, True):
            a2 = acc[zz]
            joint = post * np.where(inner, a2 if seen else 1 - a2, 1 - a2 if seen else a2)
            z = joint.sum()
            if z <= 0:
                continue
            value += z * _slow_leaf(joint / z, n, zx, zy, zz, t2, cells, sweep, move_cost,
                                    log_gamma, remaining, p, 10.0, root=b, rects=rects, count=2)
        return value

    return after_look(b, 0, t)


@pytest.mark.parametrize(("repeats", "motion", "sweeps"),
                         [(2, 0.0, 0), (4, 0.0, 0), (3, 0.05, 0), (1, 0.0, 2), (3, 0.05, 2)])
def test_repeated_looks_match_a_slow_expectimax(repeats: int, motion: float, sweeps: int) -> None:
    rng = np.random.default_rng(11 + repeats)
    n, levels = 7, 4
    acc = np.array([1.0] + [detector_accuracy(0.85, z) for z in range(1, levels + 1)])
    for _ in range(3):
        b = _random_belief(rng, n)
        sat = np.zeros((n + 1) ** 2)
        summed_area(b, n, sat)
        order = np.argsort(-b, kind="stable")[: np.count_nonzero(b)].astype(np.int64)
        cand = np.array([[int(rng.integers(n)), int(rng.integers(n)), int(rng.integers(2, levels + 1))]
                         for _ in range(4)], dtype=np.int64)
        x0, y0, z0 = int(rng.integers(n)), int(rng.integers(n)), int(rng.integers(1, levels + 1))
        lists, lengths = np.zeros((4, 49), dtype=np.int64), np.zeros(4, dtype=np.int64)
        footprint_lists(b, n, cand, 4, lists, lengths)
        remaining = 25.0
        kernel_args = (6, 30, 1.1, math.log(0.95), remaining, motion, 10.0,
                       np.zeros(n * n, dtype=np.int64), np.zeros(1, dtype=np.int64), lists, lengths)
        levels_swept = [4, 3][:sweeps]
        tiles = [sweep_tiles(n, level) for level in levels_swept]
        sweep_args = (np.zeros((sweeps, max((len(t) for t in tiles), default=1), 6), dtype=np.int64),
                      np.array([len(t) for t in tiles], dtype=np.int64),
                      np.array(levels_swept, dtype=np.int64), np.full(sweeps, 6.0), 3.0)
        for j, t in enumerate(tiles):
            sweep_args[0][j, :len(t)] = t
        no_sweep = (np.zeros((0, 1, 6), dtype=np.int64), np.zeros(0, dtype=np.int64),
                    np.zeros(0, dtype=np.int64), np.zeros(0), 3.0)
        no_zoom = (np.zeros(4, dtype=np.int64), np.zeros(4, dtype=np.int64))
        out, leaves = np.zeros(4), np.zeros(1, dtype=np.int64)
        repeated_look_values(b, order, sat, n, cand, np.arange(4, dtype=np.int64), acc, x0, y0, z0, repeats, *kernel_args,
                             *sweep_args, *no_zoom, out, leaves)
        slow_sweeps = [(level, [tuple(int(v) for v in row) for row in t], 6.0)
                       for level, t in zip(levels_swept, tiles, strict=True)]
        expected = [_slow_repeated_look_value(b, n, cand, u, x0, y0, z0, repeats, 6, 30, 1.1,
                                              math.log(0.95), remaining, motion, acc, slow_sweeps)
                    for u in range(4)]
        np.testing.assert_allclose(out, expected, rtol=1e-9, atol=1e-12)
        assert leaves[0] <= 4 * sum(k + 1 for k in range(1, repeats + 1))
        # One look from a cell is the one-look expectimax.
        single, depth_one = np.zeros(4), np.zeros(4)
        repeated_look_values(b, order, sat, n, cand, np.arange(4, dtype=np.int64), acc, x0, y0, z0, 1, *kernel_args,
                             *no_sweep, *no_zoom, single, np.zeros(1, dtype=np.int64))
        look_values(b, order, sat, n, cand, 4, np.arange(4, dtype=np.int64), acc, x0, y0, z0, 1,
                    *kernel_args[:9], kernel_args[9], kernel_args[10], depth_one,
                    np.zeros(1, dtype=np.int64))
        np.testing.assert_allclose(single, depth_one, rtol=1e-12)
        assert (out >= single - 1e-12).all()


@pytest.mark.parametrize(("repeats", "motion"), [(1, 0.0), (3, 0.0), (2, 0.05)])
def test_zoom_looks_match_a_slow_expectimax(repeats: int, motion: float) -> None:
    rng = np.random.default_rng(31 + repeats)
    n, levels = 9, 4
    acc = np.array([1.0] + [detector_accuracy(0.85, z) for z in range(1, levels + 1)])
    for _ in range(3):
        b = _random_belief(rng, n)
        sat = np.zeros((n + 1) ** 2)
        summed_area(b, n, sat)
        order = np.argsort(-b, kind="stable")[: np.count_nonzero(b)].astype(np.int64)
        cand = [(int(rng.integers(n)), int(rng.integers(n)), int(rng.integers(2, levels + 1)))
                for _ in range(4)]
        zooms = [zoom_looks(n, *c, 2) for c in cand]
        rows = np.array(cand + [look for z in zooms for look in z], dtype=np.int64)
        lo = np.cumsum([0] + [len(z) for z in zooms])[:4] + 4
        hi = lo + [len(z) for z in zooms]
        x0, y0, z0 = int(rng.integers(n)), int(rng.integers(n)), int(rng.integers(1, levels + 1))
        lists = np.zeros((len(rows), 49), dtype=np.int64)
        lengths = np.zeros(len(rows), dtype=np.int64)
        footprint_lists(b, n, rows, len(rows), lists, lengths)
        remaining = 30.0
        kernel_args = (6, 30, 1.1, math.log(0.95), remaining, motion, 10.0,
                       np.zeros(n * n, dtype=np.int64), np.zeros(1, dtype=np.int64), lists, lengths)
        no_sweep = (np.zeros((0, 1, 6), dtype=np.int64), np.zeros(0, dtype=np.int64),
                    np.zeros(0, dtype=np.int64), np.zeros(0), 3.0)
        out, plain = np.zeros(4), np.zeros(4)
        repeated_look_values(b, order, sat, n, rows, np.arange(4, dtype=np.int64), acc, x0, y0, z0, repeats, *kernel_args,
                             *no_sweep, lo.astype(np.int64), hi.astype(np.int64), out,
                             np.zeros(1, dtype=np.int64))
        expected = [_slow_repeated_look_value(b, n, rows, u, x0, y0, z0, repeats, 6, 30, 1.1,
                                              math.log(0.95), remaining, motion, acc,
                                              zooms=zooms[u]) for u in range(4)]
        np.testing.assert_allclose(out, expected, rtol=1e-9, atol=1e-12)
        repeated_look_values(b, order, sat, n, rows, np.arange(4, dtype=np.int64), acc, x0, y0, z0, repeats, *kernel_args,
                             *no_sweep, lo.astype(np.int64), lo.astype(np.int64), plain,
                             np.zeros(1, dtype=np.int64))
        assert (out >= plain - 1e-12).all()
        # The zoom is an option after a sighting from z >= 3: some value rises, none at z = 2.
        assert any(out[u] > plain[u] + 1e-9 for u in range(4) if cand[u][2] >= 3) \
            or all(c[2] == 2 for c in cand)
        assert all(out[u] == plain[u] for u in range(4) if cand[u][2] == 2)


def test_zoom_looks_cover_the_footprint_from_lower_levels() -> None:
    n = 41
    for cx, cy, z in ((20, 20, 6), (20, 20, 4), (2, 39, 5), (0, 0, 3)):
        looks = zoom_looks(n, cx, cy, z, 2)
        assert {level for _, _, level in looks} == set(range(max(2, z - 2), z))
        upper = footprint(n, cx, cy, z)
        for level in range(max(2, z - 2), z):
            covered = set()
            for x, y, zz in looks:
                if zz != level:
                    continue
                x_lo, x_hi, y_lo, y_hi = footprint(n, x, y, zz)
                assert upper[0] <= x_lo and x_hi <= upper[1] and upper[2] <= y_lo and y_hi <= upper[3]
                covered |= {(i, j) for i in range(x_lo, x_hi + 1) for j in range(y_lo, y_hi + 1)}
            whole = {(i, j) for i in range(upper[0], upper[1] + 1)
                     for j in range(upper[2], upper[3] + 1)}
            # The four corners meet when the lower side is at least half the upper one.
            assert (covered == whole) == (2 * (2 * level - 1) >= 2 * z - 1 or level == z - 1)
    assert zoom_looks(n, 5, 5, 2, 2) == []
    assert zoom_looks(n, 5, 5, 6, 0) == []


def test_posterior_rectangle_masses_match_explicit_posteriors() -> None:
    rng = np.random.default_rng(21)
    for count in (0, 1, 2):
        for _ in range(5):
            n = int(rng.integers(4, 10))
            b = _random_belief(rng, n)
            sat = np.zeros((n + 1) ** 2)
            summed_area(b, n, sat)
            rects, f_in, f_out = _looks(rng, n, 4, count)
            post = _explicit_posterior(b, n, rects, f_in, f_out, count)
            z = post.sum()
            grid = (post / z).reshape(n, n)
            for _ in range(10):
                x_lo, x_hi = sorted(int(v) for v in rng.integers(0, n, 2))
                y_lo, y_hi = sorted(int(v) for v in rng.integers(0, n, 2))
                assert posterior_rect_mass(sat, n, count, rects, f_in, f_out, 1.0 / z, x_lo, x_hi,
                                           y_lo, y_hi) == pytest.approx(
                    grid[y_lo:y_hi + 1, x_lo:x_hi + 1].sum(), abs=1e-12)


def test_sweep_tiles_partition_the_field_and_their_stops_cover_them() -> None:
    for n, level in ((21, 5), (41, 6), (41, 3), (7, 4), (81, 8)):
        tiles = sweep_tiles(n, level)
        cover = np.zeros((n, n), dtype=np.int64)
        for sx, sy, x_lo, x_hi, y_lo, y_hi in tiles:
            cover[y_lo:y_hi + 1, x_lo:x_hi + 1] += 1
            fx_lo, fx_hi, fy_lo, fy_hi = footprint(n, sx, sy, level)
            assert fx_lo <= x_lo and x_hi <= fx_hi and fy_lo <= y_lo and y_hi <= fy_hi
        assert (cover == 1).all()


def _slow_look_sweep(post, n, x, y, z, t0, level, accuracy, tiles, localise, false_alarm,
                     move_cost, log_gamma, remaining, r_found, budget=False):
    grid = post.reshape(n, n)
    mass = {i: grid[t[4]:t[5] + 1, t[2]:t[3] + 1].sum() for i, t in enumerate(tiles)}
    elapsed = t0 + move_cost * abs(level - z)
    cx, cy, value, seen = x, y, 0.0, 0.0
    while mass:
        left = [i for i in mass if mass[i] > 0]
        if not left:
            break
        scores = [mass[i] * math.exp(log_gamma * move_cost * (abs(tiles[i][0] - cx)
                                                              + abs(tiles[i][1] - cy)))
                  for i in left]
        i = left[int(np.argmax(scores))]
        elapsed += move_cost * (abs(tiles[i][0] - cx) + abs(tiles[i][1] - cy)) + 1
        cx, cy = tiles[i][0], tiles[i][1]
        value += mass[i] * accuracy * _slow_worth(elapsed + localise, log_gamma, remaining, budget)
        seen += mass.pop(i)
        elapsed += false_alarm * (1 - accuracy) * max(1 - seen, 0.0)
    return r_found * value


def test_look_sweep_value_matches_a_slow_sweep_on_random_posteriors() -> None:
    rng = np.random.default_rng(22)
    for count in (0, 1, 2):
        for _ in range(4):
            n, levels = int(rng.integers(6, 14)), 4
            b = _random_belief(rng, n)
            sat = np.zeros((n + 1) ** 2)
            summed_area(b, n, sat)
            rects, f_in, f_out = _looks(rng, n, levels, count)
            post = _explicit_posterior(b, n, rects, f_in, f_out, count)
            z = post.sum()
            level = int(rng.integers(2, levels + 1))
            tiles = sweep_tiles(n, level)
            x, y, zz = int(rng.integers(n)), int(rng.integers(n)), int(rng.integers(1, levels + 1))
            a = detector_accuracy(0.9, level)
            first = np.zeros(1, dtype=np.int64)
            for remaining in (15.0, 200.0):
                fast = look_sweep_value(sat, n, count, rects, f_in, f_out, 1.0 / z, x, y, zz, 2.0,
                                        level, a, tiles, len(tiles), 7.5, 3.0, 1.1,
                                        math.log(0.95), remaining, 10.0, np.zeros(len(tiles)),
                                        first)
                slow = _slow_look_sweep(post / z, n, x, y, zz, 2.0, level, a,
                                        [tuple(int(v) for v in t) for t in tiles], 7.5, 3.0, 1.1,
                                        math.log(0.95), remaining, 10.0)
                assert fast == pytest.approx(slow, rel=1e-9, abs=1e-12)
                assert 0 <= first[0] < len(tiles)


def test_candidates_are_the_most_informative_looks_one_per_neighbourhood() -> None:
    rng = np.random.default_rng(7)
    n, levels = 15, 4
    b = _random_belief(rng, n)
    sat = np.zeros((n + 1) ** 2)
    summed_area(b, n, sat)
    out = np.zeros((40, 3), dtype=np.int64)
    count = choose_candidates(sat, n, levels, 3, 4, 2, 0.9, math.log(0.95), 1.1, 12, out)
    cand = [tuple(int(v) for v in row) for row in out[:count]]

    def score(cx, cy, z):
        info = look_information(rect_mass(sat, n, *footprint(n, cx, cy, z)), detector_accuracy(0.9, z))
        return info * math.exp(math.log(0.95) * (1.1 * (abs(cx - 3) + abs(cy - 4) + abs(z - 2)) + 1))

    best = max(((cx, cy, z) for z in range(2, levels + 1) for cx in range(n) for cy in range(n)),
               key=lambda c: score(*c))
    assert cand[0] == best
    chosen = cand[:12]
    scores = [score(*c) for c in chosen]
    assert scores == sorted(scores, reverse=True)
    for i, (ax, ay, az) in enumerate(chosen):
        for bx, by, bz in chosen[:i]:
            assert az != bz or max(abs(ax - bx), abs(ay - by)) >= az - 1
    # The drone's own column, every level from 2.
    assert {(3, 4, z) for z in range(2, levels + 1)} <= set(cand)
    # Mutual information: zero for a certain footprint, the binary formula otherwise.
    assert look_information(1.0, 0.8) == 0.0 and look_information(0.0, 0.8) == 0.0
    h = lambda p: -(p * math.log(p) + (1 - p) * math.log(1 - p))  # noqa: E731
    assert look_information(0.3, 0.8) == pytest.approx(h(0.8 * 0.3 + 0.2 * 0.7) - h(0.8))
    # A lowest look level keeps every candidate at or above it, the own column included,
    # and the best of those levels first.
    count = choose_candidates(sat, n, levels, 3, 4, 2, 0.9, math.log(0.95), 1.1, 12, out, 3)
    high = [tuple(int(v) for v in row) for row in out[:count]]
    assert min(z for _, _, z in high) == 3
    assert (3, 4, 2) not in high and {(3, 4, 3), (3, 4, 4)} <= set(high)
    assert high[0] == max(((cx, cy, z) for z in range(3, levels + 1) for cx in range(n)
                           for cy in range(n)), key=lambda c: score(*c))


def test_step_toward_climbs_then_crosses_then_descends() -> None:
    assert step_toward(2, 2, 1, 5, 2, 3) == 4
    assert step_toward(2, 2, 3, 5, 3, 3) == 2
    assert step_toward(2, 2, 3, 2, 0, 3) == 1
    assert step_toward(2, 2, 3, 2, 2, 2) == DOWN
    assert step_toward(2, 2, 3, 2, 2, 3) == LOOK


def test_the_predicted_belief_spreads_with_a_walking_target() -> None:
    walking = SearchProblem(ModelConfig(variant="field", n=7, levels=3, p_target_move=0.2))
    prior = np.zeros(49)
    prior[24] = 1.0
    belief = ExactBelief(walking, (2 * 7 + 0) * 7 + 0, prior)
    belief.update(DOWN, 4 * ((1 * 7 + 0) * 7 + 0))
    assert belief.probabilities[24] == pytest.approx(0.8)
    assert belief.probabilities[[17, 23, 25, 31]] == pytest.approx([0.05] * 4)
    # And the plan prices the walk: a located target's cell is worth less later.
    b = prior.copy()
    order = np.array([24], dtype=np.int64)
    rects, ones = np.zeros((2, 4), dtype=np.int64), np.ones(2)
    sat = np.zeros(64)
    summed_area(b, 7, sat)
    scratch = (np.empty(4, dtype=np.int64), np.empty(4), np.empty(1, dtype=np.int64),
               np.zeros(49, dtype=np.int64), np.zeros(1, dtype=np.int64),
               np.zeros(2, dtype=np.int64), np.zeros((1, 1), dtype=np.int64),
               np.zeros(1, dtype=np.int64))
    args = (0, 0, 1, 0.0, 4, 10, 1.0, math.log(0.95), 100.0)
    static = leaf_value(b, order, sat, 7, 0, rects, ones, ones, 1.0, *args, 0.0, 10.0, *scratch)
    moving = leaf_value(b, order, sat, 7, 0, rects, ones, ones, 1.0, *args, 0.05, 10.0, *scratch)
    assert static == pytest.approx(10.0 * 0.95 ** 6)
    assert moving == pytest.approx(10.0 * 0.95 ** 6 * (1 - 0.05) ** 6)


def test_a_plan_past_the_flight_budget_is_worth_nothing() -> None:
    b = np.zeros(49)
    b[48] = 1.0
    order = np.array([48], dtype=np.int64)
    rects, ones = np.zeros((2, 4), dtype=np.int64), np.ones(2)
    sat = np.zeros(64)
    summed_area(b, 7, sat)
    scratch = (np.empty(4, dtype=np.int64), np.empty(4), np.empty(1, dtype=np.int64),
               np.zeros(49, dtype=np.int64), np.zeros(1, dtype=np.int64),
               np.zeros(2, dtype=np.int64), np.zeros((1, 1), dtype=np.int64),
               np.zeros(1, dtype=np.int64))
    far = leaf_value(b, order, sat, 7, 0, rects, ones, ones, 1.0, 0, 0, 1, 0.0, 4, 10, 1.0,
                     math.log(0.95), 11.0, 0.0, 10.0, *scratch)
    near = leaf_value(b, order, sat, 7, 0, rects, ones, ones, 1.0, 0, 0, 1, 0.0, 4, 10, 1.0,
                      math.log(0.95), 12.0, 0.0, 10.0, *scratch)
    assert far == 0.0 and near == pytest.approx(10.0 * 0.95 ** 12)


def _fly(algorithm_settings: FieldSearchSettings, seed: int, simulations: int) -> list[int]:
    model = ModelConfig(variant="field", n=11, levels=4, p_move=0.9, obs_accuracy=0.9,
                        max_steps=60, p_target_move=0.05)
    policy = FieldSearchPolicy(model, PlannerConfig(algorithm="field-search", time_ms=None,
                                                    simulations=simulations, seed=seed),
                               settings=algorithm_settings)
    problem = policy.problem
    from planner._numba import make_rng
    from planner.models import model_step

    rng = make_rng(seed, 99)
    state = int(problem.belief_states(policy._exact.probabilities, policy.where)[0][17])
    actions = []
    for _ in range(40):
        action = policy.act().action
        actions.append(action)
        state, o, _, done = model_step(problem.ip, problem.fp, state, action, rng)
        if done:
            break
        policy.update_encoded(action, int(o))
    return actions


def test_a_simulation_budget_gives_the_same_flight_twice() -> None:
    settings = FieldSearchSettings(candidates=8, tour_cells=8, depth=2)
    first = _fly(settings, 3, 400)
    assert first == _fly(settings, 3, 400)
    assert LOOK in first  # it uses the camera, not only the walk
    assert first != _fly(settings, 3, 20)  # the budget bounds the search: depth one only
    for repeated in (FieldSearchSettings(candidates=8, tour_cells=8),
                     FieldSearchSettings(candidates=8, tour_cells=8, sweep_levels=2),
                     FieldSearchSettings(candidates=8, tour_cells=8, zoom_levels=2)):
        flight = _fly(repeated, 3, 400)
        assert flight == _fly(repeated, 3, 400)
        assert LOOK in flight


def test_make_policy_builds_it_and_reports_its_memory() -> None:
    model = ModelConfig(variant="field", n=9, levels=3)
    policy = make_policy(model, "field-search", simulations=200, time_ms=None)
    decision = policy.act()
    assert 0 <= decision.action < 7
    assert 0 < decision.stats["simulations"] <= 200  # the repeats are cut to fit
    assert decision.stats["candidates"] * 5 > 200  # which they must be: 3 repeats are 9 leaves
    assert policy.memory_bytes > 0
    big = FieldSearch(SearchProblem(ModelConfig(variant="field", n=101, levels=8)))
    assert big.nbytes < 2 * 2**20


def test_bad_input_is_refused_naming_the_field() -> None:
    with pytest.raises(ValueError, match="variant"):
        make_policy(ModelConfig(variant="paper", n=7), "field-search")
    with pytest.raises(ValueError, match="candidates"):
        FieldSearchSettings(candidates=0)
    with pytest.raises(ValueError, match="depth"):
        FieldSearchSettings(depth=3)
    with pytest.raises(ValueError, match="planning_discount"):
        FieldSearchSettings(planning_discount=1.0)
    with pytest.raises(ValueError, match="repeats"):
        FieldSearchSettings(repeats=0)
    with pytest.raises(ValueError, match="sweep_levels"):
        FieldSearchSettings(sweep_levels=1, depth=2)
    with pytest.raises(ValueError, match="sweep_levels"):
        FieldSearchSettings(sweep_levels=-1)
    with pytest.raises(ValueError, match="lowest_look_level"):
        FieldSearchSettings(lowest_look_level=1)
    with pytest.raises(ValueError, match="coverage_level"):
        FieldSearchSettings(coverage_level=1)
    with pytest.raises(ValueError, match="budget_reward"):
        FieldSearchSettings(budget_reward=1)
    with pytest.raises(ValueError, match="budget_reward"):
        FieldSearchSettings(budget_reward=True, sweep_levels=1)
    search = FieldSearch(SearchProblem(ModelConfig(variant="field", n=5, levels=2)))
    with pytest.raises(ValueError, match="belief"):
        search.plan(np.ones(24), 0, 10, 100, None)
    with pytest.raises(ValueError, match="belief"):
        search.plan(np.zeros(25), 0, 10, 100, None)
    bad = np.ones(25)
    bad[3] = np.nan
    with pytest.raises(ValueError, match="belief"):
        search.plan(bad, 0, 10, 100, None)
    with pytest.raises(ValueError, match="steps_left"):
        search.plan(np.ones(25), 0, 0, 100, None)


def test_the_bench_measures_it_along_flown_searches() -> None:
    from research.bench import along_flights, ring_prior

    prior = np.asarray(ring_prior(15))
    assert prior.sum() == pytest.approx(1.0) and prior.argmax() != 7 * 15 + 7  # off-centre
    row = along_flights("field-search", 9, 3, 20.0, 6)
    assert row["algorithm"] == "field-search" and row["n"] == 9
    assert row["simulations_per_decision_p50"] > 0
    assert row["latency_p50_ms"] > 0 and row["memory_mb"] > 0


def test_after_a_sighting_the_zoom_looks_are_candidates() -> None:
    problem = SearchProblem(ModelConfig(variant="field", n=15, levels=5))
    belief = np.full(15 * 15, 1.0 / (15 * 15))
    where = problem.where_of(Observation(x=7, y=7, z=4))
    plain = FieldSearch(problem, FieldSearchSettings(candidates=12, zoom_levels=1))
    _, quiet = plain.plan(belief, where, 100, None, None, sighted=False)
    _, seen = plain.plan(belief, where, 100, None, None, sighted=True)
    looks = zoom_looks(15, 7, 7, 4, 1)
    rows = {tuple(int(v) for v in r) for r in plain._candidates[: seen["candidates"]]}
    assert set(looks) <= rows
    assert quiet["candidates"] < seen["candidates"] <= quiet["candidates"] + len(looks)
    off = FieldSearch(problem, FieldSearchSettings(candidates=12))
    assert off.plan(belief, where, 100, None, None, sighted=True)[1]["candidates"] == \
        quiet["candidates"]


def test_a_tempered_plan_is_the_plan_of_the_tempered_belief() -> None:
    problem = SearchProblem(ModelConfig(variant="field", n=15, levels=4))
    rng = np.random.default_rng(11)
    belief = _random_belief(rng, 15) ** 3  # a peaked belief, so that tempering changes it
    belief /= belief.sum()
    where = problem.where_of(Observation(x=2, y=12, z=4))
    tempered = FieldSearch(problem, FieldSearchSettings(candidates=24, planning_temper=0.5))
    plain = FieldSearch(problem, FieldSearchSettings(candidates=24, planning_temper=1.0))
    flat = np.sqrt(belief) / np.sqrt(belief).sum()
    action, stats = tempered.plan(belief, where, 100, None, None)
    same_action, same_stats = plain.plan(flat, where, 100, None, None)
    assert (action, stats["macro"]) == (same_action, same_stats["macro"])
    assert stats["value"] == pytest.approx(same_stats["value"], rel=1e-12)
    # The belief's own plan differs here: the tempering is not a no-op on this belief.
    assert FieldSearch(problem, FieldSearchSettings(candidates=24, planning_temper=1.0)).plan(
        belief, where, 100, None, None)[1]["macro"] != stats["macro"]
    with pytest.raises(ValueError, match="planning_temper"):
        FieldSearchSettings(planning_temper=0.0)
    with pytest.raises(ValueError, match="planning_temper"):
        FieldSearchSettings(planning_temper=1.5)


@pytest.mark.parametrize("temper_of", ["prior", "evidence"])
def test_a_part_tempered_plan_is_the_plan_of_that_part_flattened(temper_of: str) -> None:
    rng = np.random.default_rng(12)
    prior = _random_belief(rng, 15) ** 3
    prior /= prior.sum()
    problem = SearchProblem(ModelConfig(variant="field", n=15, levels=4, prior=prior.tolist()))
    # A belief that is not the prior: looks' evidence on top of it, say.
    evidence = np.ones(225)
    evidence[rng.choice(225, 40, replace=False)] = 9.0
    belief = problem.prior * evidence
    belief /= belief.sum()
    where = problem.where_of(Observation(x=2, y=12, z=4))
    settings = {"candidates": 24, "planning_temper": 0.5}
    tempered = FieldSearch(problem, FieldSearchSettings(**settings, temper_of=temper_of))
    plain = FieldSearch(problem, FieldSearchSettings(candidates=24, planning_temper=1.0))
    # The one part flattened, the other whole.
    seen = np.sqrt(problem.prior) * evidence if temper_of == "prior" else problem.prior * np.sqrt(evidence)
    seen /= seen.sum()
    action, stats = tempered.plan(belief, where, 100, None, None)
    same_action, same_stats = plain.plan(seen, where, 100, None, None)
    assert (action, stats["macro"]) == (same_action, same_stats["macro"])
    assert stats["value"] == pytest.approx(same_stats["value"], rel=1e-9)
    # Neither is the whole-belief temper, which flattens both.
    whole = FieldSearch(problem, FieldSearchSettings(**settings)).plan(belief, where, 100, None, None)[1]
    assert whole["value"] != pytest.approx(stats["value"], rel=1e-6)
    with pytest.raises(ValueError, match="temper_of"):
        FieldSearchSettings(temper_of="likelihood")


def test_a_temper_horizon_raises_the_power_to_one_as_the_budget_runs_out() -> None:
    problem = SearchProblem(ModelConfig(variant="field", n=15, levels=4))
    rng = np.random.default_rng(13)
    belief = _random_belief(rng, 15) ** 3
    belief /= belief.sum()
    where = problem.where_of(Observation(x=2, y=12, z=4))
    horizon = FieldSearch(problem, FieldSearchSettings(candidates=24, temper_horizon=80))
    plain = FieldSearch(problem, FieldSearchSettings(candidates=24, planning_temper=1.0))
    # The power, by hand: 0.5 with 80 steps or more left, 1 - 0.5 * s / 80 below.
    for steps_left, power in ((200, 0.5), (80, 0.5), (60, 0.625), (20, 0.875), (1, 1.0 - 0.5 / 80)):
        assert horizon.temper(steps_left) == pytest.approx(power, rel=1e-12)
        flat = belief ** power / (belief ** power).sum()
        action, stats = horizon.plan(belief, where, steps_left, None, None)
        same_action, same_stats = plain.plan(flat, where, steps_left, None, None)
        assert (action, stats["macro"]) == (same_action, same_stats["macro"])
        assert stats["value"] == pytest.approx(same_stats["value"], rel=1e-9)
    # Off, and with the budget's steps beyond the horizon: the default's plan.
    default = FieldSearch(problem, FieldSearchSettings(candidates=24))
    assert default.temper(20) == 0.5
    assert horizon.plan(belief, where, 100, None, None)[1]["value"] == \
        default.plan(belief, where, 100, None, None)[1]["value"]
    # Near the end of the budget it is not the default's plan on this belief.
    assert horizon.plan(belief, where, 20, None, None)[1]["value"] != \
        pytest.approx(default.plan(belief, where, 20, None, None)[1]["value"], rel=1e-6)
    for bad in (-1, 1.5, True, 100_001):
        with pytest.raises(ValueError, match="temper_horizon"):
            FieldSearchSettings(temper_horizon=bad)
    with pytest.raises(ValueError, match="temper_horizon"):
        FieldSearchSettings(temper_horizon=50, temper_of="prior")


def test_a_decision_past_its_deadline_values_one_batch_with_the_flown_macro_first() -> None:
    problem = SearchProblem(ModelConfig(variant="field", n=21, levels=5))
    rng = np.random.default_rng(5)
    belief = _random_belief(rng, 21)
    where = problem.where_of(Observation(x=3, y=17, z=4))
    settings = FieldSearchSettings(candidates=40)
    whole = FieldSearch(problem, settings)
    action, stats = whole.plan(belief, where, 100, None, None)
    assert stats["valued"] == stats["candidates"] > 2 * VALUING_BATCH
    # A generous deadline changes nothing: the same candidates valued, the same decision.
    same_action, same = FieldSearch(problem, settings).plan(belief, where, 100, None, 60_000.0)
    assert same_action == action
    assert {k: v for k, v in same.items() if k != "elapsed_ms"} == \
        {k: v for k, v in stats.items() if k != "elapsed_ms"}
    # Flying a far macro: a deadline already past (0 ms) values one batch only, and the
    # macro being flown and the looks from the drone's own cell are in it.
    flown = (17, 4, 3)
    late = FieldSearch(problem, settings)
    late.macro = flown
    _, cut = late.plan(belief, where, 100, None, 0.0)
    assert cut["valued"] == VALUING_BATCH < cut["candidates"]
    rows = [tuple(int(v) for v in r) for r in late._candidates[: cut["candidates"]]]
    valued = [rows[j] for j in range(len(rows)) if late._values[j] >= 0.0]
    assert len(valued) == VALUING_BATCH
    assert flown in valued
    own = [r for r in rows if r[:2] == (3, 17)]
    assert own and all(r in valued for r in own)
    # The decision is the best of what was valued: never an unvalued candidate.
    assert cut["macro"] == "tour" or any(cut["macro"] == f"look ({x}, {y}) at z={z}"
                                         for x, y, z in valued)
