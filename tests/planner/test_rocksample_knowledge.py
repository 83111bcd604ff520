"""RockSample's history-aware rollout policy: its knowledge and its preferred actions."""

from __future__ import annotations

import numpy as np

from planner._numba import make_rng
from planner.models import rocksample_check_accuracy, rocksample_exit_state
from planner.pomcp import POMCP, SearchSettings, rocksample_legal_actions
from planner.problem import RockSampleProblem
from planner.rocksample_knowledge import (
    OBS_BAD,
    OBS_GOOD,
    SAMPLE_ACTION,
    rocksample_marginals,
    rocksample_observe,
    rocksample_preferred_action,
)

EAST = 2


def state(problem: RockSampleProblem, x: int, y: int, good: tuple[int, ...] = ()) -> int:
    rocks = sum(1 << i for i in good)
    return (rocks * problem.n + y) * problem.n + x


def knowledge_of(problem: RockSampleProblem, p: float = 0.5) -> np.ndarray:
    knowledge = np.zeros((2, problem.k))
    knowledge[0] = p
    return knowledge


def preferred(problem: RockSampleProblem, s: int, knowledge: np.ndarray, draws: int = 400,
              seed: int = 1) -> set[int]:
    rng = make_rng(seed)
    return {rocksample_preferred_action(problem.ip, s, knowledge, problem.n_actions, rng)
            for _ in range(draws)}


def test_marginals_of_the_start_are_one_half_and_of_a_belief_its_weights() -> None:
    problem = RockSampleProblem(n=7)
    knowledge = np.full((2, problem.k), 7.0)
    states, cdf = problem.initial_states()  # uniform, as an unnormalised cdf
    rocksample_marginals(problem.ip, states, cdf, knowledge)
    np.testing.assert_allclose(knowledge[0], 0.5)
    np.testing.assert_array_equal(knowledge[1], 0.0)
    # Two states, weights 3 and 1: rock 0 good in the first only, rock 1 in both.
    two = np.array([state(problem, 0, 3, (0, 1)), state(problem, 0, 3, (1,))])
    rocksample_marginals(problem.ip, two, np.array([3.0, 4.0]), knowledge)
    assert knowledge[0, 0] == 0.75 and knowledge[0, 1] == 1.0 and knowledge[0, 2] == 0.0
    # The exit state carries no rocks and does not count.
    with_exit = np.append(two, rocksample_exit_state(problem.ip))
    rocksample_marginals(problem.ip, with_exit, np.array([3.0, 4.0, 100.0]), knowledge)
    assert knowledge[0, 0] == 0.75


def test_a_check_updates_the_rock_by_bayes_and_a_sample_collects_it() -> None:
    problem = RockSampleProblem(n=7)
    s = state(problem, 0, 3)
    rock = 3  # at (6, 3), six cells east
    accuracy = rocksample_check_accuracy(problem.ip, problem.fp, 0, 3, rock)
    assert 0.5 < accuracy < 1.0
    knowledge = knowledge_of(problem, 0.5)
    rocksample_observe(problem.ip, problem.fp, s, 5 + rock, OBS_GOOD, knowledge)
    assert np.isclose(knowledge[0, rock], accuracy)
    rocksample_observe(problem.ip, problem.fp, s, 5 + rock, OBS_BAD, knowledge)
    assert np.isclose(knowledge[0, rock], 0.5)  # a good and a bad result cancel
    assert knowledge[1, rock] == 2 and knowledge[1].sum() == 2
    assert np.all(knowledge[0, np.arange(problem.k) != rock] == 0.5)
    # Sampling rock 0 where it lies: collected, nothing more to gain from it.
    on_rock = state(problem, 2, 0, (0,))
    rocksample_observe(problem.ip, problem.fp, on_rock, SAMPLE_ACTION, 0, knowledge)
    assert knowledge[0, 0] == 0.0
    # A move tells nothing.
    before = knowledge.copy()
    rocksample_observe(problem.ip, problem.fp, s, EAST, 0, knowledge)
    np.testing.assert_array_equal(knowledge, before)


def test_preferred_actions_sample_the_good_exit_when_all_bad_and_stay_legal() -> None:
    problem = RockSampleProblem(n=7)
    on_rock_0 = state(problem, 2, 0)
    believed_good = knowledge_of(problem, 0.5)
    believed_good[0, 0] = 0.95
    assert preferred(problem, on_rock_0, believed_good) == {SAMPLE_ACTION}
    # Every rock believed bad (or collected): head east to the exit.
    assert preferred(problem, state(problem, 0, 3), knowledge_of(problem, 0.05)) == {EAST}
    # Otherwise a mix of moves toward rocks and checks of unresolved rocks, all legal,
    # never a sample of a rock nobody has checked.
    for x, y in ((0, 3), (3, 6), (6, 0), (2, 0)):
        s = state(problem, x, y)
        picks = preferred(problem, s, knowledge_of(problem, 0.5))
        legal = rocksample_legal_actions(problem.ip, s, problem.n_actions)
        assert all((legal >> a) & 1 for a in picks), (x, y, picks)
        assert SAMPLE_ACTION not in picks
        assert any(a >= 5 for a in picks) and any(a < 4 for a in picks)


def test_checks_stop_when_a_rock_is_resolved_or_checked_enough() -> None:
    problem = RockSampleProblem(n=7)
    s = state(problem, 0, 3)
    knowledge = knowledge_of(problem, 0.5)
    knowledge[0, 1:] = 0.02  # only rock 0 is open
    assert 5 + 0 in preferred(problem, s, knowledge)
    knowledge[1, 0] = 3  # checked three times in this simulation already
    assert not any(a >= 5 for a in preferred(problem, s, knowledge))
    knowledge[1, 0] = 0
    knowledge[0, 0] = 0.97  # resolved as good: go there, do not check again
    picks = preferred(problem, s, knowledge)
    assert picks == {1, 2}  # south and east, toward rock 0 at (2, 0)


def test_preferred_rollouts_value_the_start_above_random_ones() -> None:
    # From the start, random legal rollouts wander and sample bad rocks; preferred ones
    # check, sample what looks good and exit: a higher, and truer, root value.
    problem = RockSampleProblem(n=7)
    states, cdf = problem.initial_states()
    best = {}
    for leaf in ("rollout", "rollout-policy"):
        search = POMCP(problem, SearchSettings(exploration=20.0, max_depth=60, leaf=leaf),
                       max_nodes=20_000)
        stats = search.search(states, cdf, make_rng(3), 2000, None)
        best[leaf] = max(v for v in stats["action_values"] if v is not None)
    assert best["rollout-policy"] > best["rollout"] + 2.0, best


def test_preferred_rollouts_are_deterministic_for_a_seed() -> None:
    problem = RockSampleProblem(n=7)
    states, cdf = problem.initial_states()
    runs = []
    for _ in range(2):
        search = POMCP(problem, SearchSettings(exploration=20.0, max_depth=60,
                                               leaf="rollout-policy"), max_nodes=20_000)
        runs.append(search.search(states, cdf, make_rng(5), 500, None))
    assert runs[0]["visit_counts"] == runs[1]["visit_counts"]
    assert runs[0]["action_values"] == runs[1]["action_values"]
