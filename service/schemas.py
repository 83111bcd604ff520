"""Pydantic schemas of the API contract (`shared/spec/api.md`).

Input schemas check JSON types strictly (no "7" for 7, no 1 for true) and forbid
unknown keys; ranges and cross-field rules are the planner's own (`ModelConfig`,
`PlannerConfig`), whose `ValueError` becomes a 422 naming the field. Keeping one
source of truth for the ranges means the service can never accept what the
planner would refuse, or refuse what it accepts.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

MissionState = Literal["ready", "flying", "found", "aborted", "failed", "exhausted"]
ActionName = Literal["north", "south", "east", "west", "up", "down", "look"]
Variant = Literal["paper", "field"]
Algorithm = Literal["pomcp", "heuristic", "random"]

SEQ_MAX = 2**53  # JSON-safe integer range; no real mission gets near it


class StrictInput(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")


class ModelIn(StrictInput):
    """The search model of `model.md`. Only `variant` and what differs from defaults need be given."""

    variant: Variant = "paper"
    n: int | None = Field(None, description="cells a side (odd in `paper`), 3..101")
    p_move: float | None = Field(None, description="probability a move executes as commanded")
    obs_accuracy: float | None = Field(None, description="detector accuracy base, 0.5..1")
    r_found: float | None = None
    r_out: float | None = None
    discount: float | None = None
    max_steps: int | None = Field(None, description="steps before the mission is `exhausted`")
    levels: int | None = Field(None, description="`field`: flight levels (default n)")
    prior: list[float] | None = Field(None, description="`field`: n*n target weights, y major")
    p_target_move: float | None = Field(None, description="`field`: target motion per step")


class PlannerIn(StrictInput):
    """How decisions are made. A budget: `time_ms`, `simulations`, or both (first to end)."""

    algorithm: Algorithm = "pomcp"
    time_ms: float | None = Field(
        None, description="ms per decision; default 100 unless `simulations` alone is given"
    )
    simulations: int | None = Field(None, description="simulations per decision (deterministic)")
    seed: int | None = None
    exploration: float | None = None
    max_nodes: int | None = None
    max_depth: int | None = None
    leaf: Literal["belief", "mdp", "rollout", "rollout-policy"] | None = None
    reuse_tree: bool | None = None
    belief: Literal["exact", "particle"] | None = None
    particles: int | None = None


class StartIn(StrictInput):
    """Where the drone starts: `{"z": 4}` in `paper`, `{"x": 3, "y": 3, "z": 7}` in `field`."""

    x: int | None = None
    y: int | None = None
    z: int | None = None


class FieldIn(StrictInput):
    """How the grid lies in the vehicle's local NED frame (used by the drone agent)."""

    origin_ned_m: Annotated[list[float], Field(min_length=2, max_length=2)] = [0.0, 0.0]
    heading_deg: float = 0.0
    cell_m: float = 10.0
    altitudes_m: list[float] | None = None
    camera_hfov_deg: float = 70.0
    min_alt_m: float = 5.0


class MissionCreate(StrictInput):
    model: ModelIn
    planner: PlannerIn = PlannerIn()
    start: StartIn | None = None
    field: FieldIn | None = None


class ObservationIn(StrictInput):
    """What the drone saw after the last action; `{"found": true}` when it reached the target."""

    x: int | None = None
    y: int | None = None
    z: int | None = None
    detection: bool | None = None
    found: bool | None = None


class StepIn(StrictInput):
    seq: int = Field(ge=0, le=SEQ_MAX, description="the decision this observation asks for")
    observation: ObservationIn = ObservationIn()


class DecisionOut(BaseModel):
    """Decision `seq`; `action` is null once the mission has ended (see `state`)."""

    seq: int
    action: ActionName | None
    action_index: int | None
    state: MissionState
    stats: dict[str, Any] = Field(default_factory=dict)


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


class MissionConfig(BaseModel):
    model: dict[str, Any]
    planner: dict[str, Any]
    start: dict[str, Any] | None
    field: dict[str, Any] | None


class MissionSummary(BaseModel):
    id: str
    state: MissionState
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


class MissionCreated(MissionSummary):
    token: str = Field(description="the drone's token for this mission; shown only here")
    config: MissionConfig


class MissionPublic(MissionSummary):
    config: MissionConfig
    last_decision: DecisionOut | None
    history: list[StepRecord]
    belief: Belief | None
    telemetry: dict[str, Any] | None


class MissionList(BaseModel):
    missions: list[MissionSummary]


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
        503: "the service is still starting (warming up the planner)",
    }
    return {s: {"model": ErrorBody, "description": descriptions.get(s, "error")} for s in statuses}
