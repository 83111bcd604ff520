"""From an area block (polygon, cell size, levels, home, last known point, category, layers)
to what a field mission needs: n, levels, the prior, the `field` block, the start cell, and
a record of the area kept with the mission (for exports and reports).

The area block is plain data, the shape of the API's `area` object (`docs/api.md`):
points are `{"lat": ..., "lon": ...}`; polygons and lines are GeoJSON, or KML/GPX text.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon, mapping

from geo.area import (
    GeoInputError,
    LocalFrame,
    SearchGrid,
    lay_grid,
    line_from_geojson,
    line_from_gpx,
    polygon_from_geojson,
    polygon_from_gpx,
    polygon_from_kml,
)
from geo.prior import area_prior, ring_radii_m
from geo.web_mercator import mercator_to_cells
from planner.config import MAX_N

# The drone agent's ceiling (drone_agent.grid's default max_alt_m: the usual legal limit).
MAX_ALT_M = 120.0
# The agent tells levels apart by its altimeter: they must be this far apart.
MIN_LEVEL_GAP_M = 0.5


@dataclass(frozen=True)
class AreaPlan:
    """An area laid out for the planner: everything a field mission is created from."""

    grid: SearchGrid
    mask: np.ndarray
    levels: int
    altitudes_m: tuple[float, ...]
    prior: tuple[float, ...]
    start: dict[str, int]
    field: dict[str, Any]
    record: dict[str, Any]


def _point(field: str, value: Any) -> tuple[float, float]:
    """(lon, lat) of a `{"lat", "lon"}` object."""
    if not isinstance(value, Mapping) or set(value) != {"lat", "lon"}:
        raise GeoInputError(field, "expected {\"lat\": ..., \"lon\": ...}")
    lat, lon = value["lat"], value["lon"]
    for name, number, bound in (("lat", lat, 90.0), ("lon", lon, 180.0)):
        if isinstance(number, bool) or not isinstance(number, int | float) \
                or not math.isfinite(number) or abs(number) > bound:
            raise GeoInputError(f"{field}.{name}", f"{number!r:.40} is not a number in "
                                f"[-{bound:g}, {bound:g}]")
    return float(lon), float(lat)


def area_polygon(spec: Mapping[str, Any]) -> Polygon:
    """The search area's polygon in lon/lat from exactly one of polygon, kml, gpx."""
    given = [key for key in ("polygon", "kml", "gpx") if spec.get(key) is not None]
    if len(given) != 1:
        raise GeoInputError("area.polygon", "give the search area as exactly one of polygon "
                            f"(GeoJSON), kml or gpx (got {given or 'none'})")
    key = given[0]
    if key == "polygon":
        return polygon_from_geojson(spec["polygon"], "area.polygon")
    if key == "kml":
        return polygon_from_kml(spec["kml"], "area.kml")
    return polygon_from_gpx(spec["gpx"], "area.gpx")


