"""Pydantic schemas of the API contract (`docs/api.md`).

Input schemas check JSON types strictly (no "7" for 7, no 1 for true, no NaN),
forbid unknown keys, and carry the planner's simple ranges so that the OpenAPI
document tells clients what is accepted. Cross-field rules (an odd n in `paper`,
n*n prior weights, a level the drone can reach) stay the planner's own
(`ModelConfig`, `PlannerConfig`, `policy.update`), whose `ValueError` becomes a
422 naming the field, as a range error here does.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationInfo, field_validator

from planner.config import (
    ACTION_NAMES,
    DEFAULT_ALGORITHMS,
    DEFAULT_GUARD,
    LEAF_VALUES,
    MAX_DRONES,
    MAX_N,
    PLANNER_ALGORITHMS,
    POINT_BASED_MAX_N,
    TEAM_ALGORITHMS,
    ModelConfig,
)
from service.geo_schemas import AreaIn

# `preparing`: created, its offline vectors (POMCP's point-based leaf on a new model) being
# solved in a worker process; a first step waits for it (bounded), else 503 `preparing`.
MissionState = Literal["preparing", "ready", "flying", "found", "aborted", "failed", "exhausted"]
# The planner's own lists (one source of truth): a tuple subscript is the Literal of its items.
ActionName = Literal[ACTION_NAMES]  # type: ignore[valid-type]
Variant = Literal["paper", "field"]
# A single drone's algorithms, and a team's (`team` missions: docs/team-search.md).
Algorithm = Literal[PLANNER_ALGORITHMS]  # type: ignore[valid-type]
Leaf = Literal[LEAF_VALUES]  # type: ignore[valid-type]

# A team mission's default: the team search (planner.config lists it first).
DEFAULT_TEAM_ALGORITHM = TEAM_ALGORITHMS[0]

SEQ_MAX = 2**53  # JSON-safe integer range; no real mission gets near it


def _integral(value: Any) -> Any:
    # JSON Schema's "integer" includes 7.0; strict mode alone would refuse it.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def json_int(ge: int, le: int) -> Any:
    """An integer in [ge, le]; the bounds come before the validator so that they reach the
    JSON schema as minimum/maximum."""
    return Annotated[int, Field(ge=ge, le=le), BeforeValidator(_integral)]


class StrictInput(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


class ModelIn(StrictInput):
    """The search model of `docs/model.md`. Only `variant` and what differs from defaults need be given."""

    variant: Variant = "paper"
    n: json_int(3, MAX_N) | None = Field(None, description="cells a side (odd in `paper`)")
    p_move: float | None = Field(None, gt=0.0, le=1.0,
                                 description="probability a move executes as commanded")
    obs_accuracy: float | None = Field(None, ge=0.5, le=1.0, description="detector accuracy base")
    r_found: float | None = Field(None, gt=0.0, le=1e6)
    r_out: float | None = Field(None, ge=-1e6, le=0.0)
    discount: float | None = Field(None, gt=0.0, le=1.0)
    max_steps: json_int(1, 10_000_000) | None = Field(None,
                                      description="steps before the mission is `exhausted`")
    levels: json_int(1, MAX_N) | None = Field(None, description="`field`: flight levels (default n)")
    prior: list[Annotated[float, Field(ge=0.0)]] | None = Field(
        None, max_length=MAX_N * MAX_N, description="`field`: n*n target weights, y major")
    p_target_move: float | None = Field(None, ge=0.0, le=1.0,
                                        description="`field`: target motion per step")


class PlannerIn(StrictInput):
    """How decisions are made. A budget: `time_ms`, `simulations`, or both (first to end)."""

    algorithm: Algorithm | None = Field(
        None, description="default: " + ", ".join(f"{algorithm} on the {variant} variant"
                                                  for variant, algorithm in DEFAULT_ALGORITHMS.items())
        + f"; {DEFAULT_TEAM_ALGORITHM} for a team (`team`), which flies "
        + " or ".join(TEAM_ALGORITHMS) + " only",
        json_schema_extra={"x-default-by-variant": dict(DEFAULT_ALGORITHMS)})
    time_ms: float | None = Field(
        None, gt=0.0, le=3_600_000.0,
        description="ms per decision; default 100 unless `simulations` alone is given")
    simulations: json_int(1, 1_000_000_000) | None = Field(None,
                                        description="simulations per decision (deterministic)")
    seed: json_int(0, 2**63 - 1) | None = Field(None)
    exploration: float | None = Field(None, ge=0.0, le=1e6, description="UCB1 constant")
    max_nodes: json_int(16, 50_000_000) | None = Field(None)
    max_depth: json_int(1, 10_000) | None = Field(None)
    leaf: Leaf | None = Field(
        None, description="POMCP's leaf value; default: point-based on the paper variant up to "
        f"n = {POINT_BASED_MAX_N} (its vectors solve in a worker process: a mission of a new "
        "model is `preparing` meanwhile), else belief")
    guard: float | None = Field(
        None, ge=0.0, le=1e6, description="point-based leaf: keep the vectors' action unless "
        "the search's returns for another beat what it is worth (the larger of its mean "
        f"return and the vectors' value) by this many standard errors (default {DEFAULT_GUARD:g})")
    reuse_tree: bool | None = None
    belief: Literal["exact", "particle"] | None = None
    particles: json_int(10, 10_000_000) | None = Field(None)
    policy_file: str | None = Field(
        None, min_length=1, max_length=255,
        description="`alpha-vectors`: the bare name of a SARSOP .policy file in the service's "
        "policy folder (no path)")


class StartIn(StrictInput):
    """Where the drone starts: `{"z": 4}` in `paper`, `{"x": 3, "y": 3, "z": 7}` in `field`."""

    x: json_int(0, MAX_N - 1) | None = Field(None)
    y: json_int(0, MAX_N - 1) | None = Field(None)
    z: json_int(1, MAX_N) | None = Field(None)


class CellIn(StrictInput):
    """A drone's cell in the field: x, y and the level z."""

    x: json_int(0, MAX_N - 1)
    y: json_int(0, MAX_N - 1)
    z: json_int(1, MAX_N)


