"""Beliefs: the exact filter against brute-force Bayes, the particle filter against the exact one."""

from __future__ import annotations

import numpy as np
import pytest

from planner._numba import make_rng
from planner.belief import ExactBelief, ParticleBelief
from planner.config import ModelConfig
from planner.problem import SearchProblem, TigerProblem


def brute_force_update(problem, belief_full: np.ndarray, action: int, obs: int) -> np.ndarray:  # noqa: ANN001
    """b'(s') ∝ sum_s b(s) T(s, a, s') O(o | s, a, s'), over the whole state space."""
    out = np.zeros(problem.n_states)
    for s in np.flatnonzero(belief_full):
        successors, probs, _ = problem.transitions(int(s), action)
        for s2, p in zip(successors, probs, strict=True):
            out[s2] += belief_full[s] * p * problem.obs_prob(int(s), action, int(s2), obs)
    return out / out.sum()


def to_full(problem, belief: ExactBelief) -> np.ndarray:  # noqa: ANN001
    full = np.zeros(problem.n_states)
    states, cdf = belief.states()
    weights = np.diff(np.concatenate([[0.0], cdf]))
    full[states] = weights / weights.sum()
    return full


@pytest.mark.parametrize("config", [
    ModelConfig(variant="paper", n=5, p_move=0.8, obs_accuracy=0.8),
    ModelConfig(variant="field", n=4, levels=3, p_move=0.7, p_target_move=0.25),
    ModelConfig(variant="field", n=5, prior=tuple(float(i % 7 + 1) for i in range(25))),
], ids=["paper", "field-moving", "field-prior"])
def test_exact_filter_matches_brute_force_bayes(config: ModelConfig) -> None:
    problem = SearchProblem(config)
    rng = make_rng(5)
    generator = np.random.default_rng(5)
    states, cdf = problem.initial_states()
    state = int(states[len(states) // 2])
    where = problem.where_of(_obs_of(problem, state))
    belief = ExactBelief(problem, where, problem.start_belief(where))
    full = to_full(problem, belief)
    for _ in range(25):
        action = int(generator.integers(7))
        state, obs, _, done = problem.step(state, action, rng)
        if done:
            break
        belief.update(action, obs)
        full = brute_force_update(problem, full, action, obs)
        assert np.abs(to_full(problem, belief) - full).max() < 1e-9


def _obs_of(problem, state: int):  # noqa: ANN001, ANN202
    from planner.config import Observation
    from planner.models import search_decode

    x, y, z, _, _ = search_decode(problem.ip, state)
    return Observation(z=z) if problem.config.variant == "paper" else Observation(x=x, y=y, z=z)


def test_impossible_observation_raises_and_changes_nothing() -> None:
    problem = SearchProblem(ModelConfig(variant="paper", n=7))
    belief = ExactBelief(problem, 4, problem.start_belief(4))
    before = belief.probabilities.copy()
    with pytest.raises(ValueError, match="observation"):
        belief.update(5, 4 * 6)  # down, then level 6: two levels away
    with pytest.raises(ValueError, match="observation"):
        belief.update(6, 4 * 4 + 0)  # a look with no detection
    assert np.array_equal(before, belief.probabilities)
    assert belief.where == 4


def test_particle_belief_converges_to_the_exact_one() -> None:
    problem = SearchProblem(ModelConfig(variant="paper", n=7))
    rng = make_rng(2)
    states, cdf = problem.belief_states(problem.start_belief(3), 3)
    history = []
    state = int(states[10])
    generator = np.random.default_rng(3)
    for _ in range(8):
        action = int(generator.choice([0, 2, 6, 6, 1]))
        state, obs, _, done = problem.step(state, action, rng)
        assert not done
        history.append((action, obs))
    exact = ExactBelief(problem, 3, problem.start_belief(3))
    for action, obs in history:
        exact.update(action, obs)
    exact_full = to_full(problem, exact)
    distances = []
    for count in (100, 1000, 10000, 100000):
        sample = states[np.random.default_rng(count).integers(len(states), size=count)]
        particles = ParticleBelief(problem, sample, make_rng(count))
        for action, obs in history:
            particles.update(action, obs)
        distances.append(0.5 * np.abs(particles.histogram(problem.n_states) - exact_full).sum())
    # Monte Carlo error shrinks like 1/sqrt(count): 100x the particles, about 10x closer.
    assert all(b < a for a, b in zip(distances, distances[1:], strict=False))
    assert distances[-1] < 0.07
    assert distances[-1] < distances[0] / 4


def test_unexplained_observation_reinvigorates_without_crashing() -> None:
    problem = SearchProblem(ModelConfig(variant="paper", n=7, obs_accuracy=1.0))
    # Every particle at offset (3, 3), level 2: a perfect look cannot see the target...
    state = problem.belief_states(problem.start_belief(2), 2)[0][-1]
    particles = ParticleBelief(problem, np.full(200, state), make_rng(1))
    # ...and yet it reports a sighting: no particle explains it.
    particles.update(6, 4 * 2 + 2)
    assert particles.reinvigorated == 1
    assert np.isclose(particles.weights.sum(), 1.0)
    ground = particles.histogram(problem.n_states).reshape(7, 7, 7)[1]
    h = 3
    inside = ground[h - 1:h + 2, h - 1:h + 2].sum()
    assert inside == pytest.approx(1.0)  # the fresh particles agree with the sighting


def test_particle_filter_on_tiger() -> None:
    problem = TigerProblem()
    particles = ParticleBelief(problem, np.array([0, 1] * 500), make_rng(4))
    for _ in range(3):
        particles.update(0, 0)  # hear the tiger on the left three times
    left = particles.histogram(2)[0]
    exact = 0.85**3 / (0.85**3 + 0.15**3)
    assert left == pytest.approx(exact, abs=0.05)
