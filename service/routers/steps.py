"""Steps: the drone reports what it saw, the planner answers the next decision."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path

from service.deps import DroneMissionDep, ManagerDep, StrictQuery, TeamDroneMissionDep
from service.errors import invalid
from service.mission import decision_json
from service.schemas import SEQ_MAX, DecisionOut, StepIn, TeamDecisionOut, error_responses

router = APIRouter(prefix="/api/v1/missions", tags=["steps"],
                   dependencies=[StrictQuery], responses=error_responses(401, 403, 404, 422))

DroneIndex = Annotated[int, Path(ge=0, le=1000, description="the drone's index, from 0")]
TEAM_DECISION = {200: {"model": TeamDecisionOut, "description": "decision `seq` of this drone "
                       "(a single-drone mission's drone 0: as the steps route without a "
                       "drone index answers it)"}}


@router.post("/{mission_id}/steps", response_model=DecisionOut,
             responses=error_responses(409, 413, 503))
async def post_step(body: StepIn, mission: DroneMissionDep, manager: ManagerDep) -> dict[str, Any]:
    """Report the observation for decision `seq`; get decision `seq` back.

    A repeated `seq` gets the logged answer again and changes nothing; a `seq` ahead
    of the next expected one is 409 with `expected_seq`. In a team mission this is drone 0's.
    """
    step = await manager.step(mission, body.seq, body.observation.model_dump(exclude_none=True))
    return decision_json(step)


@router.post("/{mission_id}/drones/{drone}/steps", response_model=DecisionOut,
             responses={**error_responses(409, 413, 503), **TEAM_DECISION})
async def post_drone_step(body: StepIn, drone: DroneIndex, mission: TeamDroneMissionDep,
                          manager: ManagerDep) -> dict[str, Any]:
    """One drone's observation for its decision `seq` (each drone counts its own `seq` from
    0, with the steps route's rules); its decision `seq` back, with `drone` and `reserved`.
    Drone `drone`'s token (or the operator's); a drone the mission does not have: 404
    `no_drone`."""
    step = await manager.step(mission, body.seq, body.observation.model_dump(exclude_none=True),
                              drone=drone)
    return decision_json(step)


@router.post("/{mission_id}/drones/{drone}/steps/{seq}", response_model=DecisionOut,
             responses={**error_responses(409, 413, 503), **TEAM_DECISION})
async def post_drone_step_seq(body: StepIn, drone: DroneIndex,
                              seq: Annotated[int, Path(ge=0, le=SEQ_MAX)],
                              mission: TeamDroneMissionDep, manager: ManagerDep) -> dict[str, Any]:
    """As `POST .../drones/{drone}/steps`, with the `seq` in the path too (the body's must
    be the same)."""
    if body.seq != seq:
        raise invalid(f"seq: the body's seq {body.seq} is not the path's {seq}", "seq")
    step = await manager.step(mission, seq, body.observation.model_dump(exclude_none=True),
                              drone=drone)
    return decision_json(step)