class TeamIn(StrictInput):
    """A team of drones over one belief (`docs/team-search.md`): how many, and where each
    starts (default: drone i at the mission's start cell, at level top - i)."""

    drones: json_int(1, MAX_DRONES) = Field(description="drones in the team")
    starts: list[CellIn] | None = Field(
        None, max_length=MAX_DRONES, description="one start cell per drone, pairwise distinct")


class BudgetIn(StrictInput):
    """The flight budget: a battery's minutes at a step's seconds. It sets `model.max_steps`
    (floor(60 x minutes / seconds)), or bounds a `max_steps` given: more steps than the
    battery flies is refused."""

    battery_minutes: float = Field(gt=0.0, le=10_000.0, description="flight time on a charge")
    step_seconds: float = Field(gt=0.0, le=10_000.0, description="seconds one step takes")


class FieldIn(StrictInput):
    """How the grid lies in the vehicle's local NED frame (used by the drone agent)."""

    origin_ned_m: Annotated[list[float], Field(min_length=2, max_length=2)] = [0.0, 0.0]
    heading_deg: float = Field(0.0, ge=-360.0, le=360.0)
    cell_m: float = Field(10.0, gt=0.0, le=10_000.0)
    altitudes_m: list[Annotated[float, Field(gt=0.0, le=10_000.0)]] | None = Field(
        None, max_length=MAX_N, description="one per level, increasing; default from the camera")
    camera_hfov_deg: float = Field(70.0, gt=0.0, lt=180.0)
    min_alt_m: float = Field(5.0, ge=0.0, le=10_000.0)

    @field_validator("altitudes_m")
    @classmethod
    def _increasing(cls, altitudes: list[float] | None) -> list[float] | None:
        if altitudes is not None and any(b <= a for a, b in zip(altitudes, altitudes[1:],
                                                                strict=False)):
            raise ValueError("altitudes must increase with the level")
        return altitudes


def check_start(model: ModelConfig, start: dict[str, Any]) -> None:
    """A start the model's grid holds, else `ValueError("start.<name>: ...")`."""
    if model.variant == "paper":
        extra = sorted(set(start) - {"z"})
        if extra:
            raise ValueError(f"start.{extra[0]}: the paper variant starts from a level z only")
    bounds = {"x": (0, model.n - 1), "y": (0, model.n - 1), "z": (1, model.n_levels)}
    for name, value in start.items():
        low, high = bounds[name]
        if not low <= value <= high:
            raise ValueError(f"start.{name}: {value} is outside [{low}, {high}]")


def _model_of(info: ValidationInfo) -> ModelConfig | None:
    """The body's model as the planner reads it; None when it is refused (its own error
    is answered then, by the schema or by `ModelConfig`)."""
    model = info.data.get("model")
    if model is None:
        return None
    try:
        return ModelConfig.from_dict(model.model_dump(exclude_none=True))
    except (ValueError, TypeError):
        return None


