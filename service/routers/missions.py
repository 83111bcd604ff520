"""Missions: create, list, read, abort; the belief and the log of one."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query
from fastapi.responses import StreamingResponse

from planner.config import ACTION_NAMES
from service.deps import ManagerDep, OperatorDep, OperatorMissionDep, StrictQuery
from service.errors import ApiError
from service.manager import MissionManager
from service.mission import Mission
from service.schemas import (
    SEQ_MAX,
    Belief,
    CommandAccepted,
    CommandIn,
    MissionCreate,
    MissionCreated,
    MissionList,
    MissionPublic,
    MissionState,
    MissionSummary,
    TeamMissionSummary,
    error_responses,
)
from service.views import config, detail, summary

router = APIRouter(prefix="/api/v1/missions", tags=["missions"],
                   dependencies=[StrictQuery], responses=error_responses(401, 403, 422))


@router.post("", status_code=201, response_model=MissionCreated,
             responses=error_responses(409, 413, 503))
async def create_mission(body: MissionCreate, manager: ManagerDep,
                         _operator: OperatorDep) -> dict[str, Any]:
    """Create a mission; the answer carries the drone's token for it (shown only here); a
    team mission's also `tokens`, one per drone (`token` is drone 0's)."""
    mission, tokens = await manager.create(body)
    created = {**summary(mission), "token": tokens[0], "config": config(mission)}
    if mission.team is not None:
        created["tokens"] = tokens
    return created


@router.get("", response_model=MissionList)
async def list_missions(manager: ManagerDep, _operator: OperatorDep,
                        state: MissionState | None = None) -> dict[str, Any]:
    """Every mission, oldest first; `state` filters."""
    return {"missions": [summary(m) for m in manager.listing(state)]}


@router.get("/{mission_id}", response_model=MissionPublic, responses=error_responses(404))
async def get_mission(
    mission: OperatorMissionDep,
    history_limit: Annotated[int | None, Query(ge=0, le=10_000_000,
                                               description="only the last N steps")] = None,
) -> dict[str, Any]:
    """One mission: config, state, the next action, the history of steps, the belief."""
    return detail(mission, history_limit)


@router.post("/{mission_id}/abort", response_model=MissionSummary,
             responses=error_responses(404, 409))
async def abort_mission(mission: OperatorMissionDep, manager: ManagerDep) -> dict[str, Any]:
    """End the mission now; its drone is told `done` and holds. Aborting twice is harmless."""
    await manager.abort(mission)
    return summary(mission)


@router.post("/{mission_id}/drones/{drone}/abort", response_model=MissionSummary,
             responses={**error_responses(404, 409),
                        200: {"model": TeamMissionSummary, "description": "the mission"}})
async def abort_drone(mission: OperatorMissionDep, manager: ManagerDep,
                      drone: Annotated[int, Path(ge=0, le=1000)]) -> dict[str, Any]:
    """Stop one drone of a team mission: its next decision is done (no action), the others
    fly on; its last cell stays reserved until it reports a new one or lands. Stopping it
    twice is harmless; a drone already done is 409 `drone_ended`. A single-drone mission's
    drone 0: the mission's abort."""
    await manager.stop_drone(mission, drone)
    return summary(mission)


@router.post("/{mission_id}/commands", status_code=202, response_model=CommandAccepted,
             responses=error_responses(404, 409, 503))
async def command_mission(body: CommandIn, mission: OperatorMissionDep,
                          manager: ManagerDep) -> dict[str, Any]:
    """An operator's command for the drone (hold, resume, return, land, release): logged and
    forwarded over its link; the agent answers with a `command` event on the events
    websocket. 503 `no_link` when no drone link is connected (nothing is queued)."""
    stored = await manager.command(mission, body.command, body.by)
    return {"id": stored.id, "mission_id": mission.id, "command": body.command, "by": body.by,
            "at": stored.at}


@router.post("/{mission_id}/drones/{drone}/commands", status_code=202,
             response_model=CommandAccepted, responses=error_responses(404, 409, 503))
