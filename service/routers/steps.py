"""Steps: the drone reports what it saw, the planner answers the next decision."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from service.deps import DroneMissionDep, ManagerDep, StrictQuery
from service.mission import decision_json
from service.schemas import DecisionOut, StepIn, error_responses

router = APIRouter(prefix="/api/v1/missions", tags=["steps"],
                   dependencies=[StrictQuery], responses=error_responses(401, 403, 404, 422))


@router.post("/{mission_id}/steps", response_model=DecisionOut,
             responses=error_responses(409, 413, 503))
async def post_step(body: StepIn, mission: DroneMissionDep, manager: ManagerDep) -> dict[str, Any]:
    """Report the observation for decision `seq`; get decision `seq` back.

    A repeated `seq` gets the logged answer again and changes nothing; a `seq` ahead
    of the next expected one is 409 with `expected_seq`.
    """
    step = await manager.step(mission, body.seq, body.observation.model_dump(exclude_none=True))
    return decision_json(step)
