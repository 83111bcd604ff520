"""POMCP: determinism, budgets, the node cap, tree reuse, validation models."""

from __future__ import annotations

import numpy as np
import pytest

from planner._numba import make_rng
from planner.config import ModelConfig, PlannerConfig
from planner.policy import POMCPPolicy, make_policy
from planner.pomcp import POMCP, SearchSettings, rocksample_legal_actions
from planner.problem import RockSampleProblem, TigerProblem

PAPER = ModelConfig(variant="paper", n=7)


@pytest.mark.parametrize("leaf", ["belief", "belief-tour", "mdp", "point-based", "rollout",
                                  "rollout-policy"])
def test_same_seed_and_simulations_give_the_same_decisions(leaf: str) -> None:
    runs = []
    for _ in range(2):
        policy = make_policy(PAPER, "pomcp", time_ms=None, simulations=300, seed=9, leaf=leaf,
                             start={"z": 3})
        decisions = []
        z = 3
        for _ in range(3):
            d = policy.act()
            decisions.append((d.action, d.stats["action_values"], d.stats["visit_counts"]))
            z = z + {4: 1, 5: -1}.get(d.action, 0)
            policy.update(d.action, {"z": z, "detection": True if d.action == 6 else None})
        runs.append(decisions)
    assert runs[0] == runs[1]
    assert sum(runs[0][0][2]) == 300


def test_different_seeds_explore_differently() -> None:
    counts = set()
    for seed in (1, 2, 3):
        d = make_policy(PAPER, "pomcp", time_ms=None, simulations=200, seed=seed,
                        start={"z": 4}).act()
        counts.add(tuple(d.stats["visit_counts"]))
    assert len(counts) > 1


def test_time_budget_is_honoured_roughly() -> None:
    policy = make_policy(PAPER, "pomcp", time_ms=30, seed=1, start={"z": 4})
    policy.act()  # warm
    d = policy.act()
    assert d.stats["simulations"] > 10
    assert 25 <= d.stats["elapsed_ms"] < 300


def test_node_cap_stops_growth_and_says_so() -> None:
    policy = make_policy(PAPER, "pomcp", time_ms=None, simulations=2000, seed=1, max_nodes=64,
                         start={"z": 4})
    d = policy.act()
    assert d.stats["tree_full"] is True
    assert d.stats["tree_size"] == 64
    assert d.stats["simulations"] == 2000


def test_tree_is_reused_after_the_real_step() -> None:
    policy = make_policy(PAPER, "pomcp", time_ms=None, simulations=3000, seed=1, start={"z": 3})
    d = policy.act()
    obs = {"z": 3, "detection": False} if d.action == 6 else \
        {"z": {4: 4, 5: 2}.get(d.action, 3), "detection": None}
    policy.update(d.action, obs)
    d2 = policy.act()
    assert d2.stats["nodes_reused"] > 10
    assert d2.stats["tree_size"] >= d2.stats["nodes_reused"]
    no_reuse = make_policy(PAPER, "pomcp", time_ms=None, simulations=3000, seed=1,
                           start={"z": 3}, reuse_tree=False)
    no_reuse.act()
    no_reuse.update(d.action, obs)
    assert no_reuse.act().stats["nodes_reused"] == 0


def test_useless_looks_are_never_tried() -> None:
    # n = 7: from level 4 up the footprint spans every offset, at level 1 it sees one cell.
    for z in (1, 4, 7):
        d = make_policy(PAPER, "pomcp", time_ms=None, simulations=500, seed=1,
                        start={"z": z}).act()
        assert d.stats["visit_counts"][6] == 0
    d = make_policy(PAPER, "pomcp", time_ms=None, simulations=500, seed=1, start={"z": 2}).act()
    assert d.stats["visit_counts"][6] > 0


def test_memory_is_bounded_by_the_config() -> None:
    small = make_policy(PAPER, "pomcp", time_ms=None, simulations=10, max_nodes=1000)
    large = make_policy(PAPER, "pomcp", time_ms=None, simulations=10, max_nodes=100_000)
    assert small.memory_bytes < large.memory_bytes < 100 * 2**20


def test_tiger_listens_before_it_opens() -> None:
    problem = TigerProblem()
    # The MDP leaf: random rollouts open doors at random and make every future look dreadful.
    search = POMCP(problem, SearchSettings(exploration=10.0, max_depth=4, leaf="mdp"),
                   max_nodes=100_000)
    states = np.array([0, 1], dtype=np.int64)
    search.search(states, np.array([0.5, 1.0]), make_rng(1), 20000, None)
    assert search.best_action() == 0
    # After hearing the tiger left four times, open the right door.
    search.reset()
    p_left = 0.85**4 / (0.85**4 + 0.15**4)
    search.search(states, np.array([p_left, 1.0]), make_rng(2), 20000, None)
    assert search.best_action() == 2


def test_rocksample_plans_on_the_generic_interface() -> None:
    problem = RockSampleProblem(n=7)
    states, cdf = problem.initial_states()
    search = POMCP(problem, SearchSettings(exploration=20.0, max_depth=60, leaf="rollout"),
                   max_nodes=50_000)
    stats = search.search(states, cdf, make_rng(1), 3000, None)
    assert stats["simulations"] == 3000
    assert 0 <= search.best_action() < problem.n_actions
    # The start (0, 3) has no rock and is on the west edge: sampling and moving west
    # are illegal there (as in Silver and Veness's simulator), so never tried.
    assert stats["visit_counts"][3] == 0 and stats["visit_counts"][4] == 0
    # With legal rollouts no simulation pays the -100 of sampling an empty cell, so no
    # root value is anywhere near it (illegal random rollouts averaged about -140).
    assert min(v for v in stats["action_values"] if v is not None) > -20


def test_rocksample_legal_actions() -> None:
    problem = RockSampleProblem(n=7)
    n = problem.n
    every = (1 << problem.n_actions) - 1
    on_rock = (0 * n + 2) * 1 + 0  # (x=2, y=0), rock 0, all rocks bad
    mask = rocksample_legal_actions(problem.ip, on_rock, problem.n_actions)
    assert mask == every & ~(1 << 1)  # only south (off the grid) is illegal
    corner = (n - 1) * n  # (x=0, y=n-1): no rock
    mask = rocksample_legal_actions(problem.ip, corner, problem.n_actions)
    assert mask == every & ~(1 << 0) & ~(1 << 3) & ~(1 << 4)
    east_edge = 3 * n + n - 1  # (6, 3) has rock 3; east exits, so it stays legal
    assert rocksample_legal_actions(problem.ip, east_edge, problem.n_actions) == every


def test_belief_leaf_needs_the_search_model() -> None:
    with pytest.raises(ValueError, match="leaf"):
        POMCP(TigerProblem(), SearchSettings(leaf="belief"), max_nodes=100)


def test_pomcp_policy_accepts_explicit_settings() -> None:
    policy = POMCPPolicy(PAPER, PlannerConfig(time_ms=None, simulations=100),
                         settings=SearchSettings(exploration=0.5, leaf="mdp"))
    assert policy.act().stats["simulations"] == 100