class MissionCreate(StrictInput):
    model: ModelIn
    planner: PlannerIn = PlannerIn()
    start: StartIn | None = None
    field: FieldIn | None = None
    budget: BudgetIn | None = Field(None, description="the flight budget: it sets or bounds "
                                    "model.max_steps")
    area: AreaIn | None = Field(None, description="a search area on the map instead of "
                                "`field` and model.n/levels/prior (docs/geo.md)")
    team: TeamIn | None = Field(None, description="`field`: several drones over one belief, "
                                "each with its own token, steps and link")

    @field_validator("start")
    @classmethod
    def _start_on_the_grid(cls, start: StartIn | None, info: ValidationInfo) -> StartIn | None:
        model = _model_of(info)
        if start is not None and model is not None:
            check_start(model, start.model_dump(exclude_none=True))
        return start

    @field_validator("field")
    @classmethod
    def _one_altitude_a_level(cls, block: FieldIn | None, info: ValidationInfo) -> FieldIn | None:
        model = _model_of(info)
        if block is not None and block.altitudes_m is not None and model is not None:
            if len(block.altitudes_m) != model.n_levels:
                raise ValueError(f"field.altitudes_m: expected {model.n_levels} altitudes (one "
                                 f"per level), got {len(block.altitudes_m)}")
        return block


class ObservationIn(StrictInput):
    """What the drone saw after the last action; `{"found": true}` when it reached the target."""

    x: json_int(0, MAX_N - 1) | None = Field(None)
    y: json_int(0, MAX_N - 1) | None = Field(None)
    z: json_int(1, MAX_N) | None = Field(None)
    detection: bool | None = None
    found: bool | None = None


class StepIn(StrictInput):
    seq: json_int(0, SEQ_MAX) = Field(description="the decision this observation asks for")
    observation: ObservationIn = ObservationIn()


# What the operator may ask of the drone's agent (`docs/agent.md`, the command frame).
OperatorCommand = Literal["hold", "resume", "return", "land", "release"]


class CommandIn(StrictInput):
    """An operator's command for the mission's drone, forwarded over its link."""

    command: OperatorCommand
    by: str = Field("operator", min_length=1, max_length=40,
                    pattern=r"^[A-Za-z0-9][A-Za-z0-9 ._@-]*$",
                    description="who asks (a short name, logged and shown); default operator")


class CommandAccepted(BaseModel):
    """The command was logged and handed to the drone's link; the agent's answer comes as a
    `command` event (telemetry with `event: "command"` and this `id`)."""

    id: int = Field(description="the command's id, echoed by the agent's answer")
    mission_id: str
    command: OperatorCommand
    by: str
    at: float


# The answers below allow extra keys: a team mission's carry `drone`, `reserved`, `drones`,
# `team`, `tokens` (declared in the Team* models), a single drone's carry none of them.
_OPEN = ConfigDict(extra="allow")


class DecisionOut(BaseModel):
    """Decision `seq`; `action` is null once the mission has ended (see `state`). A team
    mission's decision also has `drone` and `reserved` (`TeamDecisionOut`)."""

    model_config = _OPEN

    seq: int
    action: ActionName | None
    action_index: int | None
    state: MissionState
    stats: dict[str, Any] = Field(default_factory=dict)


class TeamDecisionOut(DecisionOut):
    """Decision `seq` of one drone of a team mission; `action` is null once the mission has
    ended or this drone is done (`stats.drone_state`: `stopped` by the operator, or
    `exhausted` at max_steps)."""

    drone: int = Field(description="the drone this decision is for")
    reserved: list[list[int]] = Field(
        description="cells [x, y, z] the other drones hold or have reserved: never move into one")


class StepRecord(DecisionOut):
    observation: dict[str, Any]
    received_at: float
    decided_at: float


class Belief(BaseModel):
    """P(target in cell) over the n x n grid, indexed `[y][x]` (rows are y)."""

    n: int
    variant: Variant
    seq: int | None = Field(description="the decision this belief was planned from")
    grid: list[list[float]]


class PolicyRecord(BaseModel):
    """The offline policy an `alpha-vectors` mission flies, as recorded at its creation."""

    file: str = Field(description="the file's name in the service's policy folder")
    sha256: str = Field(description="the file's SHA-256 then; a restart refuses another file")


