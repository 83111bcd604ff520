"""Typed dependencies: the settings, the mission manager, and who is calling."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Path, Request
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.auth import Principal, tokens_equal
from service.config import Settings
from service.errors import ApiError, invalid
from service.manager import MissionManager
from service.mission import Mission

bearer_scheme = HTTPBearer(auto_error=False, description="the operator token, or a mission token "
                           "on the routes of that mission's drone")


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


def get_manager(request: Request) -> MissionManager:
    return request.app.state.manager


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
ManagerDep = Annotated[MissionManager, Depends(get_manager)]
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)]


def operator_token(settings: Settings) -> str:
    assert settings.token is not None  # create_app makes one when it is unset
    return settings.token.get_secret_value()


def unauthorized(message: str = "missing token: send Authorization: Bearer <token>") -> ApiError:
    return ApiError(401, "unauthorized", message)


def check_operator(settings: Settings, manager: MissionManager, token: str | None) -> Principal:
    try:
        if token is None:
            raise unauthorized()
        if tokens_equal(token, operator_token(settings)):
            return Principal("operator")
        if manager.any_token_matches(token):
            raise ApiError(403, "forbidden", "a mission token cannot do this: operator routes "
                           "take the operator token")
        raise unauthorized("wrong token")
    except ApiError as error:
        manager.metrics.auth_failures.inc(str(error.status))
        raise


def require_operator(settings: SettingsDep, manager: ManagerDep,
                     credentials: Credentials) -> Principal:
    token = credentials.credentials if credentials is not None else None
    return check_operator(settings, manager, token)


OperatorDep = Annotated[Principal, Depends(require_operator)]


def authorize_mission(settings: Settings, manager: MissionManager, mission_id: str,
                      token: str | None) -> Mission:
    """The operator, or the drone of this mission. Raises 401, 403 or 404."""
    if token is not None and tokens_equal(token, operator_token(settings)):
        return manager.get(mission_id)
    try:
        if token is None:
            raise unauthorized()
        mission = manager.find(mission_id)
        if mission is not None and manager.token_matches(mission, token):
            return mission
        owner = manager.token_drone(mission, token) if mission is not None else None
        if owner is not None:
            raise ApiError(403, "forbidden", f"this token is drone {owner}'s: the routes "
                           "without a drone index are drone 0's; use "
                           f"/api/v1/missions/{{id}}/drones/{owner}/...")
        if manager.any_token_matches(token):
            raise ApiError(403, "forbidden", "this mission token is for another mission")
        raise unauthorized("wrong token")
    except ApiError as error:
        manager.metrics.auth_failures.inc(str(error.status))
        raise


def authorize_drone(settings: Settings, manager: MissionManager, mission_id: str, drone: int,
                    token: str | None) -> Mission:
    """The operator, or drone `drone` of this mission with its own token. Raises 401, 403, or
    404 (`not_found`; `no_drone` for a drone the mission does not have)."""
    if token is not None and tokens_equal(token, operator_token(settings)):
        mission = manager.get(mission_id)
        manager.decisions.flight(mission, drone)  # no_drone
        return mission
    try:
        if token is None:
            raise unauthorized()
        mission = manager.find(mission_id)
        owner = manager.token_drone(mission, token) if mission is not None else None
        if mission is not None and owner is not None:
            manager.decisions.flight(mission, drone)  # no_drone
            if owner != drone:
                raise ApiError(403, "forbidden", f"this token is drone {owner}'s: drone "
                               f"{drone}'s routes take drone {drone}'s token")
            return mission
        if manager.any_token_matches(token):
            raise ApiError(403, "forbidden", "this mission token is for another mission")
        raise unauthorized("wrong token")
    except ApiError as error:
        if error.status in (401, 403):
            manager.metrics.auth_failures.inc(str(error.status))
        raise


def mission_for_drone(mission_id: str, settings: SettingsDep, manager: ManagerDep,
                      credentials: Credentials) -> Mission:
    token = credentials.credentials if credentials is not None else None
    return authorize_mission(settings, manager, mission_id, token)


def mission_for_team_drone(mission_id: str, drone: Annotated[int, Path(ge=0, le=1000)],
                           settings: SettingsDep, manager: ManagerDep,
                           credentials: Credentials) -> Mission:
    token = credentials.credentials if credentials is not None else None
    return authorize_drone(settings, manager, mission_id, drone, token)


def mission_for_operator(mission_id: str, manager: ManagerDep, _operator: OperatorDep) -> Mission:
    return manager.get(mission_id)


DroneMissionDep = Annotated[Mission, Depends(mission_for_drone)]
TeamDroneMissionDep = Annotated[Mission, Depends(mission_for_team_drone)]
OperatorMissionDep = Annotated[Mission, Depends(mission_for_operator)]


_allowed_query: dict[int, frozenset[str]] = {}


def _query_names(dependant: Any) -> set[str]:
    names = {param.alias for param in dependant.query_params}
    for sub in dependant.dependencies:
        names |= _query_names(sub)
    return names


def forbid_unknown_query(request: Request) -> None:
    """Refuse query parameters a route does not take, as bodies refuse unknown keys."""
    route = request.scope.get("route")
    if not isinstance(route, APIRoute):
        return
    allowed = _allowed_query.get(id(route))
    if allowed is None:
        allowed = frozenset(_query_names(route.dependant))
        _allowed_query[id(route)] = allowed
    for key in request.query_params:
        if key not in allowed:
            raise invalid(f"{key}: unknown query parameter", key)


StrictQuery = Depends(forbid_unknown_query)
