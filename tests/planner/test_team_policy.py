"""The asynchronous team policy (`planner.team_policy.TeamPolicy`): one drone at a time."""

from __future__ import annotations

import numpy as np
import pytest

from planner.config import EAST, LOOK, WEST, ModelConfig, PlannerConfig
from planner.policy import make_policy
from planner.team import intended_cell
from planner.team_policy import TeamPolicy


def field(n: int = 9, levels: int = 3, **extra) -> ModelConfig:
    return ModelConfig.from_dict({"variant": "field", "n": n, "levels": levels, "p_move": 1.0,
                                  "obs_accuracy": 0.85, "max_steps": 200, **extra})


def team(model: ModelConfig, starts, algorithm: str = "team-search", seed: int = 1) -> TeamPolicy:
    planner = PlannerConfig(algorithm=algorithm, time_ms=None, seed=seed)
    return TeamPolicy(model, planner, len(starts), starts)


def report(model: ModelConfig, cell, action: int, target, rng) -> dict:
    """What a drone reports after `action` from `cell` (p_move 1: it lands where commanded)."""
    after = intended_cell(model.n, model.n_levels, tuple(cell), action)
    if after[2] == 1 and after[:2] == tuple(target):
        return {"found": True, "x": after[0], "y": after[1], "z": 1}
    detection = None
    if action == LOOK:
        x, y, z = cell
        inside = abs(x - target[0]) <= z - 1 and abs(y - target[1]) <= z - 1
        right = rng.random() < 0.5 * (1 + model.obs_accuracy ** (z - 1))
        detection = inside == right
    return {"x": after[0], "y": after[1], "z": after[2], "detection": detection}


def fly(policy: TeamPolicy, model: ModelConfig, target, order_seed: int, rounds: int = 400
        ) -> list[tuple[int, int]]:
    """Drones step in a seeded random order until one finds the target; every decision is
    checked against the rule. Returns the (drone, action) sequence."""
    rng = np.random.default_rng(order_seed)
    decided: list[tuple[int, int]] = []
    pending: dict[int, int] = {}
    for i in range(policy.drones):
        decision = policy.act(i)
        pending[i] = decision.action
        decided.append((i, decision.action))
    for _ in range(rounds):
        i = int(rng.integers(policy.drones))
        cell = policy.cells[i]
        observation = report(model, cell, pending[i], target, rng)
        policy.update(i, pending[i], observation)
        if policy.done:
            break
        cells = [c for c in policy.cells if c is not None]
        assert len(set(cells)) == len(cells), "two drones in one cell and level"
        decision = policy.act(i)
        wanted = tuple(decision.stats["reservation"])
        assert list(wanted) not in decision.stats["reserved"]
        for j in range(policy.drones):
            if j != i:
                assert wanted != policy.cells[j] and wanted != policy.reservations[j]
        pending[i] = decision.action
        decided.append((i, decision.action))
    return decided


def test_a_team_of_one_decides_as_field_search() -> None:
    # A prior without symmetries: ties between mirror-image moves would fall to rounding.
    prior = np.random.default_rng(11).random(121) + 0.1
    model = field(n=11, levels=4, p_target_move=0.05, prior=prior.tolist())
    start = (3, 6, 4)
    single = make_policy(model, "field-search", time_ms=None,
                         start={"x": 3, "y": 6, "z": 4})
    one = team(model, [start])
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    target = (1, 9)
    for _ in range(60):
        a = single.act().action
        b = one.act(0).action
        assert a == b
        x, y, z = single.position
        obs_a = report(model, (x, y, z), a, target, rng_a)
        obs_b = report(model, one.cells[0], b, target, rng_b)
        assert obs_a == obs_b
        single.update(a, obs_a)
        one.update(0, b, obs_b)
        np.testing.assert_allclose(one.belief(), single.belief(), rtol=1e-9, atol=1e-15)
        if single.done:
            break
    assert one.done == single.done


