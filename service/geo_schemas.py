"""The `area` block of a mission (`docs/api.md`, "A mission from an area"; `docs/geo.md`).

Types and simple ranges are checked here, as in `service.schemas`; what needs geometry (a
polygon that crosses itself, a last known point outside the area, an area too large for
the planner at that cell size, a file that does not parse) is `geo`'s, whose errors name
the field the same way.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from planner.config import MAX_N
from planner.priors import CATEGORIES

# A KML or GPX file comes inline in the JSON body, as text: the body's cap (MAX_BODY_BYTES,
# 1 MiB) is its bound, so that a file too large is the body's 413, not a second limit.
MAX_SEARCHED = 100

Category = Literal[tuple(CATEGORIES)]  # type: ignore[valid-type]


def _integral(value: Any) -> Any:
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


class _Strict(BaseModel):
    # service.schemas.StrictInput's rules (that module imports this one).
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


class LatLon(_Strict):
    """A point on the globe, WGS 84 degrees."""

    lat: float = Field(ge=-90.0, le=90.0)
    lon: float = Field(ge=-180.0, le=180.0)


class CorridorIn(_Strict):
    """A trail, road or river the subject is likelier near: cells whose centre is within
    `halfwidth_m` of it get their prior times `factor`."""

    line: dict[str, Any] | None = Field(
        None, description="GeoJSON LineString or MultiLineString (or a Feature of one)")
    gpx: str | None = Field(None, min_length=1,
                            description="a GPX file's text: its tracks and routes")
    halfwidth_m: float = Field(50.0, gt=0.0, le=10_000.0)
    factor: float = Field(3.0, ge=0.0, le=1000.0)


class SearchedIn(_Strict):
    """A region searched before, with that search's probability of detection."""

    polygon: dict[str, Any] = Field(description="GeoJSON Polygon (or a Feature of one)")
    pod: float = Field(ge=0.0, le=1.0, description="probability of detection there, 0..1")


class AreaIn(_Strict):
    """A field mission laid out from a search area on the map (`docs/geo.md`): the grid,
    the `field` block, the prior and the start are built from it."""

    polygon: dict[str, Any] | None = Field(
        None, description="the search area: GeoJSON Polygon, or a Feature or "
        "FeatureCollection holding one; [lon, lat] in WGS 84")
    kml: str | None = Field(None, min_length=1,
                            description="or a KML document's text with one <Polygon>")
    gpx: str | None = Field(None, min_length=1,
                            description="or a GPX document's text with one track or route "
                            "outlining the area")
    cell_m: float = Field(ge=0.5, le=1000.0, description="a cell's side, metres")
    heading_deg: float = Field(0.0, ge=-360.0, le=360.0,
                               description="compass bearing of the grid's +y axis")
    home: LatLon = Field(description="where the drone takes off: the origin of local NED")
    levels: Annotated[int, Field(ge=1, le=MAX_N), BeforeValidator(_integral)] | None = Field(
        None, description="flight levels, each flown where the camera sees 2z-1 cells; "
        "default: as many as fit under 120 m")
    altitudes_m: list[Annotated[float, Field(gt=0.0, le=10_000.0)]] | None = Field(
        None, max_length=MAX_N, description="or one altitude above ground per level")
    footprints_m: list[Annotated[float, Field(gt=0.0, le=100_000.0)]] | None = Field(
        None, max_length=MAX_N, description="or the camera's ground footprint per level")
    camera_hfov_deg: float = Field(70.0, gt=0.0, lt=180.0)
    min_alt_m: float = Field(5.0, ge=0.0, le=10_000.0)
    lkp: LatLon | None = Field(None, description="the last known point")
    category: Category | None = Field(None, description="the subject's category "
                                      "(planner.priors: Koester's ISRID distance rings)")
    floor: float = Field(0.0, ge=0.0, le=1.0,
                         description="share of the prior spread evenly over the area")
    corridor: CorridorIn | None = None
    searched: list[SearchedIn] = Field(default_factory=list, max_length=MAX_SEARCHED)


class AreaPreviewIn(_Strict):
    """An area block to lay out without creating a mission."""

    area: AreaIn