def _altitudes(spec: Mapping[str, Any], grid: SearchGrid) -> tuple[float, ...]:
    hfov = float(spec.get("camera_hfov_deg") or 70.0)
    min_alt = float(spec.get("min_alt_m") if spec.get("min_alt_m") is not None else 5.0)
    tan_half = math.tan(math.radians(hfov) / 2.0)
    given = [k for k in ("altitudes_m", "footprints_m") if spec.get(k) is not None]
    if len(given) > 1:
        raise GeoInputError("area.altitudes_m", "give altitudes_m or footprints_m, not both")
    if given:
        key = given[0]
        values = [float(v) for v in spec[key]]
        if not values:
            raise GeoInputError(f"area.{key}", "expected one value per level")
        if spec.get("levels") is not None and spec["levels"] != len(values):
            raise GeoInputError("area.levels", f"{spec['levels']} levels, but {len(values)} "
                                f"{key}")
        # A footprint w (the ground width the camera sees) flies at w / 2 / tan(hfov / 2).
        altitudes = values if key == "altitudes_m" else [w / 2.0 / tan_half for w in values]
        where = f"area.{key}"
    else:
        def height(z: int) -> float:
            return max(min_alt, (z - 0.5) * grid.cell_m / tan_half)

        levels = spec.get("levels")
        if levels is None:  # as many as fit under the ceiling, at most n
            levels = max(1, sum(1 for z in range(1, grid.n + 1) if height(z) <= MAX_ALT_M))
        if levels > grid.n:
            raise GeoInputError("area.levels", f"{levels} levels on a grid of {grid.n} cells a "
                                "side: at most n")
        altitudes = [height(z) for z in range(1, levels + 1)]
        where = "area.levels"
    if len(altitudes) > grid.n:
        raise GeoInputError(where, f"{len(altitudes)} levels on a grid of {grid.n} cells a side:"
                            " at most n")
    for z in range(1, len(altitudes)):
        if altitudes[z] - altitudes[z - 1] < MIN_LEVEL_GAP_M:
            raise GeoInputError(where, f"levels {z} and {z + 1} fly at {altitudes[z - 1]:.1f} m "
                                f"and {altitudes[z]:.1f} m, less than {MIN_LEVEL_GAP_M} m apart "
                                "(the min_alt_m floor, or values not increasing)")
    if altitudes[0] < min_alt:
        raise GeoInputError(where, f"level 1 at {altitudes[0]:.1f} m is below min_alt_m "
                            f"({min_alt:g} m)")
    if altitudes[-1] > MAX_ALT_M:
        raise GeoInputError(where, f"level {len(altitudes)} would fly at {altitudes[-1]:.1f} m, "
                            f"above the drone's ceiling of {MAX_ALT_M:g} m: fewer levels, a "
                            "smaller cell_m or a wider camera_hfov_deg")
    return tuple(round(a, 3) for a in altitudes)


