"""The paper variant's fast paths agree with the model they shortcut.

POMCP's speed on the paper variant comes from a few shortcuts: per-state facts
instead of divisions, `paper_move` driven by one uniform, a random rollout that
makes no observations, an alias table for root states and UCB1 from tables.
Each is checked here against the plain computation it replaces.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner._numba import build_alias, jit, make_rng, rng_int, sample_alias
from planner.config import ModelConfig
from planner.models import (
    FP_P_MOVE,
    FP_TABLE,
    IP_BOUNDS,
    IP_N,
    MOVE_DX,
    MOVE_DY,
    MOVE_DZ,
    TABLE_STRIDE,
    paper_move,
    paper_random_rollout,
    search_decode,
    search_in_bounds,
    search_step,
)
from planner.pomcp import _select_action
from planner.problem import SearchProblem


def _paper(n: int, p_move: float = 0.88) -> SearchProblem:
    return SearchProblem(ModelConfig(variant="paper", n=n, p_move=p_move))


@pytest.mark.parametrize("n", [3, 7, 15])
def test_state_facts_are_bounds_level_and_ring(n: int) -> None:
    problem = _paper(n)
    for s in range(problem.n_states):
        x, y, z, _, _ = search_decode(problem.ip, s)
        facts = int(problem.ip[IP_BOUNDS + s])
        mask = sum(1 << d for d in range(6)
                   if search_in_bounds(problem.ip, x + MOVE_DX[d], y + MOVE_DY[d], z + MOVE_DZ[d]))
        assert facts & 63 == mask
        assert (facts >> 8) & 255 == z
        assert facts >> 16 == max(abs(x), abs(y))


@pytest.mark.parametrize("p_move", [0.76, 1.0])
def test_paper_move_has_the_models_outcome_distribution(p_move: float) -> None:
    """Over an even grid of u, each next state's share is its probability (to 1/grid)."""
    problem = _paper(5, p_move)
    grid = (np.arange(4000) + 0.5) / 4000
    n = int(problem.ip[IP_N])
    terminal = problem.config.half * (n + 1)
    for s in range(problem.n_states):
        if s == terminal:
            continue
        mask = int(problem.ip[IP_BOUNDS + s]) & 63
        for a in range(6):
            states, probs, _ = problem.transitions(s, a)
            landed = np.array([paper_move(mask, s, a, float(u), float(problem.fp[FP_P_MOVE]), n)
                               for u in grid])
            for state, p in zip(states, probs, strict=True):
                assert abs(np.mean(landed == state) - p) < 2.0 / grid.size
            assert set(landed.tolist()) <= set(states.tolist())


def test_paper_move_maps_each_uniform_as_the_move_table_does() -> None:
    """The same uniform lands where the belief filter's move table (FP_TABLE) puts it, so
    seeded worlds are the same with and without the fast path."""
    problem = _paper(7, 0.82)
    fp = problem.fp
    n = int(problem.ip[IP_N])
    grid = (np.arange(997) + 0.5) / 997
    for s in range(0, problem.n_states, 5):
        mask = int(problem.ip[IP_BOUNDS + s]) & 63
        for a in range(6):
            base = FP_TABLE + (s * 6 + a) * TABLE_STRIDE
            for u in grid:
                j = 0
                while j < 5 and u >= fp[base + 2 * j]:
                    j += 1
                assert paper_move(mask, s, a, float(u), float(fp[FP_P_MOVE]), n) \
                    == int(fp[base + 2 * j + 1])


@jit
def _generic_rollouts(ip: np.ndarray, fp: np.ndarray, s: int, steps: int, count: int,
                      rng: np.ndarray) -> np.ndarray:
    """Random rollouts through the model's general step (divisions, observations and all)."""
    out = np.empty(count)
    for k in range(count):
        state = s
        total = 0.0
        weight = 1.0
        for _ in range(steps):
            state, _, reward, done = search_step(ip, fp, state, rng_int(rng, 7), rng)
            total += weight * reward
            weight *= 0.95
            if done:
                break
        out[k] = total
    return out


