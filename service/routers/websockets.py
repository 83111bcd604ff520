"""The two websockets: the drone's link (observations in, actions out) and the page's events.

Both take a token in `Authorization: Bearer` or, for browsers, the `token` query
parameter. A refused connection gets a plain HTTP answer (401/403/404/503, the
usual error body) where the server supports it, else a close with code 1008.
"""

from __future__ import annotations

import json
import logging
import re
from typing import Any

import anyio
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from service.auth import bearer_token
from service.deps import authorize_drone, authorize_mission, check_operator
from service.errors import ApiError, from_pydantic
from service.events import Channel, Link
from service.manager import MissionManager
from service.mission import Mission, decision_json
from service.schemas import StepIn
from service.team import slot_of
from service.views import detail

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api/v1/missions", tags=["websockets"])

CLOSE_NORMAL = 1000
CLOSE_GOING_AWAY = 1001
CLOSE_POLICY = 1008
CLOSE_TRY_AGAIN = 1013
CLOSE_REPLACED = 4409  # a newer link for the same mission took over
MAX_FRAME_DEPTH = 32  # levels of nested arrays and objects in a frame; ours use 3


def websocket_token(websocket: WebSocket) -> str | None:
    return bearer_token(websocket.headers.get("authorization")) or websocket.query_params.get("token")


async def deny(websocket: WebSocket, error: ApiError) -> None:
    response = JSONResponse(error.body(), status_code=error.status)
    try:
        await websocket.send_denial_response(response)
    except RuntimeError:
        await websocket.close(code=CLOSE_POLICY, reason=error.code)


_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_BRACKET = re.compile(r"[\[\]{}]")


def nesting_over(text: str, limit: int) -> bool:
    """Whether the JSON text nests arrays and objects deeper than `limit` (strings skipped).
    Checked before parsing: deep nesting would exhaust the parser's recursion, and a deep
    telemetry frame the encoders of every watcher."""
    if text.count("[") + text.count("{") <= limit:
        return False
    depth = 0
    for match in _BRACKET.finditer(_STRING.sub("", text)):
        if match.group() in "[{":
            depth += 1
            if depth > limit:
                return True
        else:
            depth -= 1
    return False


def error_frame(error: ApiError, seq: int | None = None) -> dict[str, Any]:
    frame: dict[str, Any] = {"type": "error", "status": error.status, **error.body()["error"]}
    if seq is not None:
        frame["seq"] = seq
    return frame


async def _drain_until_closed(websocket: WebSocket) -> None:
    """Watchers send nothing we need; reading notices when they hang up."""
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return


@router.websocket("/{mission_id}/events")
async def mission_events(websocket: WebSocket, mission_id: str) -> None:
    """Every step, telemetry frame, link change and state change of a mission, as it happens.

    The first frame is `{"type": "snapshot", "mission": {...}}` (the mission as GET gives it).
    """
    manager: MissionManager = websocket.app.state.manager
    try:
        check_operator(websocket.app.state.settings, manager, websocket_token(websocket))
        mission = manager.get(mission_id)
    except ApiError as error:
        await deny(websocket, error)
        return
    await websocket.accept()
    with manager.events.subscribe(mission) as subscriber:
        async with anyio.create_task_group() as group:

            async def forward() -> None:
                try:
                    await websocket.send_json({"type": "snapshot", "mission_id": mission.id,
                                               "mission": detail(mission)})
                    while (event := await subscriber.queue.get()) is not None:
                        await websocket.send_json(event)
                    code = CLOSE_TRY_AGAIN if subscriber.dropped else CLOSE_GOING_AWAY
                    reason = "too slow: events were dropped" if subscriber.dropped else "closing"
                    await websocket.close(code=code, reason=reason)
                except WebSocketDisconnect:
                    pass
                finally:
                    group.cancel_scope.cancel()

            async def watch_close() -> None:
                try:
                    await _drain_until_closed(websocket)
                except WebSocketDisconnect:
                    pass
                finally:
                    group.cancel_scope.cancel()

            group.start_soon(forward)
            group.start_soon(watch_close)