class MissionConfig(BaseModel):
    model_config = _OPEN

    model: dict[str, Any]
    planner: dict[str, Any]
    start: dict[str, Any] | None
    field: dict[str, Any] | None
    budget: dict[str, Any] | None = None
    policy: PolicyRecord | None = None
    area: dict[str, Any] | None = None


class DroneSummary(BaseModel):
    """One drone of a team mission."""

    drone: int
    state: Literal["flying", "stopped", "exhausted", "landed"] = Field(
        description="`stopped` by the operator, `exhausted` at max_steps, `landed` (its cell "
        "freed); else `flying`")
    next_seq: int = Field(description="this drone's next expected `seq`")
    cell: list[int] = Field(description="its last known cell [x, y, z]")
    reserved: list[int] | None = Field(description="the cell it has reserved next, or null")
    link: bool = Field(description="whether its link is open")


class MissionSummary(BaseModel):
    """A mission; a team mission's also has `drones` and `team` (`TeamSummary`)."""

    model_config = _OPEN

    id: str
    state: MissionState = Field(description="`preparing` (offline vectors solving; steps wait, "
                                "then 503 `preparing` with Retry-After), `ready`, `flying`, "
                                "or an end: `found`, `aborted`, `failed` (see `end_reason`), "
                                "`exhausted`")
    step: int = Field(description="observations reported so far, i.e. the next expected `seq`")
    next_seq: int
    next_action: ActionName | None
    variant: Variant
    algorithm: Algorithm
    created_at: float
    updated_at: float
    ended_at: float | None
    end_reason: str | None
    link_connected: bool
    rebuilding: bool = Field(description="replaying its log after a restart; steps wait")


class MissionCreated(MissionSummary):
    """A team mission's also has `tokens` (one per drone; `token` is drone 0's)."""

    token: str = Field(description="the drone's token for this mission; shown only here")
    config: MissionConfig


class TeamMissionSummary(MissionSummary):
    """A team mission's summary: `step` counts every drone's observations; `next_seq` and
    `next_action` are drone 0's; `link_connected` is true while any drone's link is open."""

    drones: int = Field(description="drones in the team")
    team: list[DroneSummary]


class MissionPublic(MissionSummary):
    config: MissionConfig
    last_decision: DecisionOut | None
    history: list[StepRecord]
    belief: Belief | None
    telemetry: dict[str, Any] | None
    events: list[dict[str, Any]] = Field(
        default_factory=list, description="the latest events of the log, oldest first: "
        "operator commands (`source` operator) and what the agent reported (`source` agent)")


class MissionList(BaseModel):
    missions: list[MissionSummary]


class PolicyFile(BaseModel):
    """A `.policy` file of the service's policy folder, as `planner.policy_file` may name it."""

    name: str = Field(description="the bare file name to give as `planner.policy_file`")
    size_bytes: int
    modified: datetime = Field(description="last modification, ISO 8601 UTC")


class PolicyList(BaseModel):
    policies: list[PolicyFile] = Field(description="sorted by name")
    policy_dir_configured: bool = Field(
        description="false: the service has no policy folder, so no alpha-vectors missions")


class TileFolderInfo(BaseModel):
    tiles_dir_configured: bool = Field(
        description="false: the service has no tile folder, so the page has no map tiles")
    zooms: list[int] = Field(description="the zoom levels the folder holds tiles for")
    scheme: Literal["xyz"] = Field(description="`/tiles/{z}/{x}/{y}.png`, y from the north")
    format: Literal["png"]


class ErrorDetail(BaseModel):
    model_config = ConfigDict(extra="allow")

    code: str
    message: str
    field: str | None = None


class ErrorBody(BaseModel):
    error: ErrorDetail


class Health(BaseModel):
    status: Literal["ok", "starting", "failed"]
    detail: str | None = None


def error_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses=` for a route: each listed status answers with `ErrorBody`."""
    descriptions = {
        401: "missing or wrong token",
        403: "token not valid for this mission or route",
        404: "unknown mission",
        409: "conflict: a gap in `seq`, an ended mission, or too many missions",
        413: "body too large",
        422: "invalid input; `field` names it",
        503: "not now, retry (see Retry-After): the service is starting (`not_ready`), the "
             "mission is `preparing` or `rebuilding`, the log cannot be written, or (a command) "
             "the drone's link is not connected (`no_link`)",
    }
    return {s: {"model": ErrorBody, "description": descriptions.get(s, "error")} for s in statuses}