@jit
def _fast_rollouts(ip: np.ndarray, fp: np.ndarray, s: int, steps: int, count: int,
                   rng: np.ndarray) -> np.ndarray:
    out = np.empty(count)
    for k in range(count):
        out[k] = paper_random_rollout(ip, fp, s, steps, 0.95, rng)
    return out


@pytest.mark.parametrize(("p_move", "start"), [(0.76, (-2, -2, 1)), (0.88, (0, 1, 1)),
                                               (1.0, (2, 0, 3))])
def test_fast_rollout_returns_match_the_generic_step(p_move: float,
                                                     start: tuple[int, int, int]) -> None:
    problem = _paper(5, p_move)
    x, y, z = start
    s = ((z - 1) * 5 + (y + 2)) * 5 + (x + 2)
    fast = _fast_rollouts(problem.ip, problem.fp, s, 25, 40_000, make_rng(1))
    slow = _generic_rollouts(problem.ip, problem.fp, s, 25, 40_000, make_rng(2))
    error = 4.0 * math.sqrt(fast.var() / fast.size + slow.var() / slow.size)
    assert abs(fast.mean() - slow.mean()) < error
    # Bumps and finds both happen, so the test compares something.
    assert (fast < 0).mean() > 0.05 and (fast > 1).mean() > 0.01


def test_fast_rollout_is_seeded() -> None:
    problem = _paper(7)
    first = _fast_rollouts(problem.ip, problem.fp, 100, 40, 200, make_rng(7))
    again = _fast_rollouts(problem.ip, problem.fp, 100, 40, 200, make_rng(7))
    other = _fast_rollouts(problem.ip, problem.fp, 100, 40, 200, make_rng(8))
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    assert paper_random_rollout(problem.ip, problem.fp, 100, 0, 0.95, make_rng(1)) == 0.0


def test_alias_table_draws_each_index_with_its_probability() -> None:
    weights = np.array([0.0, 1.0, 5.0, 0.0, 2.0, 0.5, 1.5])
    cdf = np.cumsum(weights) * 3.0  # a cdf need not end at 1
    threshold = np.empty(cdf.size)
    alias = np.empty(cdf.size, dtype=np.int64)
    build_alias(cdf, threshold, alias)
    rng = make_rng(5)
    draws = np.array([sample_alias(rng, threshold, alias) for _ in range(100_000)])
    shares = np.bincount(draws, minlength=cdf.size) / draws.size
    expected = weights / weights.sum()
    assert shares[0] == 0.0 and shares[3] == 0.0
    assert np.all(np.abs(shares - expected) < 4.0 * np.sqrt(expected * (1 - expected) / draws.size)
                  + 1e-12)
    one = np.empty(1)
    one_alias = np.empty(1, dtype=np.int64)
    build_alias(np.array([2.0]), one, one_alias)
    assert sample_alias(rng, one, one_alias) == 0


def test_select_action_is_textbook_ucb1() -> None:
    """The tabled exploration term picks what c * sqrt(ln N / n_a) picks."""
    generator = np.random.default_rng(3)
    for node_total in (7, 50, 1023, 1024, 5000, 200_000):
        edge_visits = generator.integers(1, max(2, node_total // 3), 7).astype(np.int32)
        edge_visits[0] = generator.integers(1, 3000)  # one count past the table
        edge_value = generator.normal(2.0, 1.0, 7)
        node_visits = np.array([max(node_total, int(edge_visits.sum()))], dtype=np.int32)
        for mask in (127, 0b1011010):
            for exploration in (0.3, 3.0):
                scores = [edge_value[a] + exploration * math.sqrt(math.log(node_visits[0])
                                                                  / edge_visits[a])
                          if (mask >> a) & 1 else -np.inf for a in range(7)]
                chosen = _select_action(0, 7, node_visits, edge_visits, edge_value, mask,
                                        exploration, make_rng(1))
                assert chosen == int(np.argmax(scores))
