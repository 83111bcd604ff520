"""A mission's search effort: rebuilt from the logged steps, it equals the one carried along."""

from __future__ import annotations

import pytest

from planner.config import ACTION_NAMES, LOOK, ModelConfig
from planner.world import SearchWorld
from service.effort import effort_through
from service.store import StoredStep

MODEL = ModelConfig(variant="field", n=7, levels=3, p_target_move=0.05, obs_accuracy=0.8,
                    prior=tuple(1.0 + i % 5 for i in range(49)))


def _flown(steps_wanted: int) -> list[StoredStep]:
    world = SearchWorld(MODEL, seed=4, start={"x": 2, "y": 5, "z": 3}, target=(6, 0))
    observation = {"z": 3}  # the start as a drone may send it: the mission supplies x and y
    steps = []
    for seq in range(steps_wanted):
        action = LOOK if seq % 3 == 1 else (seq // 2) % 6
        steps.append(StoredStep(seq=seq, observation=observation, action=action, state="flying",
                                stats={}, received_at=0.0, decided_at=0.0))
        observation, _, done = world.step(ACTION_NAMES[action])
        assert not done
    return steps


def test_rebuilt_from_the_log_equals_the_effort_carried_step_by_step() -> None:
    steps = _flown(25)
    start = {"x": 2, "y": 5}
    carried = None
    for step in steps:
        carried = effort_through(MODEL, start, carried, steps, step.seq, step.observation)
        rebuilt = effort_through(MODEL, start, None, steps, step.seq, step.observation)
        assert rebuilt.summary() == pytest.approx(carried.summary(), abs=1e-15)
        assert carried.steps == step.seq + 1
    assert carried.p_success > 0.0


def test_an_effort_ahead_of_the_log_is_rebuilt_not_recorded_twice() -> None:
    """A step whose log write failed advanced the effort; its retry must not count it twice."""
    steps = _flown(6)
    start = {"x": 2, "y": 5}
    effort = None
    for step in steps[:5]:
        effort = effort_through(MODEL, start, effort, steps, step.seq, step.observation)
    once = effort_through(MODEL, start, effort, steps, 5, steps[5].observation).summary()
    retried = effort_through(MODEL, start, effort, steps, 5, steps[5].observation).summary()
    assert retried == pytest.approx(once, abs=1e-15)


def test_the_paper_variant_has_no_effort() -> None:
    assert effort_through(ModelConfig(), None, None, [], 0, {"z": 4}) is None
