"""`field-search`: the macro-action planner of `planner.field_search` behind the policy interface."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from planner.config import ACTION_NAMES, Decision, ModelConfig, Observation, PlannerConfig
from planner.field_search import FieldSearch, FieldSearchSettings
from planner.policy import SearchPolicy


class FieldSearchPolicy(SearchPolicy):
    """The field variant's macro-action planner, on the exact belief (the filter predicts the
    target's walk every step). The flight budget is the model's `max_steps`: the planner
    sees the steps left of it at every decision."""

    algorithm = "field-search"

    def __init__(self, model: ModelConfig, planner: PlannerConfig,
                 start: Mapping[str, Any] | Observation | None = None,
                 settings: FieldSearchSettings | None = None) -> None:
        if model.variant != "field":
            raise ValueError("planner.algorithm: field-search flies the field variant only")
        if planner.belief != "exact":
            raise ValueError("belief: field-search plans on the exact belief")
        self.settings = settings or FieldSearchSettings()
        self._search: FieldSearch | None = None
        super().__init__(model, planner, start)

    def _reset_algorithm(self) -> None:
        if self._search is None:
            self._search = FieldSearch(self.problem, self.settings)
        self._search.reset()

    def _decide(self) -> Decision:
        assert self._search is not None
        steps_left = max(self.model.max_steps - self.steps, 1)
        action, stats = self._search.plan(self._exact.probabilities, self.where, steps_left,
                                          self.config.simulations, self.config.time_ms,
                                          sighted=bool(self.last_detection))
        stats["action"] = ACTION_NAMES[action]
        return Decision(action, stats)

    @property
    def memory_bytes(self) -> int:
        assert self._search is not None
        return self._search.nbytes