async def command_drone(body: CommandIn, mission: OperatorMissionDep, manager: ManagerDep,
                        drone: Annotated[int, Path(ge=0, le=1000)]) -> dict[str, Any]:
    """An operator's command for one drone of a team mission, over that drone's link (a
    single-drone mission's drone 0: as the route without a drone index)."""
    stored = await manager.command(mission, body.command, body.by, drone)
    return {"id": stored.id, "mission_id": mission.id, "command": body.command, "by": body.by,
            "at": stored.at}


@router.get("/{mission_id}/belief", response_model=Belief, responses=error_responses(404))
async def get_belief(mission: OperatorMissionDep) -> dict[str, Any]:
    """The current belief over target cells, for the heat map."""
    if mission.belief is None:
        raise ApiError(404, "no_belief", f"mission {mission.id} has no belief to show "
                       "(it ended before this service started)")
    return {"n": mission.model.n, "variant": mission.model.variant, "seq": mission.belief_seq,
            "grid": mission.belief}


@router.get("/{mission_id}/steps/{seq}/belief", response_model=Belief,
            responses=error_responses(404))
async def get_step_belief(mission: OperatorMissionDep, manager: ManagerDep,
                          seq: Annotated[int, Path(ge=0, le=SEQ_MAX)]) -> dict[str, Any]:
    """The belief decision `seq` was planned from, as the step's watchers got it; read from
    the log, so a replay draws the planner's own beliefs."""
    return await _step_belief(manager, mission, seq, None)


@router.get("/{mission_id}/drones/{drone}/steps/{seq}/belief", response_model=Belief,
            responses=error_responses(404))
async def get_drone_step_belief(mission: OperatorMissionDep, manager: ManagerDep,
                                drone: Annotated[int, Path(ge=0, le=1000)],
                                seq: Annotated[int, Path(ge=0, le=SEQ_MAX)]) -> dict[str, Any]:
    """The belief drone `drone`'s decision `seq` was planned from (a team mission's)."""
    return await _step_belief(manager, mission, seq, drone)


async def _step_belief(manager: MissionManager, mission: Mission, seq: int,
                       drone: int | None) -> dict[str, Any]:
    flight = manager.decisions.flight(mission, drone)  # no_drone
    # A team's steps are logged with their drone; the routes without one are drone 0's.
    logged = (drone or 0) if mission.team is not None else None
    next_seq = len(flight.steps)
    if seq >= next_seq:
        raise ApiError(404, "no_step", f"mission {mission.id} has no step {seq} (its steps are "
                       f"0 to {next_seq - 1})" if next_seq else
                       f"mission {mission.id} has no step {seq} (it has no steps yet)", "seq")
    grid = await manager.step_belief(mission, seq, logged)
    if grid is None:
        raise ApiError(404, "no_belief", f"mission {mission.id}: the log has no belief for "
                       f"step {seq} (it was logged without one)", "seq")
    return {"n": mission.model.n, "variant": mission.model.variant, "seq": seq, "grid": grid}


@router.get("/{mission_id}/log", responses={
    **error_responses(404),
    200: {"content": {"application/x-ndjson": {}},
          "description": "JSON lines: the mission, every step, every event (operator "
          "commands, agent events), then its end"},
})
async def get_log(mission: OperatorMissionDep, manager: ManagerDep) -> StreamingResponse:
    """The mission's log as JSON lines, read from the database (the record that survives)."""
    steps, events = await manager.logged(mission)
    header = {"type": "mission", "id": mission.id, "created_at": mission.created_at,
              "config": config(mission)}
    footer = None
    if mission.ended:
        footer = {"type": "end", "state": mission.state, "ended_at": mission.ended_at,
                  "reason": mission.end_reason}

    def lines() -> Iterator[str]:
        yield json.dumps(header) + "\n"
        for step in steps:
            record = {"type": "step", **step.to_json(),
                      "action_name": ACTION_NAMES[step.action] if step.action is not None
                      else None}
            yield json.dumps(record) + "\n"
        for event in events:
            yield json.dumps({"type": "event", **event.to_json()}) + "\n"
        if footer is not None:
            yield json.dumps(footer) + "\n"

    return StreamingResponse(lines(), media_type="application/x-ndjson", headers={
        "Content-Disposition": f'attachment; filename="mission-{mission.id}.jsonl"'})