@router.websocket("/{mission_id}/link")
async def drone_link(websocket: WebSocket, mission_id: str) -> None:
    """The drone's link: `observation` and `telemetry` frames in; `action`, `done`, `error` out.

    On connect the service sends `{"type": "hello", "next_seq": k, "state": ...,
    "last_decision": {...}}` so that a reconnecting agent knows where it stands; the
    `seq` rules of the steps route hold across reconnects. In a team mission: drone 0's.
    """
    manager: MissionManager = websocket.app.state.manager
    settings = websocket.app.state.settings
    try:
        mission = authorize_mission(settings, manager, mission_id, websocket_token(websocket))
        manager.require_ready()
    except ApiError as error:
        await deny(websocket, error)
        return
    await _serve_link(websocket, manager, mission, None)


@router.websocket("/{mission_id}/drones/{drone}/link")
async def team_drone_link(websocket: WebSocket, mission_id: str, drone: int) -> None:
    """Drone `drone`'s link, as the drone's link above, with its own `seq` and its own token;
    one link per drone (a newer one for the same drone replaces the older). Its frames carry
    `drone`. A single-drone mission's drone 0: the mission's link."""
    manager: MissionManager = websocket.app.state.manager
    settings = websocket.app.state.settings
    try:
        mission = authorize_drone(settings, manager, mission_id, drone, websocket_token(websocket))
        manager.require_ready()
    except ApiError as error:
        await deny(websocket, error)
        return
    await _serve_link(websocket, manager, mission, drone)


async def _serve_link(websocket: WebSocket, manager: MissionManager, mission: Mission,
                      drone: int | None) -> None:
    """A drone's link (`drone`: its index; None: the routes without one) once authorized."""
    settings = websocket.app.state.settings
    flight = manager.decisions.flight(mission, drone)
    team_drone = (drone or 0) if mission.team is not None else None
    channel: Channel = mission if team_drone is None else slot_of(mission, team_drone)
    tag = {} if team_drone is None else {"drone": team_drone}
    await websocket.accept()
    with manager.events.attach_link(channel, team_drone) as link:
        inbox: anyio.abc.ObjectSendStream[StepIn]
        inbox, pending = anyio.create_memory_object_stream[StepIn](max_buffer_size=64)
        last = flight.steps[-1] if flight.steps else None
        hello = {"type": "hello", "mission_id": mission.id, **tag, "state": mission.state,
                 "next_seq": len(flight.steps),
                 "last_decision": decision_json(last) if last is not None else None}
        if team_drone is not None:
            hello["drone_state"] = channel.state  # type: ignore[attr-defined]
        manager.events.send(link, hello)
        if mission.ended:
            manager.events.send(link, {"type": "done", "state": mission.state, **tag})
        elif team_drone is not None and channel.done:  # type: ignore[attr-defined]
            manager.events.send(link, {"type": "done", "state": mission.state, **tag,
                                       "drone_state": channel.state})  # type: ignore[attr-defined]
        async with anyio.create_task_group() as group:

            async def send_frames() -> None:
                try:
                    while (frame := await link.outbox.get()) is not None:
                        await websocket.send_json(frame)
                    code = CLOSE_REPLACED if link.replaced else CLOSE_GOING_AWAY
                    await websocket.close(code=code, reason="replaced by a newer link"
                                          if link.replaced else "closing")
                except WebSocketDisconnect:
                    pass
                finally:
                    group.cancel_scope.cancel()

            async def take_steps() -> None:
                async with pending:
                    async for request in pending:
                        await _step(manager, mission, link, request, team_drone)

            async def read_frames() -> None:
                try:
                    async with inbox:
                        await _read(websocket, manager, mission, link, inbox,
                                    settings.max_body_bytes, team_drone)
                except WebSocketDisconnect:
                    pass
                finally:
                    group.cancel_scope.cancel()

            group.start_soon(send_frames)
            group.start_soon(take_steps)
            group.start_soon(read_frames)


