"""What a mission flew, on its grid: the path, the looks, the cumulative probability of
detection per cell, the probability of success over time, and the find.

Built from plain data (the mission's config with its `area` record, its steps as the log
keeps them, its current belief), so that the service and the command line share it.

Probability of detection (POD) and of success (POS) are those of the service's step stats
(`planner.search_effort`), so the report, the exports and the live page agree: a look at
level z detects with the POD of the miss-only detector that a negative look equals,
(2a(z) - 1) / a(z) with a(z) = (1 + O_A^(z-1)) / 2 (`docs/model.md`), 1 at level 1; a pass
at level 1 searches its cell with POD 1. A cell's cumulative POD is 1 - prod(1 - POD) over
what covered it; the POS over time follows the target's motion as the planner's belief does.

A team mission (`config.team`, `docs/team-search.md`) has one path and one set of looks per
drone, each from its start in `config.team.starts`, in the order the reports arrived; the
cells' POD, the segments and the time flown are the mission's, over every drone; the POS
is the service's (`planner.search_effort.TeamSearchEffort`), the one count of it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np

from geo.plan import grid_from_record
from planner.config import ModelConfig
from planner.search_effort import SearchEffort, TeamSearchEffort, look_detection_probability

# Each team drone's colour, drone i taking the i-th (modulo): the page's
# (`service/static/js/team_view.js` DRONE_COLOURS), so the summary matches what was watched.
DRONE_COLOURS = ("#0b4f9c", "#b3400b", "#1f7a35", "#8a2aa3")


def drone_colour(drone: int) -> str:
    return DRONE_COLOURS[drone % len(DRONE_COLOURS)]


@dataclass(frozen=True)
class Position:
    """The drone at one step: its cell, level, altitude and when it was reported; `drone`:
    its drone in a team mission, None for a single drone's."""

    seq: int
    x: int
    y: int
    z: int
    altitude_m: float
    at: float | None
    drone: int | None = None


@dataclass(frozen=True)
class Look:
    seq: int
    x: int
    y: int
    z: int
    altitude_m: float
    detection: bool
    pod: float
    at: float | None
    drone: int | None = None


def iso(at: float | None) -> str | None:
    return None if at is None else datetime.fromtimestamp(at, UTC).isoformat()


