"""A new mission's configuration: the body's model and planner as the planner reads them,
held to this service's limits (caps, cost, algorithms of this build, the policy folder)."""

from __future__ import annotations

from collections.abc import Set
from typing import TYPE_CHECKING, Any

from planner.config import DEFAULT_ALGORITHMS, ModelConfig, PlannerConfig, steps_in_budget
from service.admission import refusal
from service.errors import from_value_error, invalid
from service.policies import PolicyLibrary
from service.schemas import MissionCreate
from service.team import check_algorithm, team_block

if TYPE_CHECKING:
    from service.config import Settings


def mission_config(body: MissionCreate, settings: Settings, available_algorithms: Set[str],
                   policies: PolicyLibrary) -> tuple[dict[str, Any], ModelConfig, PlannerConfig]:
    """The config to log with the mission, and its model and planner; a 422 naming the field
    for what the schema alone cannot refuse."""
    model_data = body.model.model_dump(exclude_none=True)
    budget = body.budget.model_dump() if body.budget is not None else None
    if budget is not None:
        flyable = steps_in_budget(budget["battery_minutes"], budget["step_seconds"])
        flight = (f"a {budget['battery_minutes']:g}-minute battery at {budget['step_seconds']:g} s "
                  f"a step flies {flyable} steps")
        if flyable < 1:
            raise invalid(f"budget.battery_minutes: {flight}: not one", "budget.battery_minutes")
        given = model_data.get("max_steps")
        if given is None:
            model_data["max_steps"] = flyable
        elif given > flyable:
            raise invalid(f"model.max_steps: {given} steps cannot be flown: {flight}",
                          "model.max_steps")
    try:
        model = ModelConfig.from_dict(model_data)
    except ValueError as error:
        raise from_value_error(error, "model") from None
    planner_data = body.planner.model_dump(exclude_unset=True)
    nullable = ("time_ms", "simulations", "exploration")
    planner_data = {k: v for k, v in planner_data.items() if v is not None or k in nullable}
    check_algorithm(planner_data, body.team is not None)
    planner_data.setdefault("algorithm", DEFAULT_ALGORITHMS[model.variant])
    if "simulations" in planner_data and "time_ms" not in planner_data:
        planner_data["time_ms"] = None  # a simulations budget alone is deterministic
    try:
        planner = PlannerConfig.from_dict(planner_data)
    except ValueError as error:
        raise from_value_error(error, "planner") from None
    if planner.algorithm == "pomcp":
        from planner.policy import search_leaf_and_guard

        try:
            search_leaf_and_guard(model, planner)
        except ValueError as error:
            raise from_value_error(error, "planner") from None
    caps = (("time_ms", planner.time_ms, settings.max_time_ms),
            ("simulations", planner.simulations, settings.max_simulations),
            ("max_nodes", planner.max_nodes, settings.max_nodes),
            ("particles", planner.particles, settings.max_particles))
    for name, value, cap in caps:
        if value is not None and value > cap:
            raise invalid(f"planner.{name}: {value} is over this service's limit of {cap}",
                          f"planner.{name}")
    refused = refusal(model, planner, settings.max_decision_s, settings.cost_scale)
    if refused is not None:
        raise invalid(refused[1], refused[0])
    if planner.algorithm == "alpha-vectors":
        assert planner.policy_file is not None
        if model.variant != "paper":
            raise invalid("planner.algorithm: alpha-vectors flies the paper variant only "
                          "(SARSOP policies are solved for `uav-search export-pomdp`'s paper "
                          "model)", "planner.algorithm")
        policies.path_of(planner.policy_file)  # a folder, and a bare name: else 422
    if planner.algorithm not in available_algorithms:
        raise invalid(f"planner.algorithm: {planner.algorithm!r} is not available in this "
                      f"build (available: {sorted(available_algorithms)})", "planner.algorithm")
    team = team_block(body, model) if body.team is not None else None
    start = body.start.model_dump(exclude_none=True) if body.start is not None else None
    field_block = body.field.model_dump() if body.field is not None else None
    config = {"model": model.to_dict(), "planner": planner.to_dict(), "start": start or None,
              "field": field_block}
    if budget is not None:
        config["budget"] = budget
    if team is not None:
        config["team"] = team
    return config, model, planner