async def _read(websocket: WebSocket, manager: MissionManager, mission: Mission, link: Link,
                inbox: anyio.abc.ObjectSendStream[StepIn], max_bytes: int,
                drone: int | None = None) -> None:
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return
        text = message.get("text")
        if text is None:
            manager.events.send(link, error_frame(ApiError(
                422, "invalid_input", "frame: expected a JSON text frame", "frame")))
            continue
        if len(text) > max_bytes:
            manager.events.send(link, error_frame(ApiError(
                413, "body_too_large", f"frame: larger than {max_bytes} bytes", "frame")))
            continue
        if nesting_over(text, MAX_FRAME_DEPTH):
            manager.events.send(link, error_frame(ApiError(
                422, "invalid_input", f"frame: nested deeper than {MAX_FRAME_DEPTH} levels",
                "frame")))
            continue
        try:
            frame = json.loads(text)
        except (ValueError, RecursionError) as error:
            manager.events.send(link, error_frame(ApiError(
                422, "invalid_input", f"frame: malformed JSON ({error})", "frame")))
            continue
        if not isinstance(frame, dict):
            manager.events.send(link, error_frame(ApiError(
                422, "invalid_input", "frame: expected a JSON object", "frame")))
            continue
        kind = frame.get("type")
        if kind == "telemetry":
            if len(text) > manager.settings.max_telemetry_bytes:
                manager.events.send(link, error_frame(ApiError(
                    413, "body_too_large", f"frame: telemetry over "
                    f"{manager.settings.max_telemetry_bytes} bytes", "frame")))
                continue
            manager.telemetry(mission, {k: v for k, v in frame.items() if k != "type"}, drone)
        elif kind == "observation":
            body = {k: v for k, v in frame.items() if k != "type"}
            try:
                request = StepIn.model_validate(body)
            except ValidationError as error:
                seq = body.get("seq") if isinstance(body.get("seq"), int) else None
                manager.events.send(link, error_frame(from_pydantic(error), seq))
                continue
            try:
                inbox.send_nowait(request)
            except anyio.WouldBlock:
                manager.events.send(link, error_frame(ApiError(
                    429, "busy", "too many observations waiting; resend this seq later", "seq"),
                    request.seq))
        else:
            manager.events.send(link, error_frame(ApiError(
                422, "invalid_input", f"type: unknown frame type {kind!r}, expected "
                "'observation' or 'telemetry'", "type")))


async def _step(manager: MissionManager, mission: Mission, link: Link, request: StepIn,
                drone: int | None = None) -> None:
    tag = {} if drone is None else {"drone": drone}
    try:
        if not mission.prepared.is_set():
            # The drone is told why its action is late, then the action is held until ready.
            manager.events.send(link, {"type": "status", "state": "preparing", "seq": request.seq})
        step = await manager.step(mission, request.seq,
                                  request.observation.model_dump(exclude_none=True),
                                  hold_while_preparing=True, drone=drone)
    except ApiError as error:
        manager.events.send(link, error_frame(error, request.seq))
        if error.code in ("mission_ended", "drone_ended"):
            manager.events.send(link, {"type": "done", "state": mission.state, **tag})
        return
    except Exception:
        # A bug of ours: say so on the link and keep it (the drone may resend the seq).
        logger.exception("mission %s: unexpected error at seq %d", mission.id, request.seq)
        manager.events.send(link, error_frame(ApiError(
            500, "internal_error", "internal error; the mission log is unchanged"), request.seq))
        return
    manager.events.send(link, {"type": "action", **decision_json(step)})
    if step.action is None:
        done = {"type": "done", "state": step.state, **tag}
        if "drone_state" in step.stats:
            done["drone_state"] = step.stats["drone_state"]
        manager.events.send(link, done)
