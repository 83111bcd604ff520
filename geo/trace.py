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
from planner.search_effort import SearchEffort, look_detection_probability


@dataclass(frozen=True)
class Position:
    """The drone at one step: its cell, level, altitude and when it was reported."""

    seq: int
    x: int
    y: int
    z: int
    altitude_m: float
    at: float | None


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
        self.path = self._path(config.get("start") or {})
        self.looks = self._looks()
        self.pod = self._pod()
        self.found = self._found()

    # -- derived -----------------------------------------------------------------------

    def altitude(self, z: int) -> float:
        return float(self.altitudes_m[z - 1]) if 0 < z <= len(self.altitudes_m) else math.nan

    def look_pod(self, z: int) -> float:
        return look_detection_probability(self.obs_accuracy, z)

    def _path(self, start: Mapping[str, Any]) -> list[Position]:
        path: list[Position] = []
        if {"x", "y", "z"} <= set(start):
            first = self.steps[0]["received_at"] if self.steps else None
            path.append(Position(0, start["x"], start["y"], start["z"],
                                 self.altitude(start["z"]), first))
        for step in self.steps:
            obs = step.get("observation") or {}
            if all(isinstance(obs.get(k), int) for k in ("x", "y", "z")):
                position = Position(step["seq"], obs["x"], obs["y"], obs["z"],
                                    self.altitude(obs["z"]), step.get("received_at"))
                if path and path[-1].seq == 0 and position.seq == 0:
                    path[-1] = position  # the drone's own report of where it starts
                    continue
                path.append(position)
        return path

    def _looks(self) -> list[Look]:
        looks = []
        for step in self.steps:
            obs = step.get("observation") or {}
            if obs.get("detection") is None or step["seq"] == 0:
                continue
            if not all(isinstance(obs.get(k), int) for k in ("x", "y", "z")):
                continue
            looks.append(Look(step["seq"], obs["x"], obs["y"], obs["z"], self.altitude(obs["z"]),
                              bool(obs["detection"]), self.look_pod(obs["z"]),
                              step.get("received_at")))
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
        for step in reversed(self.steps):
            obs = step.get("observation") or {}
            if all(isinstance(obs.get(k), int) for k in ("x", "y")):
                return Position(step["seq"], obs["x"], obs["y"], obs.get("z") or 1,
                                self.altitude(obs.get("z") or 1), step.get("received_at"))
        return self.path[-1] if self.path else None

    def effort_over_time(self) -> list[tuple[int, float, float, float]]:
        """(seq, seconds since the first step, POS so far, probability that the subject is
        in the area searched so far) after the start and every step."""
        effort = SearchEffort(ModelConfig.from_dict({**self.model_fields, "variant": "field"}))
        looked = {look.seq for look in self.looks}
        t0 = self.steps[0]["received_at"] if self.steps else 0.0
        out = []
        for position in self.path:
            effort.record(position.x, position.y, position.z, position.seq in looked)
            elapsed = (position.at - t0) if position.at is not None else 0.0
            out.append((position.seq, elapsed, effort.p_success, effort.p_in_searched_area))
        return out or [(0, 0.0, 0.0, 0.0)]

    def pos_over_time(self) -> list[tuple[int, float, float]]:
        """(seq, seconds since the first step, POS so far) after the start and every step."""
        return [(seq, at, pos) for seq, at, pos, _in_searched in self.effort_over_time()]

    def time_flown_s(self) -> float:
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
