"""POMCP's root guard: the offline vectors' action unless the search is sure of another."""

from __future__ import annotations

import numpy as np
import pytest

from planner.config import ACTION_NAMES, ModelConfig, PlannerConfig
from planner.point_based import level_action, solved_bound
from planner.policy import make_policy
from planner.problem import SearchProblem

MODEL = ModelConfig(variant="paper", n=5, p_move=0.8, obs_accuracy=0.9)


def _fly(guard: float | None, decisions: int = 12, seed: int = 3) -> list[tuple[int, int, int, dict]]:
    """(action, searched action, vectors' action, stats) of a few decisions, on a fixed path:
    each action's likeliest outcome, a look always seen."""
    policy = make_policy(MODEL, "pomcp", time_ms=None, simulations=1500, seed=seed,
                         leaf="point-based", exploration=0.5, guard=guard, start={"z": 3})
    bound = solved_bound(policy.problem)
    out = []
    z = 3
    for _ in range(decisions):
        belief = policy._exact.probabilities.copy()
        vectors_action = int(level_action(bound.vectors, bound.counts, bound.actions, z, belief))
        decision = policy.act()
        out.append((decision.action, policy._search.searched_action(), vectors_action,
                    decision.stats))
        z = min(max(z + {4: 1, 5: -1}.get(decision.action, 0), 1), MODEL.n)
        try:
            policy.update(decision.action, {"z": z, "detection": True if decision.action == 6 else None})
        except ValueError:
            break
    return out


def test_a_zero_guard_lets_the_search_decide() -> None:
    flown = _fly(0.0)
    for action, searched, _, stats in flown:
        assert action == searched
        assert "guard_kept" not in stats
    # ... where the default guard keeps the vectors' action at least once on this path.
    assert any(stats["guard_kept"] for *_, stats in _fly(None))


def test_an_unreachable_guard_flies_the_vectors() -> None:
    # No search is 1e6 standard errors sure: every decision is the vectors' own action
    # (this path never meets a belief where that action is dominated).
    flown = _fly(1e6)
    assert len(flown) >= 6
    for action, searched, vectors_action, stats in flown:
        assert action == vectors_action
        assert stats["guard_kept"] == (vectors_action != searched)
        assert stats["vectors_action"] == ACTION_NAMES[vectors_action] == stats["action"]
    assert any(stats["guard_kept"] for *_, stats in flown)


def test_a_two_error_guard_keeps_the_vectors_where_search_disagrees_by_noise() -> None:
    kept = disagreements = 0
    for seed in (1, 2, 3, 4):
        for action, searched, vectors_action, _ in _fly(2.0, decisions=8, seed=seed):
            if searched != vectors_action:
                disagreements += 1
                kept += action == vectors_action
    assert disagreements > 0
    assert kept > 0


def test_bad_guards_are_refused() -> None:
    with pytest.raises(ValueError, match="guard"):
        PlannerConfig(algorithm="pomcp", leaf="belief", guard=2.0)
    with pytest.raises(ValueError, match="guard"):
        PlannerConfig(algorithm="pomcp", leaf="point-based", guard=-1.0)
    with pytest.raises(ValueError, match="guard"):
        PlannerConfig(algorithm="pomcp", leaf="point-based", guard=float("nan"))


def test_the_guard_needs_the_vectors_of_the_paper_variant() -> None:
    from planner.pomcp import POMCP, SearchSettings

    problem = SearchProblem(ModelConfig(variant="field", n=5))
    with pytest.raises(ValueError, match="guard|leaf"):
        POMCP(problem, SearchSettings(leaf="belief", guard=1.0), 1000)
    assert np.isfinite(solved_bound(SearchProblem(MODEL)).start_value())