def test_a_walking_target_walks_per_round_of_drone_steps() -> None:
    """Each drone's report predicts p_target_move / k: the single-drone filter's prediction
    with that probability (drone 1 above level 1, so nothing else is emptied)."""
    p, k = 0.2, 2
    model = field(p_target_move=p)
    pair = team(model, [(4, 4, 3), (2, 2, 2)])
    slower = make_policy(field(p_target_move=p / k), "field-search", time_ms=None,
                         start={"x": 4, "y": 4, "z": 3})
    pair.update(0, LOOK, {"x": 4, "y": 4, "z": 3, "detection": False})
    slower.update(LOOK, {"x": 4, "y": 4, "z": 3, "detection": False})
    np.testing.assert_allclose(pair.belief(), slower.belief(), rtol=1e-12)


@pytest.mark.parametrize("algorithm", ["team-search", "sector-lawnmower"])
@pytest.mark.parametrize("drones", [2, 3])
def test_drones_stepping_at_their_own_pace_never_break_the_rule(algorithm, drones) -> None:
    model = field(n=9, levels=3, p_target_move=0.05)
    starts = [(4, 4, 3), (4, 4, 2), (4, 4, 1)][:drones]
    policy = team(model, starts, algorithm)
    decided = fly(policy, model, target=(8, 0), order_seed=drones)
    assert policy.done, "the team did not find a target in a 9x9 field in 400 steps"
    assert {i for i, _ in decided} == set(range(drones))


def test_the_same_arrivals_give_the_same_decisions() -> None:
    model = field(n=9, levels=3, p_target_move=0.05)
    starts = [(0, 0, 3), (8, 8, 3)]
    first = fly(team(model, starts), model, target=(6, 2), order_seed=5, rounds=60)
    again = fly(team(model, starts), model, target=(6, 2), order_seed=5, rounds=60)
    assert first == again


def test_a_report_that_cannot_happen_changes_nothing() -> None:
    model = field()
    policy = team(model, [(4, 4, 1), (5, 4, 1)])
    policy.act(0)
    before = (policy.belief(), list(policy.cells), list(policy.reservations))
    bad = [
        (0, EAST, {"x": 6, "y": 4, "z": 1, "detection": None}, "cannot be at"),  # two cells
        (0, EAST, {"x": 5, "y": 4, "z": 1, "detection": None}, "drone 1 holds"),
        (0, LOOK, {"x": 4, "y": 4, "z": 1, "detection": None}, "a look reports"),
        (0, WEST, {"x": 3, "y": 4, "z": 1, "detection": True}, "a move reports"),
        (0, WEST, {"x": 3, "y": 4}, "x, y and z"),
        (2, WEST, {"x": 3, "y": 4, "z": 1}, "drone: 2"),
    ]
    for drone, action, observation, message in bad:
        with pytest.raises(ValueError, match=message):
            policy.update(drone, action, observation)
        after = (policy.belief(), list(policy.cells), list(policy.reservations))
        np.testing.assert_array_equal(after[0], before[0])
        assert after[1:] == before[1:]


def test_a_quiet_drone_keeps_its_cell_and_reservation_and_a_landed_one_frees_them() -> None:
    model = field()
    policy = team(model, [(4, 4, 1), (0, 0, 1)])
    reservation = policy.act(1).stats["reservation"]
    decision = policy.act(0)
    rng = np.random.default_rng(0)
    # drone 1 goes quiet: drone 0 flies on, and plans around its cell and reservation.
    for _ in range(6):
        policy.update(0, decision.action, report(model, policy.cells[0], decision.action,
                                                 (8, 8), rng))
        decision = policy.act(0)
        assert [0, 0, 1] in decision.stats["reserved"]
        assert reservation in decision.stats["reserved"]
    policy.release(1)
    assert policy.cells[1] is None and policy.reservations[1] is None
    assert policy.others(0) == []
    with pytest.raises(ValueError, match="landed"):
        policy.act(1)


def test_team_planners_are_not_single_drone_policies_and_the_reverse() -> None:
    model = field()
    with pytest.raises(ValueError, match="plans a team"):
        make_policy(model, "team-search")
    with pytest.raises(ValueError, match="a team flies one of"):
        TeamPolicy(model, PlannerConfig(algorithm="field-search"), 2, [(0, 0, 1), (1, 0, 1)])
    with pytest.raises(ValueError, match="starts"):
        team(model, [(0, 0, 1), (0, 0, 1)])
    with pytest.raises(ValueError, match="drones"):
        TeamPolicy(model, PlannerConfig(algorithm="team-search"), 5, [(i, 0, 1) for i in range(5)])
