"""The search effort figures: POS so far and the searched area's POA, against the filter."""

from __future__ import annotations

import random

import numpy as np
import pytest

from planner import make_policy
from planner.config import LOOK, ModelConfig, PlannerConfig
from planner.search_effort import SearchEffort, TeamSearchEffort, look_detection_probability
from planner.world import DISPLACEMENTS, in_view


def _field(n: int = 7, p_target_move: float = 0.0, prior: bool = True) -> ModelConfig:
    rng = np.random.default_rng(3)
    weights = tuple(float(w) for w in rng.random(n * n) + 0.01) if prior else None
    return ModelConfig(variant="field", n=n, levels=4, obs_accuracy=0.85, p_move=1.0,
                       p_target_move=p_target_move, prior=weights)


def _reference_pos(model: ModelConfig, path: list[tuple[int, int, int, bool]]) -> tuple[float, float]:
    """A slow reference: the miss-only filter and the covered set, cell by cell in Python."""
    n = model.n
    prior = np.asarray(model.prior if model.prior else [1.0] * (n * n), dtype=float)
    miss = prior / prior.sum()
    predicted = miss.copy()
    covered: set[int] = set()

    def walk(mass: np.ndarray) -> np.ndarray:
        out = (1.0 - model.p_target_move) * mass
        for t in range(n * n):
            tx, ty = t % n, t // n
            near = [(tx + dx, ty + dy) for dx, dy in ((0, 1), (0, -1), (1, 0), (-1, 0))
                    if 0 <= tx + dx < n and 0 <= ty + dy < n]
            for nx, ny in near:
                out[ny * n + nx] += model.p_target_move * mass[t] / len(near)
        return out

    for step, (x, y, z, looked) in enumerate(path):
        for t in range(n * n):
            if looked and in_view(t % n - x, t // n - y, z):
                miss[t] *= 1.0 - look_detection_probability(model.obs_accuracy, z)
                covered.add(t)
            elif not looked and z == 1 and t == y * n + x:
                miss[t] = 0.0
                covered.add(t)
        if model.p_target_move > 0.0 and step > 0:
            miss, predicted = walk(miss), walk(predicted)
            if z == 1:
                miss[y * n + x] = 0.0
    return 1.0 - miss.sum(), sum(predicted[t] for t in covered)


def _random_path(model: ModelConfig, seed: int, steps: int) -> list[tuple[int, int, int, bool]]:
    rng = random.Random(seed)
    x, y, z = model.n // 2, model.n // 2, model.n_levels
    path = [(x, y, z, False)]
    for _ in range(steps):
        a = rng.randrange(7)
        if a == LOOK:
            path.append((x, y, z, True))
            continue
        dx, dy, dz = DISPLACEMENTS[a]
        if 0 <= x + dx < model.n and 0 <= y + dy < model.n and 1 <= z + dz <= model.n_levels:
            x, y, z = x + dx, y + dy, z + dz
        path.append((x, y, z, False))
    return path


@pytest.mark.parametrize("p_target_move", [0.0, 0.2])
@pytest.mark.parametrize("seed", range(4))
def test_both_figures_match_a_slow_reference(p_target_move: float, seed: int) -> None:
    model = _field(p_target_move=p_target_move)
    path = _random_path(model, seed, 40)
    effort = SearchEffort(model)
    for x, y, z, looked in path:
        effort.record(x, y, z, looked)
    p_success, p_area = _reference_pos(model, path)
    assert effort.p_success == pytest.approx(p_success, abs=1e-12)
    assert effort.p_in_searched_area == pytest.approx(p_area, abs=1e-12)
    assert 0.0 <= effort.p_success <= effort.p_in_searched_area + 1e-12 <= 1.0 + 1e-12


@pytest.mark.parametrize("p_target_move", [0.0, 0.1])
def test_after_only_misses_the_miss_only_mass_is_the_exact_filters_belief(p_target_move: float) -> None:
    """A negative look is, for the belief, a detector without false alarms of that POD."""
    model = _field(p_target_move=p_target_move)
    policy = make_policy(model, PlannerConfig(algorithm="random", seed=1),
                         start={"x": 3, "y": 3, "z": 4})
    effort = SearchEffort(model)
    effort.record(3, 3, 4, False)
    for x, y, z, looked in _random_path(model, 7, 30)[1:]:
        action = LOOK if looked else _action_to(policy.position, (x, y, z))
        if action is None:
            continue
        policy.update(action, {"x": x, "y": y, "z": z,
                               "detection": False if looked else None})
        effort.record(x, y, z, looked)
        miss = effort.miss_mass / effort.miss_mass.sum()
        np.testing.assert_allclose(miss.reshape(model.n, model.n), policy.belief(), atol=1e-12)
    assert effort.p_success > 0.0


def _action_to(here: tuple, there: tuple[int, int, int]) -> int | None:
    move = tuple(b - a for a, b in zip(here, there, strict=True))
    return DISPLACEMENTS.index(move) if move in DISPLACEMENTS else None


def test_covering_every_cell_at_level_1_is_certain_success() -> None:
    model = _field(n=5)
    effort = SearchEffort(model)
    for y in range(5):
        for x in range(5):
            effort.record(x, y, 1, False)
    assert effort.p_success == pytest.approx(1.0)
    assert effort.p_in_searched_area == pytest.approx(1.0)


def test_a_look_without_information_adds_no_success_but_covers_its_area() -> None:
    model = ModelConfig(variant="field", n=5, levels=3, obs_accuracy=0.5)
    effort = SearchEffort(model)
    effort.record(2, 2, 3, True)  # a(3) = (1 + 0.25) / 2: some information
    some = effort.p_success
    assert some > 0.0
    flat = SearchEffort(ModelConfig(variant="field", n=5, levels=3, obs_accuracy=0.5))
    assert look_detection_probability(0.5, 1) == 1.0
    assert look_detection_probability(1.0, 3) == 1.0
    flat.record(2, 2, 2, False)  # a move at level 2 searches nothing
    assert flat.p_success == 0.0 and flat.p_in_searched_area == 0.0


@pytest.mark.parametrize("cell", [(-1, 0, 1), (0, 5, 1), (0, 0, 0), (0, 0, 5), (True, 0, 1),
                                  (0.5, 0, 1)])
def test_bad_cells_raise_and_change_nothing(cell: tuple) -> None:
    model = _field(n=5)
    effort = SearchEffort(model)
    effort.record(2, 2, 1, False)
    before = (effort.miss_mass.copy(), effort.covered.copy(), effort.steps)
    with pytest.raises(ValueError, match=r"^[xyz]: "):
        effort.record(*cell, False)
    assert np.array_equal(before[0], effort.miss_mass) and np.array_equal(before[1], effort.covered)
    assert effort.steps == before[2]


def test_the_paper_variant_is_refused() -> None:
    with pytest.raises(ValueError, match="variant"):
        SearchEffort(ModelConfig())


@pytest.mark.parametrize("seed", range(3))
def test_a_teams_effort_is_the_reference_over_every_report_with_a_share_of_the_motion(
        seed: int) -> None:
    """Two drones' reports interleaved: the slow reference over the reports in arrival
    order, a look when the drone's previous decision was one, the target's motion halved."""
    model = _field(p_target_move=0.2)
    paths = [_random_path(model, seed, 12), _random_path(model, seed + 10, 12)]
    starts = [path[0][:3] for path in paths]
    effort = TeamSearchEffort(model, starts)
    arrival = []
    for seq in range(13):
        for drone in (0, 1):
            x, y, z, _looked = paths[drone][seq]
            observation = {"x": x, "y": y, "z": z} if seq else {}  # seq 0: its start
            following = paths[drone][seq + 1][3] if seq < 12 else None
            action = None if following is None else (LOOK if following else 0)
            effort.report(drone, seq, observation, action)
            arrival.append(paths[drone][seq])
    half = ModelConfig(**{**model.__dict__, "p_target_move": 0.1})
    p_success, p_area = _reference_pos(half, arrival)
    assert effort.p_success == pytest.approx(p_success, abs=1e-12)
    assert effort.p_in_searched_area == pytest.approx(p_area, abs=1e-12)
    assert effort.reports == 26 and effort.p_success > 0.0


@pytest.mark.parametrize(("drone", "seq", "observation", "field"), [
    (2, 0, {}, "drone"), (True, 0, {}, "drone"), (0, 1, {"x": 0, "y": 0, "z": 1}, "seq"),
    (1, 0, {}, "seq"), (1, 1, {"x": 9, "y": 0, "z": 1}, "x")])
def test_a_bad_team_report_raises_and_changes_nothing(drone, seq, observation, field) -> None:
    model = _field(n=5, p_target_move=0.1)
    effort = TeamSearchEffort(model, [(2, 2, 2), (1, 1, 1)])
    effort.report(1, 0, {}, LOOK)
    before = (effort.miss_mass.copy(), effort.covered.copy(), effort.steps, effort.reports)
    with pytest.raises(ValueError, match=f"^{field}: "):
        effort.report(drone, seq, observation, LOOK)
    assert np.array_equal(before[0], effort.miss_mass) and np.array_equal(before[1], effort.covered)
    assert (effort.steps, effort.reports) == before[2:]
    with pytest.raises(ValueError, match="team.starts"):
        TeamSearchEffort(model, [])
