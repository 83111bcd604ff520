"""Build and run an agent from a mission's config: what `uav-search agent` and `demo` share.

The agent needs the mission's grid (model `n`, `levels`), its `field` and its
`start`; on a team mission (a `team` block), its own drone's start: `team.starts[i]`,
or by default the mission's start column (x, y) at level top - i. They come from the JSON body the mission was created with (the same
file can be given to the agent, `--mission-config`), or from the service
itself (`GET /api/v1/missions/{id}`, which needs the operator token). The
service's operator routes are plain HTTP: `urllib` is enough, and keeps the
Pi's install down to `mavsdk` and `websockets`.
"""

from __future__ import annotations

import json
import logging
import tomllib
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drone_agent.detectors import CameraDetector, Detector, FileDetector, SimulatedDetector
from drone_agent.grid import Cell, FieldConfig, GridMapping
from drone_agent.team import MAX_DRONES, check_drone

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MissionSpec:
    """What the agent must know of a mission: the grid, the field, the start cell (of its drone),
    and how many drones fly it."""

    grid: GridMapping
    start: Cell
    p_move: float
    obs_accuracy: float
    drones: int = 1

    @classmethod
    def from_config(cls, config: Mapping[str, Any], field_overrides: Mapping[str, Any] | None = None,
                    drone: int | None = None) -> MissionSpec:
        """From a mission body or the service's `config` ({model, planner, start, field, team}),
        for drone `drone` of a team mission (None: the single drone, or drone 0)."""
        if not isinstance(config, Mapping):
            raise ValueError("mission: expected an object with model, start and field")
        model = config.get("model")
        if not isinstance(model, Mapping):
            raise ValueError("mission.model: missing (the agent needs n and the variant)")
        if model.get("variant") != "field":
            raise ValueError(
                f"mission.model.variant: {model.get('variant')!r}: only a `field` mission can be flown "
                "(the `paper` variant has no place on the ground)"
            )
        n = model.get("n", 7)
        field = FieldConfig.from_dict({**(config.get("field") or {}), **(field_overrides or {})})
        grid = GridMapping(field, n, model.get("levels"))
        index = check_drone(drone) or 0
        team = config.get("team")
        if team is None:
            if index != 0:
                raise ValueError(f"drone: {index}: the mission has no team block, so one drone (drone 0)")
            drones, start = 1, grid.start_cell(config.get("start"))
        else:
            drones, start = _team_start(team, grid, config.get("start"), index)
        return cls(
            grid=grid,
            start=start,
            p_move=float(model.get("p_move", 0.88)),
            obs_accuracy=float(model.get("obs_accuracy", 0.88)),
            drones=drones,
        )


def _team_start(team: Any, grid: GridMapping, start: Mapping[str, Any] | None, drone: int) -> tuple[int, Cell]:
    """(drones, drone `drone`'s start cell) of a team block (`docs/api.md`)."""
    if not isinstance(team, Mapping):
        raise ValueError("mission.team: expected an object with drones (and starts)")
    drones = team.get("drones")
    if isinstance(drones, bool) or not isinstance(drones, int) or not 1 <= drones <= MAX_DRONES:
        raise ValueError(f"mission.team.drones: {drones!r} is not a number of drones in 1..{MAX_DRONES}")
    if drone >= drones:
        raise ValueError(f"drone: {drone}: the mission has {drones} drone{'s' if drones > 1 else ''} "
                         f"(0..{drones - 1})")
    starts = team.get("starts")
    if starts is not None:
        if not isinstance(starts, list) or len(starts) != drones:
            raise ValueError(f"mission.team.starts: expected {drones} cells, one per drone")
        return drones, grid.start_cell(starts[drone])
    column = grid.start_cell(start)
    cell = Cell(column.x, column.y, grid.levels - drone)
    return drones, grid.check_cell(cell, f"drone {drone}'s start (level top - {drone})")


def load_config_file(path: str | Path) -> dict[str, Any]:
    """A JSON or TOML file (by its suffix) as a dict; `ValueError` naming the file otherwise."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ValueError(f"{path}: cannot read ({error.strerror})") from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        raise ValueError(f"{path}: not valid {'TOML' if path.suffix == '.toml' else 'JSON'}: {error}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected an object at the top")
    return data


def fetch_mission_config(service_url: str, mission_id: str, operator_token: str, timeout_s: float = 10.0) -> dict[str, Any]:
    """The mission's config from the service (an operator route)."""
    url = f"{service_url.rstrip('/')}/api/v1/missions/{urllib.parse.quote(mission_id, safe='')}"
    request = urllib.request.Request(url, headers={"Authorization": f"Bearer {operator_token}"})
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as response:
            body = json.loads(response.read())
    except urllib.error.HTTPError as error:
        raise ValueError(f"GET {url}: HTTP {error.code}") from None
    except (urllib.error.URLError, TimeoutError, OSError) as error:
        raise ValueError(f"GET {url}: {getattr(error, 'reason', error)}") from None
    config = body.get("config") if isinstance(body, dict) else None
    if not isinstance(config, dict):
        raise ValueError(f"GET {url}: the answer has no mission config")
    return config


def make_detector(spec: str, mission: MissionSpec, seed: int | None = None) -> Detector:
    """`sim:X,Y` (the model's detector, target at X,Y), `file:PATH`, `follow:PATH`
    (wait for lines appended), or `camera:module:Class` (a `CameraDetector` subclass)."""
    kind, _, argument = spec.partition(":")
    if kind == "sim":
        try:
            x, y = (int(v) for v in argument.split(","))
        except ValueError:
            raise ValueError(f"detector: {spec!r}: expected sim:X,Y") from None
        if not (0 <= x < mission.grid.n and 0 <= y < mission.grid.n):
            raise ValueError(f"detector: target {x},{y} is outside the {mission.grid.n}x{mission.grid.n} field")
        return SimulatedDetector((x, y), mission.obs_accuracy, seed=seed)
    if kind in ("file", "follow"):
        if not argument:
            raise ValueError(f"detector: {spec!r}: expected {kind}:PATH")
        return FileDetector(argument, follow=kind == "follow")
    if kind == "camera":
        module_name, _, class_name = argument.partition(":")
        import importlib

        try:
            cls = getattr(importlib.import_module(module_name), class_name)
        except (ImportError, AttributeError) as error:
            raise ValueError(f"detector: cannot load {argument!r}: {error}") from None
        if not (isinstance(cls, type) and issubclass(cls, CameraDetector)):
            raise ValueError(f"detector: {argument!r} is not a CameraDetector subclass")
        return cls()
    raise ValueError(f"detector: {spec!r}: expected sim:X,Y, file:PATH, follow:PATH or camera:module:Class")
