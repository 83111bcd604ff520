"""The policy interface, its bad-input rules, and the article's baselines."""

from __future__ import annotations

import numpy as np
import pytest

from planner import ACTION_NAMES, ModelConfig, make_policy
from planner.baselines import HeuristicController
from planner.config import DOWN, LOOK, UP, PlannerConfig
from planner.world import SearchWorld

ALGORITHMS = ["pomcp", "heuristic", "random"]


def fly(policy, world: SearchWorld, limit: int = 400) -> int:  # noqa: ANN001
    steps = 0
    while not policy.done and steps < limit:
        decision = policy.act()
        assert 0 <= decision.action < 7 and decision.action_name == ACTION_NAMES[decision.action]
        observation, _, _ = world.step(decision.action)
        policy.update(decision.action, observation)
        steps += 1
    return steps


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("variant", ["paper", "field"])
def test_every_algorithm_finds_the_target(algorithm: str, variant: str) -> None:
    model = ModelConfig(variant=variant, n=5, p_move=0.94)
    world = SearchWorld(model, seed=4)
    start = {k: v for k, v in world.start_observation().items() if k != "detection"}
    policy = make_policy(model, algorithm, time_ms=None, simulations=400, seed=2, start=start)
    steps = fly(policy, world, limit=2000)
    assert policy.done and world.done
    assert policy.steps == steps
    belief = policy.belief()
    assert belief.shape == (5, 5) and belief.sum() == pytest.approx(1.0)
    assert belief.max() == pytest.approx(1.0)  # collapsed on the target once found
    with pytest.raises(RuntimeError):
        policy.act()


def test_field_belief_is_in_field_coordinates() -> None:
    model = ModelConfig(variant="field", n=5)
    policy = make_policy(model, "heuristic", start={"x": 2, "y": 2, "z": 1})
    heat = policy.belief()
    assert heat[2, 2] == 0.0  # the drone is at level 1 there and has not found it
    policy.update(6, {"x": 2, "y": 2, "z": 1, "detection": False})
    policy.update("east", {"x": 3, "y": 2, "z": 1, "detection": None})
    heat = policy.belief()
    assert heat[2, 3] == 0.0 and heat[2, 2] == 0.0


@pytest.mark.parametrize("action, observation, field", [
    (5, {"z": 6, "detection": None}, "observation"),       # a level two away
    (5, {"z": 4, "detection": True}, "detection"),         # a detection after a move
    (6, {"z": 4, "detection": None}, "detection"),         # a look without one
    (6, {"z": 9, "detection": False}, "observation.z"),    # a level that does not exist
    (7, {"z": 4, "detection": None}, "action"),            # no such action
    (-1, {"z": 4, "detection": None}, "action"),
    ("sideways", {"z": 4, "detection": None}, "action"),
    (0, {"z": "4", "detection": None}, "observation.z"),
    (0, {"z": 4, "detection": None, "colour": 1}, "observation.colour"),
])
def test_bad_updates_raise_and_change_nothing(action, observation, field: str) -> None:  # noqa: ANN001
    policy = make_policy(ModelConfig(), "pomcp", time_ms=None, simulations=50, start={"z": 4})
    before = policy.belief().copy()
    with pytest.raises(ValueError, match=field):
        policy.update(action, observation)
    assert np.array_equal(before, policy.belief())
    assert policy.steps == 0 and policy.where == 4


def test_field_move_to_an_unreachable_cell_is_refused() -> None:
    policy = make_policy(ModelConfig(variant="field", n=7), "random", start={"x": 3, "y": 3, "z": 7})
    with pytest.raises(ValueError, match="observation"):
        policy.update("north", {"x": 3, "y": 5, "z": 7, "detection": None})
    with pytest.raises(ValueError, match="observation.x"):
        policy.update("north", {"x": 9, "y": 4, "z": 7, "detection": None})
    policy.update("north", {"x": 3, "y": 4, "z": 7, "detection": None})
    assert policy.position == (3, 4, 7)


@pytest.mark.parametrize("fields, name", [
    ({"time_ms": -5}, "time_ms"), ({"simulations": 0}, "simulations"),
    ({"algorithm": "sarsop"}, "algorithm"), ({"time_ms": None, "simulations": None}, "time_ms"),
    ({"leaf": "magic"}, "leaf"), ({"max_nodes": 3}, "max_nodes"), ({"seed": -1}, "seed"),
])
def test_bad_planner_config_names_the_field(fields: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        PlannerConfig(**fields)


def test_bad_start_is_refused() -> None:
    with pytest.raises(ValueError, match="observation.z"):
        make_policy(ModelConfig(), "heuristic", start={"z": 0})
    with pytest.raises(ValueError, match="observation.x"):
        make_policy(ModelConfig(variant="field", n=5), "heuristic", start={"x": 5, "y": 0, "z": 5})


def test_reset_starts_a_new_episode() -> None:
    policy = make_policy(ModelConfig(), "pomcp", time_ms=None, simulations=100, start={"z": 4})
    d = policy.act()
    policy.update(d.action, {"z": {4: 5, 5: 3}.get(d.action, 4),
                             "detection": False if d.action == LOOK else None})
    policy.reset({"z": 2})
    assert policy.steps == 0 and policy.where == 2 and not policy.done
    assert np.allclose(policy.belief(), 1 / 49)


def test_heuristic_follows_the_article() -> None:
    controller = HeuristicController(levels=7, field_size=None)
    assert controller.act(3, (None, None)) == LOOK
    controller.observe(LOOK, False)
    assert controller.act(3, (None, None)) == UP         # not yet seen: ascend
    controller.observe(UP, None)
    controller.observe(LOOK, True)
    assert controller.act(4, (None, None)) == DOWN       # seen: descend
    controller.observe(DOWN, None)
    controller.observe(LOOK, False)                      # lost it: check the ring
    ring = []
    for _ in range(8):
        ring.append(controller.act(3, (None, None)))
        controller.observe(ring[-1], None)
        controller.observe(LOOK, False)
    assert ring == [0, 2, 1, 1, 3, 3, 0, 0]
    assert controller.act(3, (None, None)) == UP         # ring done unseen: ascend again


def test_random_policy_never_looks_and_descends_a_tenth_of_the_time() -> None:
    policy = make_policy(ModelConfig(), "random", seed=3, start={"z": 7})
    actions = [policy._controller.act(k) for k in range(5000)]
    assert LOOK not in actions and UP not in actions
    assert actions.count(DOWN) / 5000 == pytest.approx(0.1, abs=0.015)