def plan_area(spec: Mapping[str, Any], start: Mapping[str, Any] | None = None,
              max_n: int = MAX_N) -> AreaPlan:
    """Lay out an area block; `GeoInputError` names the field at fault."""
    polygon = area_polygon(spec)
    home_lon, home_lat = _point("area.home", spec.get("home"))
    frame = LocalFrame(home_lat, home_lon)
    cell_m = float(spec["cell_m"])
    heading = float(spec.get("heading_deg") or 0.0)
    grid, mask = lay_grid(polygon, frame, cell_m, heading, max_n)
    altitudes = _altitudes(spec, grid)
    local_polygon = frame.project(polygon)

    lkp_cell = None
    lkp = spec.get("lkp")
    if lkp is not None:
        lon, lat = _point("area.lkp", lkp)
        east, north = frame.to_local(lon, lat)
        if not shapely.contains_xy(local_polygon, east, north):
            raise GeoInputError("area.lkp", f"the last known point ({lat:.6f}, {lon:.6f}) is "
                                "outside the search area")
        lkp_cell = grid.cell_of_local(east, north)
        assert lkp_cell is not None  # inside the polygon, so inside the grid
    category = spec.get("category")

    corridor = spec.get("corridor")
    corridor_local = None
    corridor_record = None
    if corridor is not None:
        lines = [k for k in ("line", "gpx") if corridor.get(k) is not None]
        if len(lines) != 1:
            raise GeoInputError("area.corridor", "give the corridor as exactly one of line "
                                "(GeoJSON) or gpx")
        line = (line_from_geojson(corridor["line"], "area.corridor.line") if lines[0] == "line"
                else line_from_gpx(corridor["gpx"], "area.corridor.gpx"))
        corridor_local = frame.project(line)
        corridor_record = {"line": mapping(line),
                           "halfwidth_m": float(corridor.get("halfwidth_m", 50.0)),
                           "factor": float(corridor.get("factor", 3.0))}
    searched_local = []
    searched_record = []
    for index, item in enumerate(spec.get("searched") or ()):
        region = polygon_from_geojson(item.get("polygon"), f"area.searched[{index}].polygon")
        pod = item.get("pod")
        if isinstance(pod, bool) or not isinstance(pod, int | float) or not 0.0 <= pod <= 1.0:
            raise GeoInputError(f"area.searched[{index}].pod", f"{pod!r:.40} is not a "
                                "probability of detection in [0, 1]")
        searched_local.append((frame.project(region), float(pod)))
        searched_record.append({"polygon": mapping(region), "pod": float(pod)})
    floor = float(spec.get("floor") or 0.0)
    prior = area_prior(grid, mask, lkp_cell=lkp_cell, category=category,
                       corridor_local=corridor_local,
                       corridor_halfwidth_m=corridor_record["halfwidth_m"] if corridor_record
                       else 50.0,
                       corridor_factor=corridor_record["factor"] if corridor_record else 1.0,
                       searched_local=searched_local, floor=floor)

    def in_cells(east: Any, north: Any) -> list[list[float]]:
        # Grid units (cells from the corner of cell (0, 0)), for drawing over the grid.
        u, v = grid.local_to_grid(east, north)
        return [[round(float(a) / grid.cell_m, 4), round(float(b) / grid.cell_m, 4)]
                for a, b in zip(np.atleast_1d(u), np.atleast_1d(v), strict=True)]

    rings_local = [local_polygon.exterior, *local_polygon.interiors]
    outline_cells = [in_cells(*np.asarray(ring.coords).T) for ring in rings_local]
    home_cell = grid.cell_of_local(0.0, 0.0)
    assert home_cell is not None  # the grid is laid around home
    start_cell = {"x": home_cell[0], "y": home_cell[1], "z": len(altitudes), **(start or {})}
    field = {**grid.field_block(), "altitudes_m": list(altitudes),
             "camera_hfov_deg": float(spec.get("camera_hfov_deg") or 70.0),
             "min_alt_m": float(spec.get("min_alt_m") if spec.get("min_alt_m") is not None
                                else 5.0)}
    record = {
        "polygon": mapping(polygon),
        "home": {"lat": home_lat, "lon": home_lon},
        "projection": "azimuthal equidistant on WGS 84, centred on home",
        "cell_m": grid.cell_m, "heading_deg": grid.heading_deg, "n": grid.n,
        "origin_ned_m": list(grid.origin_ne_m), "levels": len(altitudes),
        "cells_in_area": int(mask.sum()), "area_m2": float(local_polygon.area),
        "lkp": None if lkp is None else {"lat": float(lkp["lat"]), "lon": float(lkp["lon"])},
        "lkp_cell": None if lkp_cell is None else list(lkp_cell),
        "outline_cells": outline_cells, "home_cells": in_cells(0.0, 0.0)[0],
        "lkp_cells": None if lkp is None else in_cells(*frame.to_local(lkp["lon"],
                                                                        lkp["lat"]))[0],
        "category": category,
        "rings_m": list(ring_radii_m(category)) if category is not None else None,
        "floor": floor, "corridor": corridor_record, "searched": searched_record,
        # Where map tiles fall on the grid (the page's offline background).
        "mercator_to_cells": mercator_to_cells(grid),
    }
    return AreaPlan(grid=grid, mask=mask, levels=len(altitudes), altitudes_m=altitudes,
                    prior=tuple(float(w) for w in prior), start=start_cell, field=field,
                    record=_plain(record))


def _plain(value: Any) -> Any:
    """JSON-ready: shapely's mapping gives tuples."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def grid_from_record(record: Mapping[str, Any]) -> tuple[SearchGrid, np.ndarray, Polygon]:
    """The grid, the mask and the polygon of a mission's recorded area."""
    frame = LocalFrame(record["home"]["lat"], record["home"]["lon"])
    origin = record["origin_ned_m"]
    grid = SearchGrid(frame=frame, n=int(record["n"]), cell_m=float(record["cell_m"]),
                      heading_deg=float(record["heading_deg"]),
                      origin_ne_m=(float(origin[0]), float(origin[1])))
    polygon = polygon_from_geojson(record["polygon"], "area.polygon")
    east, north = grid.centres_local()
    mask = np.asarray(shapely.contains_xy(frame.project(polygon), east, north), dtype=bool)
    return grid, mask, polygon