class MissionTrace:
    """A mission's flight laid on its area's grid (`config["area"]` must be set)."""

    def __init__(self, mission_id: str, state: str, config: Mapping[str, Any],
                 steps: Sequence[Mapping[str, Any]],
                 belief: Sequence[Sequence[float]] | None = None,
                 created_at: float | None = None, ended_at: float | None = None) -> None:
        area = config.get("area")
        if not area:
            raise ValueError("mission: it was not created from an area, so it has no place "
                             "on the map")
        self.mission_id = mission_id
        self.state = state
        self.area: Mapping[str, Any] = area
        self.created_at = created_at
        self.ended_at = ended_at
        self.grid, self.mask, self.polygon = grid_from_record(area)
        n = self.grid.n
        model = config["model"]
        self.model_fields = dict(model)
        self.obs_accuracy = float(model.get("obs_accuracy", 0.88))
        field = config.get("field") or {}
        self.altitudes_m = tuple(field.get("altitudes_m") or ())
        prior = model.get("prior")
        self.prior = (np.asarray(prior, dtype=float).reshape(n, n) if prior is not None
                      else np.where(self.mask, 1.0 / max(1, int(self.mask.sum())), 0.0))
        self.belief = None if belief is None else np.asarray(belief, dtype=float)
        self.steps = [dict(s) for s in steps]
        team = config.get("team")
        # A team's drones, each with its start; None for a single drone.
        self.team_starts: list[tuple[int, int, int]] | None = None if not team else [
            (int(c["x"]), int(c["y"]), int(c["z"])) for c in team["starts"]]
        if self.team_starts is None:
            self.paths = [self._path(config.get("start") or {}, self.steps, None)]
            self.looks_by_drone = [self._looks(self.steps, None)]
        else:
            for step in self.steps:
                drone = step.get("drone")
                if isinstance(drone, bool) or not isinstance(drone, int) or not (
                        0 <= drone < len(self.team_starts)):
                    raise ValueError(f"steps: a step of drone {drone!r} in a team of "
                                     f"{len(self.team_starts)}")
            own = [[s for s in self.steps if s["drone"] == i]
                   for i in range(len(self.team_starts))]
            self.paths = [self._path(dict(zip("xyz", start, strict=True)), mine, i)
                          for i, (start, mine) in enumerate(zip(self.team_starts, own,
                                                                strict=True))]
            self.looks_by_drone = [self._looks(mine, i) for i, mine in enumerate(own)]
        # Every position and every look, in the order the reports arrived.
        self.path = self._in_arrival_order(self.paths)
        self.looks = self._in_arrival_order(self.looks_by_drone)
        self.pod = self._pod()
        self.found = self._found()

    # -- derived -----------------------------------------------------------------------

    def altitude(self, z: int) -> float:
        return float(self.altitudes_m[z - 1]) if 0 < z <= len(self.altitudes_m) else math.nan

    def look_pod(self, z: int) -> float:
        return look_detection_probability(self.obs_accuracy, z)

    @property
    def drones(self) -> int | None:
        """How many drones flew a team mission; None for a single drone's."""
        return None if self.team_starts is None else len(self.team_starts)

    def _in_arrival_order(self, per_drone: Sequence[Sequence[Any]]) -> list[Any]:
        if len(per_drone) == 1:
            return list(per_drone[0])
        arrival = {(s["drone"], s["seq"]): i for i, s in enumerate(self.steps)}
        # A drone's start is its seq 0 (its first report's place); a drone that has not
        # reported yet comes last.
        return sorted((item for items in per_drone for item in items),
                      key=lambda item: arrival.get((item.drone, item.seq), len(arrival)))

    def _path(self, start: Mapping[str, Any], steps: Sequence[Mapping[str, Any]],
              drone: int | None) -> list[Position]:
        path: list[Position] = []
        if {"x", "y", "z"} <= set(start):
            first = steps[0]["received_at"] if steps else None
            path.append(Position(0, start["x"], start["y"], start["z"],
                                 self.altitude(start["z"]), first, drone))
        for step in steps:
            obs = step.get("observation") or {}
            if all(isinstance(obs.get(k), int) for k in ("x", "y", "z")):
                position = Position(step["seq"], obs["x"], obs["y"], obs["z"],
                                    self.altitude(obs["z"]), step.get("received_at"), drone)
                if path and path[-1].seq == 0 and position.seq == 0:
                    path[-1] = position  # the drone's own report of where it starts
                    continue
                path.append(position)
        return path

    def _looks(self, steps: Sequence[Mapping[str, Any]], drone: int | None) -> list[Look]:
        looks = []
        for step in steps:
            obs = step.get("observation") or {}
            if obs.get("detection") is None or step["seq"] == 0:
                continue
            if not all(isinstance(obs.get(k), int) for k in ("x", "y", "z")):
                continue
            looks.append(Look(step["seq"], obs["x"], obs["y"], obs["z"], self.altitude(obs["z"]),
                              bool(obs["detection"]), self.look_pod(obs["z"]),
                              step.get("received_at"), drone))
        return looks

    def _cover(self, look: Look) -> tuple[slice, slice]:
        reach = look.z - 1
        n = self.grid.n
        return (slice(max(0, look.y - reach), min(n, look.y + reach + 1)),
                slice(max(0, look.x - reach), min(n, look.x + reach + 1)))

    def _pod(self) -> np.ndarray:
        miss = np.ones((self.grid.n, self.grid.n))
        for look in self.looks:
            miss[self._cover(look)] *= 1.0 - look.pod
        for position in self.path:
            if position.z == 1:
                miss[position.y, position.x] = 0.0
        return 1.0 - miss

    def looks_per_cell(self) -> np.ndarray:
        count = np.zeros((self.grid.n, self.grid.n), dtype=int)
        for look in self.looks:
            count[self._cover(look)] += 1
        return count

    def _found(self) -> Position | None:
        if self.state != "found":
            return None
        steps = self.steps
        if self.team_starts is not None:
            # The drone that reported the target: its step ended the mission.
            steps = [s for s in self.steps if s.get("state") == "found"][-1:] or self.steps
        for step in reversed(steps):
            obs = step.get("observation") or {}
            if all(isinstance(obs.get(k), int) for k in ("x", "y")):
                return Position(step["seq"], obs["x"], obs["y"], obs.get("z") or 1,
                                self.altitude(obs.get("z") or 1), step.get("received_at"),
                                step.get("drone"))
        if self.team_starts is not None and steps:
            finder = [p for p in self.path if p.drone == steps[-1]["drone"]]
            return finder[-1] if finder else None
        return self.path[-1] if self.path else None

    @property
    def finder(self) -> int | None:
        """The team drone that reported the target; None if none did, or a single drone."""
        return None if self.found is None else self.found.drone

    def effort_over_time(self) -> list[tuple[int, float, float, float]]:
        """(seq, seconds since the first step, POS so far, probability that the subject is
        in the area searched so far) after the start and every step; a team's after every
        drone's every report, in the order they arrived, as the service's step stats."""
        if self.team_starts is not None:
            return self._team_effort_over_time()
        effort = SearchEffort(ModelConfig.from_dict({**self.model_fields, "variant": "field"}))
        looked = {look.seq for look in self.looks}
        t0 = self.steps[0]["received_at"] if self.steps else 0.0
        out = []
        for position in self.path:
            effort.record(position.x, position.y, position.z, position.seq in looked)
            elapsed = (position.at - t0) if position.at is not None else 0.0
            out.append((position.seq, elapsed, effort.p_success, effort.p_in_searched_area))
        return out or [(0, 0.0, 0.0, 0.0)]

    def _team_effort_over_time(self) -> list[tuple[int, float, float, float]]:
        assert self.team_starts is not None
        model = ModelConfig.from_dict({**self.model_fields, "variant": "field"})
        effort = TeamSearchEffort(model, self.team_starts)
        t0 = self.steps[0]["received_at"] if self.steps else 0.0
        out = [(0, 0.0, 0.0, 0.0)]
        for step in self.steps:
            effort.report(step["drone"], step["seq"], step.get("observation") or {},
                          step.get("action"))
            out.append((step["seq"], float(step["received_at"] - t0), effort.p_success,
                        effort.p_in_searched_area))
        return out

    def drone_steps(self, drone: int) -> int:
        """How many reports drone `drone` of a team made."""
        return sum(1 for s in self.steps if s.get("drone") == drone)

    def pos_over_time(self) -> list[tuple[int, float, float]]:
        """(seq, seconds since the first step, POS so far) after the start and every step."""
        return [(seq, at, pos) for seq, at, pos, _in_searched in self.effort_over_time()]

    def time_flown_s(self) -> float:
        """The mission's: from its first report to its last decision (a team's over every
        drone)."""
        if not self.steps:
            return 0.0
        return float(self.steps[-1].get("decided_at", self.steps[-1]["received_at"])
                     - self.steps[0]["received_at"])

    def segments(self, per_side: int = 4) -> list[dict[str, Any]]:
        """The area in square segments (about `per_side` a side), each with its cells, its
        prior mass (POA), its prior-weighted cumulative POD and its POS = POA x POD.
        Labels: a letter per column west to east (grid +x), a number per row south to north
        (grid +y), as on a map."""
        n = self.grid.n
        block = max(1, math.ceil(n / per_side))
        out = []
        for by in range(0, n, block):
            for bx in range(0, n, block):
                rows, cols = slice(by, by + block), slice(bx, bx + block)
                inside = self.mask[rows, cols]
                if not inside.any():
                    continue
                poa = float(self.prior[rows, cols][inside].sum())
                cells_pod = self.pod[rows, cols][inside]
                weights = self.prior[rows, cols][inside]
                pod = float((weights * cells_pod).sum() / poa) if poa > 0 else \
                    float(cells_pod.mean())
                out.append({"segment": f"{chr(ord('A') + bx // block)}{by // block + 1}",
                            "cells": int(inside.sum()), "poa": poa, "pod": pod,
                            "pos": poa * pod, "x": [bx, min(n, bx + block) - 1],
                            "y": [by, min(n, by + block) - 1]})
        return out

    def cell_lonlat(self, x: int, y: int) -> tuple[float, float]:
        return self.grid.centre_lonlat(x, y)
