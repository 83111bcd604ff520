"""The jitted models: distributions, agreement with the pure-Python world, grid sizes."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from planner._numba import make_rng
from planner.checker import ModelCheckError, check_model
from planner.config import ModelConfig
from planner.models import model_step, search_decode, search_encode
from planner.problem import RockSampleProblem, SearchProblem, TigerProblem
from planner.world import SearchWorld

CHECKED = [
    ModelConfig(variant="paper", n=3),
    ModelConfig(variant="paper", n=7, p_move=0.76, obs_accuracy=0.82),
    ModelConfig(variant="paper", n=5, p_move=1.0),
    ModelConfig(variant="field", n=3),
    ModelConfig(variant="field", n=4, levels=3, p_move=0.7, p_target_move=0.3),
    ModelConfig(variant="field", n=5, prior=tuple(range(1, 26))),
]


@pytest.mark.parametrize("config", CHECKED, ids=lambda c: f"{c.variant}-n{c.n}")
def test_search_model_passes_the_checker(config: ModelConfig) -> None:
    report = check_model(SearchProblem(config), pairs=60, samples=3000, seed=3)
    assert report.pairs_checked > 30
    assert report.max_sum_error < 1e-9


def test_validation_models_pass_the_checker() -> None:
    assert check_model(TigerProblem(), pairs=20, samples=2000).pairs_checked == 20
    assert check_model(RockSampleProblem(n=4, rocks=((0, 0), (2, 3))), pairs=60,
                       samples=500).pairs_checked > 30


def test_checker_catches_a_wrong_model() -> None:
    problem = SearchProblem(ModelConfig(variant="paper", n=5))

    class Broken:
        # The explicit model says p_move = 0.88; the step uses 0.5.
        def __init__(self) -> None:
            self.inner = SearchProblem(ModelConfig(variant="paper", n=5, p_move=0.5))
            self.n_states, self.n_actions, self.kind, self.ip = (
                problem.n_states, problem.n_actions, problem.kind, problem.ip)

        def transitions(self, s: int, a: int):  # noqa: ANN202
            return problem.transitions(s, a)

        def step(self, s: int, a: int, rng: np.ndarray):  # noqa: ANN202
            return self.inner.step(s, a, rng)

        def obs_prob(self, s: int, a: int, s2: int, o: int) -> float:
            return problem.obs_prob(s, a, s2, o)

    with pytest.raises(ModelCheckError):
        check_model(Broken(), pairs=40, samples=3000, seed=1)


def _kernel_outcomes(config: ModelConfig, drone: tuple[int, int, int], target: tuple[int, int],
                     action: int, samples: int) -> Counter:
    problem = SearchProblem(config)
    rng = make_rng(7)
    if config.variant == "paper":
        s = search_encode(problem.ip, drone[0], drone[1], drone[2], 0, 0)
    else:
        s = search_encode(problem.ip, *drone, *target)
    counts: Counter = Counter()
    for _ in range(samples):
        s2, o, r, done = model_step(problem.ip, problem.fp, s, action, rng)
        counts[(search_decode(problem.ip, s2), o % 4, round(r, 6))] += 1
    return counts


def _world_outcomes(config: ModelConfig, drone: tuple[int, int, int], target: tuple[int, int],
                    action: int, samples: int) -> Counter:
    counts: Counter = Counter()
    world = SearchWorld(config, seed=11) if config.variant == "paper" else \
        SearchWorld(config, seed=11, start={"x": drone[0], "y": drone[1], "z": drone[2]},
                    target=target)
    for _ in range(samples):
        world.drone = list(drone)
        world.target = list(target) if config.variant == "field" else [0, 0]
        world.done = False
        obs, reward, done = world.step(action)
        x, y, z = world.drone
        tx, ty = world.target
        detection = 3 if obs.get("found") else {None: 0, False: 1, True: 2}[obs["detection"]]
        state = (x, y, z, 0, 0) if config.variant == "paper" else (x, y, z, tx, ty)
        counts[(state, detection, round(reward, 6))] += 1
    return counts


@pytest.mark.parametrize(("config", "drone", "target", "action"), [
    (ModelConfig(variant="paper", n=5), (2, 0, 2), (0, 0), 2),       # east into the bound
    (ModelConfig(variant="paper", n=5), (0, 1, 2), (0, 0), 5),       # down
    (ModelConfig(variant="paper", n=5), (1, 1, 3), (0, 0), 6),       # look
    (ModelConfig(variant="field", n=4, p_target_move=0.4), (1, 2, 1), (1, 1), 1),
    (ModelConfig(variant="field", n=4), (0, 0, 2), (3, 3), 6),
])
def test_kernel_step_matches_the_python_world(config: ModelConfig, drone: tuple[int, int, int],
                                              target: tuple[int, int], action: int) -> None:
    samples = 20000
    kernel = _kernel_outcomes(config, drone, target, action, samples)
    world = _world_outcomes(config, drone, target, action, samples)
    assert set(kernel) == set(world)
    for key in kernel:
        p = world[key] / samples
        bound = 5 * np.sqrt(max(p * (1 - p), 1e-6) / samples) * np.sqrt(2) + 2 / samples
        assert abs(kernel[key] / samples - p) < bound, key


@pytest.mark.parametrize(("variant", "n"), [("paper", 3), ("paper", 51), ("field", 3), ("field", 51)])
def test_every_grid_size_from_3_to_51_steps(variant: str, n: int) -> None:
    problem = SearchProblem(ModelConfig(variant=variant, n=n))
    rng = make_rng(1)
    states, cdf = problem.initial_states()
    s = int(states[len(states) // 3])
    for a in range(7):
        s2, o, r, done = problem.step(s, a, rng)
        assert 0 <= s2 < problem.n_states
        assert o >= 0


@pytest.mark.parametrize("field, value", [
    ("p_move", 0.0), ("p_move", 1.2), ("obs_accuracy", 0.4), ("n", 2), ("n", 8),
    ("discount", 0.0), ("max_steps", 0), ("r_found", -1.0),
])
def test_out_of_range_parameters_name_the_parameter(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        ModelConfig(**{field: value})


def test_field_parameters_are_checked() -> None:
    with pytest.raises(ValueError, match="prior"):
        ModelConfig(variant="field", n=3, prior=(1.0, 2.0))
    with pytest.raises(ValueError, match="prior"):
        ModelConfig(variant="field", n=3, prior=(0.0,) * 9)
    with pytest.raises(ValueError, match="levels"):
        ModelConfig(variant="field", n=5, levels=9)
    with pytest.raises(ValueError, match="p_target_move"):
        ModelConfig(variant="paper", p_target_move=0.1)
    with pytest.raises(ValueError, match="unknown"):
        ModelConfig.from_dict({"variant": "paper", "colour": "red"})
    assert ModelConfig(variant="field", n=8).n_levels == 8


def test_problem_rejects_bad_states_and_actions() -> None:
    problem = SearchProblem(ModelConfig())
    with pytest.raises(ValueError, match="action"):
        problem.step(0, 7, make_rng(1))
    with pytest.raises(ValueError, match="state"):
        problem.step(problem.n_states, 0, make_rng(1))
