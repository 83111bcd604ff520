"""The field search's diagnosis: traces fly the bench's episodes, and the figures count them."""

from __future__ import annotations

from planner.config import LOOK, ModelConfig, PlannerConfig
from planner.field_policy import FieldSearchPolicy
from planner.field_search import FieldSearchSettings
from planner.models import DET_NEGATIVE, DET_POSITIVE
from research.episodes import run_episode
from research.field_diagnosis import Step, Trace, diagnose, format_report, phase_of, trace_episode


def test_a_trace_flies_the_benchmarks_episode_and_its_phases_add_up() -> None:
    model = ModelConfig(variant="field", n=9, levels=3, max_steps=60, p_target_move=0.05)
    planner = PlannerConfig.from_dict({"algorithm": "field-search", "seed": 3,
                                       "simulations": 4000, "time_ms": None})
    policy = FieldSearchPolicy(model, planner, settings=FieldSearchSettings(candidates=8))
    traces = [trace_episode(model, planner, i, policy) for i in range(4)]
    records = [run_episode(model, planner, i, policy=policy) for i in range(4)]
    assert [(len(t.steps), t.found) for t in traces] == [(r.steps, r.found) for r in records]
    assert [sum(s.action == LOOK for s in t.steps) for t in traces] == [r.looks for r in records]
    figures = diagnose(traces, model.max_steps)
    assert sum(count for count, _ in figures["phases"].values()) == sum(r.steps for r in records)
    assert figures["looks"] == sum(r.looks for r in records)
    assert figures["true_sightings"] + figures["false_alarms"] <= figures["looks"]
    assert "false alarms" in format_report("tiny", figures)


def _step(x, y, z, action, detection=0, macro="", mass=0.0, tx=0, ty=0) -> Step:
    return Step(x, y, z, tx, ty, action, macro, detection, 0.01, 5, mass)


def test_false_alarms_misses_and_phases_are_counted_from_the_trace() -> None:
    steps = (
        _step(5, 5, 3, 4, macro="look (5, 5) at z=3"),                # climb to a look
        _step(5, 5, 3, 0, macro="look (5, 6) at z=3"),                # cross to a look
        _step(5, 6, 3, LOOK, DET_POSITIVE, macro="look (5, 6) at z=3"),  # target at (0, 0): false
        _step(5, 6, 3, 5, macro="tour from (5, 6)"),                  # descend for a tour
        _step(5, 6, 2, 5, macro="tour from (5, 6)"),
        _step(5, 6, 1, 2, macro="tour from (5, 6)"),                  # tour at level 1
        _step(1, 1, 2, LOOK, DET_NEGATIVE, macro="look (1, 1) at z=2"),  # the target inside: a miss
    )
    trace = Trace(0, 9, False, steps, ((2, 3, True),))
    figures = diagnose([trace], 300)
    phases = {p: c for p, (c, _) in figures["phases"].items()}
    assert phases == {"climb/descend to a look": 1, "cross to a look": 1, "look": 2,
                      "descend for a tour": 2, "tour at level 1": 1, "other": 0}
    assert figures["false_alarms"] == 1 and figures["true_sightings"] == 0
    assert figures["false_alarm_cost"][0] == 3 and figures["false_alarm_level1"][0] == 1
    assert figures["misses"] == 1 and figures["searches_with_a_miss"] == 1
    assert figures["steps_after_first_miss"][0] == 300 - 6 - 1
    assert figures["steps_to_first_cover"][0] == 6 and figures["never_covered"] == 0
    assert figures["first_cover_to_find"][3] == 0  # not found: no localisation time
    assert phase_of(_step(3, 3, 1, 1)) == "tour at level 1"  # a policy without macros
