"""A field mission's search effort per step: the probability of success so far and the
probability that the target is inside the area searched so far (`planner.search_effort`).

Kept beside the planner, not in it: it follows what the drone reported (its cell after each
step, and whether the step was a look), so a fallback planner, a rebuild from the log or a
retried step leave it right. When it is not at the step's seq (a restart, a step retried
after a failed log write) it is rebuilt from the mission's logged steps: one cheap pass.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from planner.config import LOOK, ModelConfig, Observation, default_start
from planner.search_effort import SearchEffort
from service.observations import effective_start
from service.store import StoredStep


def _cell(model: ModelConfig, start: Mapping[str, Any] | None, seq: int,
          observation: Mapping[str, Any]) -> tuple[int, int, int] | None:
    """The drone's cell after step `seq`; at seq 0 the start the planner was reset to."""
    if seq == 0:
        merged = {**default_start(model).to_dict(),
                  **(effective_start(model, start, Observation.from_dict(observation)) or {})}
        observation = merged
    cell = tuple(observation.get(k) for k in ("x", "y", "z"))
    if all(isinstance(v, int) and not isinstance(v, bool) for v in cell):
        return cell  # type: ignore[return-value]
    return None  # a "found" report may carry no cell: the search is over then


def effort_through(model: ModelConfig, start: Mapping[str, Any] | None,
                   effort: SearchEffort | None, steps: Sequence[StoredStep], seq: int,
                   observation: Mapping[str, Any]) -> SearchEffort | None:
    """The mission's effort after step `seq` (whose observation is `observation`): the one
    given if it is at `seq`, else rebuilt from `steps[:seq]`. None for the paper variant."""
    if model.variant != "field":
        return None

    def record(effort: SearchEffort, at: int, reported: Mapping[str, Any]) -> None:
        cell = _cell(model, start, at, reported)
        if cell is not None:
            effort.record(*cell, at > 0 and steps[at - 1].action == LOOK)

    if effort is None or effort.steps != seq:
        effort = SearchEffort(model)
        for step in steps[:seq]:
            record(effort, step.seq, step.observation)
    record(effort, seq, observation)
    return effort
