"""What a drone reports, checked against its mission before the planner sees it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from planner.config import ModelConfig, Observation
from service.errors import from_value_error, invalid
from service.schemas import check_start


def check_observation(model: ModelConfig, seq: int, data: Mapping[str, Any]) -> Observation:
    """The observation for decision `seq`, or a 422 naming the field that does not fit."""
    try:
        observation = Observation.from_dict(dict(data))
    except ValueError as error:
        raise from_value_error(error, "observation") from None
    if model.variant == "paper":
        for name in ("x", "y"):
            if getattr(observation, name) is not None:
                raise invalid(f"observation.{name}: the paper variant reports the level z only",
                              f"observation.{name}")
    if seq == 0 or observation.found:
        return observation
    needed = ("z",) if model.variant == "paper" else ("x", "y", "z")
    for name in needed:
        if getattr(observation, name) is None:
            raise invalid(f"observation.{name}: required after a step in the {model.variant} "
                          "variant", f"observation.{name}")
    bounds = {"x": (0, model.n - 1), "y": (0, model.n - 1), "z": (1, model.n_levels)}
    for name in needed:
        low, high = bounds[name]
        value = getattr(observation, name)
        if not low <= value <= high:
            raise invalid(f"observation.{name}: {value} is outside [{low}, {high}]",
                          f"observation.{name}")
    return observation


def effective_start(model: ModelConfig, start: Mapping[str, Any] | None,
                    observation: Observation) -> dict[str, Any] | None:
    """The start the planner is reset to at seq 0: the mission's, checked against what the
    drone reports there (which may also supply it)."""
    merged = dict(start or {})
    if observation.detection is not None:
        raise invalid("observation.detection: there is no detection at the start (seq 0)",
                      "observation.detection")
    reported = {k: v for k in ("x", "y", "z") if (v := getattr(observation, k)) is not None}
    for name, value in reported.items():
        if name in merged and merged[name] != value:
            raise invalid(f"observation.{name}: the drone reports {value} at the start, the "
                          f"mission was created with start.{name} = {merged[name]}",
                          f"observation.{name}")
    merged.update(reported)
    if merged:
        try:
            check_start(model, merged)
        except ValueError as error:
            raise from_value_error(error) from None
    return merged or None
