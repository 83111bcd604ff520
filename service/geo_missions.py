"""A field mission created from an `area` block: laid out by `geo`, then created the usual
way.

The area becomes the model's n, levels and prior, the `field` block and (unless given) the
start cell; the mission is then checked and created as any other, and the area's record is
kept in its config (`config.area`) for exports and reports. Errors name the `area` field
they come from, also when the planner's own checks refuse what the area led to (a grid too
large for this service's decision ceiling is `area.cell_m`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from geo.area import GeoInputError
from geo.plan import plan_area
from planner.config import ModelConfig, PlannerConfig
from service.errors import ApiError, invalid
from service.schemas import FieldIn, MissionCreate, StartIn

MissionParts = tuple[dict[str, Any], ModelConfig, PlannerConfig]

# What an area mission takes from the area; the body may not give them itself.
DERIVED_MODEL_FIELDS = ("n", "levels", "prior")
# The planner's or manager's fields that an area sets, and the area field to blame instead.
BLAME = {"model.n": "area.cell_m", "model.levels": "area.levels", "model.prior": "area",
         "field": "area"}


def expand(body: MissionCreate) -> tuple[MissionCreate, dict[str, Any]]:
    """The same mission as a plain field body, and the area's record; 422 on bad input."""
    area = body.area
    assert area is not None
    if body.field is not None:
        raise invalid("field: give either area or field, not both (an area mission builds "
                      "its field block from the area)", "field")
    model = body.model
    if "variant" in model.model_fields_set and model.variant != "field":
        raise invalid("model.variant: a mission from an area flies the field variant",
                      "model.variant")
    for name in DERIVED_MODEL_FIELDS:
        if getattr(model, name) is not None:
            raise invalid(f"model.{name}: a mission from an area takes {name} from the area; "
                          "leave it out", f"model.{name}")
    start = body.start.model_dump(exclude_none=True) if body.start is not None else None
    try:
        plan = plan_area(area.model_dump(), start)
    except GeoInputError as error:
        raise invalid(str(error), error.field) from None
    # A team given each drone's start takes no mission start from the area.
    own_starts = body.team is not None and body.team.starts is not None
    expanded = body.model_copy(update={
        "model": model.model_copy(update={"variant": "field", "n": plan.grid.n,
                                          "levels": plan.levels, "prior": list(plan.prior)}),
        "field": FieldIn(**plan.field),
        "start": body.start if own_starts else StartIn(**plan.start),
        "area": None,
    })
    return expanded, plan.record


def _blamed(error: ApiError, n: int) -> ApiError:
    field = error.field or ""
    for own, area_field in BLAME.items():
        if field == own or field.startswith(own + ".") or field.startswith(own + "["):
            return invalid(f"{area_field}: the area's grid is {n} x {n} cells; "
                           f"{error.message}", area_field, **error.extra)
    return error


def area_mission_config(mission_config: Callable[[MissionCreate], MissionParts],
                        body: MissionCreate) -> MissionParts:
    """`mission_config` (the checks of a mission body) for a body with an `area`: the area
    laid out as the grid first, and the checks' errors named by the area's fields."""
    expanded, record = expand(body)
    assert expanded.model.n is not None
    try:
        config, model, planner = mission_config(expanded)
    except ApiError as error:
        raise _blamed(error, expanded.model.n) from None
    config["area"] = record
    return config, model, planner
