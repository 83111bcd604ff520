"""A search area on the globe laid out as the planner's grid.

The area comes as a polygon in longitude/latitude (WGS 84): GeoJSON, a KML document or a
GPX track or route. It is projected with pyproj into an azimuthal equidistant projection
centred on home (x east, y north, metres: the vehicle's local NED frame, flat, with true
distances from home), where the grid is laid: the smallest n x n square of `cell_m` cells,
turned by `heading_deg` (the compass bearing of the grid's +y axis), that holds the polygon
and home, centred on them. A cell is in the area when its centre is inside the polygon
(shapely). The grid-to-NED mapping is then the `field` block of a mission: the outer corner
of cell (0, 0) in north/east metres from home, the heading, the cell size.

Every reader checks its input and raises `GeoInputError` naming the field ("area.polygon:
..."), so that the service answers a 422 and the command line an error line.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import shapely
from pyproj import CRS, Transformer
from shapely.geometry import LineString, MultiLineString, Polygon
from shapely.geometry.polygon import orient
from shapely.validation import explain_validity

from planner.config import MAX_N

# Polygons are densified before projection so that an edge follows its projected curve.
DENSIFY_DEG = 0.0005  # about 50 m
MAX_POSITIONS = 100_000
# The largest grid (MAX_N cells of 1000 m) is about this wide; farther is not one search.
MAX_REACH_M = 150_000.0


class GeoInputError(ValueError):
    """Bad geographic input. `field` names it ("area.polygon"); the message starts with it."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


# -- reading ---------------------------------------------------------------------------


def _position(field: str, value: Any) -> tuple[float, float]:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) not in (2, 3):
        raise GeoInputError(field, f"expected a position [lon, lat] or [lon, lat, alt], "
                            f"got {value!r:.80}")
    for number in value:
        if isinstance(number, bool) or not isinstance(number, int | float) \
                or not math.isfinite(number):
            raise GeoInputError(field, f"{number!r:.40} is not a finite number")
    lon, lat = float(value[0]), float(value[1])
    if not -180.0 <= lon <= 180.0:
        raise GeoInputError(field, f"longitude {lon} is outside [-180, 180]")
    if not -90.0 <= lat <= 90.0:
        raise GeoInputError(field, f"latitude {lat} is outside [-90, 90]")
    return lon, lat


def _positions(field: str, value: Any, minimum: int) -> list[tuple[float, float]]:
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise GeoInputError(field, "expected a list of positions [[lon, lat], ...]")
    if len(value) > MAX_POSITIONS:
        raise GeoInputError(field, f"{len(value)} positions, over the limit of {MAX_POSITIONS}")
    points = [_position(f"{field}[{i}]", p) for i, p in enumerate(value)]
    distinct = len(set(points))
    if distinct < minimum:
        raise GeoInputError(field, f"{distinct} distinct positions, at least {minimum} needed")
    return points


def checked_polygon(field: str, shell: list[tuple[float, float]],
                    holes: Sequence[list[tuple[float, float]]] = ()) -> Polygon:
    """A simple polygon in lon/lat, or `GeoInputError`: empty, degenerate, self-intersecting,
    or across the antimeridian."""
    if not shell:
        raise GeoInputError(field, "the polygon is empty")
    polygon = Polygon(shell, [h for h in holes])
    if polygon.is_empty or polygon.exterior.convex_hull.area <= 0.0:
        raise GeoInputError(field, "the polygon is empty (it encloses no area)")
    if not polygon.is_valid:
        raise GeoInputError(field, f"not a simple polygon: {explain_validity(polygon)} "
                            "(lon lat); draw the outline without crossing itself")
    lons = [p[0] for p in polygon.exterior.coords]
    if max(lons) - min(lons) > 180.0:
        raise GeoInputError(field, "the polygon spans more than 180 degrees of longitude "
                            "(an area across the antimeridian is not supported)")
    return orient(polygon, 1.0)


def _geojson_geometry(field: str, data: Any, kinds: tuple[str, ...]) -> Mapping[str, Any]:
    """The one geometry of a GeoJSON Geometry, Feature or FeatureCollection."""
    if not isinstance(data, Mapping):
        raise GeoInputError(field, "expected a GeoJSON object")
    kind = data.get("type")
    if kind == "FeatureCollection":
        features = data.get("features")
        if not isinstance(features, list):
            raise GeoInputError(f"{field}.features", "expected a list of features")
        found = [f for f in features if isinstance(f, Mapping)
                 and isinstance(f.get("geometry"), Mapping)
                 and f["geometry"].get("type") in kinds]
        if len(found) != 1:
            raise GeoInputError(field, f"expected exactly one {' or '.join(kinds)} feature, "
                                f"found {len(found)}")
        return found[0]["geometry"]
    if kind == "Feature":
        geometry = data.get("geometry")
        if not isinstance(geometry, Mapping):
            raise GeoInputError(f"{field}.geometry", "expected a geometry")
        data, kind = geometry, geometry.get("type")
    if kind not in kinds:
        raise GeoInputError(f"{field}.type", f"expected {' or '.join(kinds)}, got {kind!r:.40}")
    return data


def polygon_from_geojson(data: Any, field: str = "area.polygon") -> Polygon:
    """A GeoJSON Polygon (or a one-part MultiPolygon, a Feature or a one-polygon
    FeatureCollection), holes kept."""
    geometry = _geojson_geometry(field, data, ("Polygon", "MultiPolygon"))
    rings = geometry.get("coordinates")
    if geometry["type"] == "MultiPolygon":
        if not isinstance(rings, list) or len(rings) != 1:
            raise GeoInputError(f"{field}.coordinates", "a MultiPolygon of one part only: give "
                                "one search area per mission")
        rings = rings[0]
    if not isinstance(rings, list) or not rings:
        raise GeoInputError(f"{field}.coordinates", "the polygon is empty")
    shell = _positions(f"{field}.coordinates[0]", rings[0], 3)
    holes = [_positions(f"{field}.coordinates[{i}]", ring, 3) for i, ring in enumerate(rings)
             if i > 0]
    return checked_polygon(field, shell, holes)


def line_from_geojson(data: Any, field: str) -> LineString | MultiLineString:
    """A GeoJSON LineString or MultiLineString (or a Feature / FeatureCollection of one)."""
    geometry = _geojson_geometry(field, data, ("LineString", "MultiLineString"))
    coordinates = geometry.get("coordinates")
    if geometry["type"] == "LineString":
        return LineString(_positions(f"{field}.coordinates", coordinates, 2))
    if not isinstance(coordinates, list) or not coordinates:
        raise GeoInputError(f"{field}.coordinates", "expected a list of lines")
    return MultiLineString([_positions(f"{field}.coordinates[{i}]", line, 2)
                            for i, line in enumerate(coordinates)])


def _xml_root(field: str, text: str, kind: str) -> Any:
    from lxml import etree

    # No entities, no network, no huge trees: the file comes from a client.
    parser = etree.XMLParser(resolve_entities=False, no_network=True, huge_tree=False,
                             load_dtd=False)
    try:
        root = etree.fromstring(text.encode("utf-8"), parser)
    except UnicodeEncodeError:
        raise GeoInputError(field, f"not a {kind} document: it holds characters that are "
                            "not Unicode text") from None
    except etree.XMLSyntaxError as error:
        raise GeoInputError(field, f"not a well-formed {kind} document: {error}") from None
    if root.getroottree().docinfo.doctype:
        # Neither format needs one, and a DTD is how entities would reach the file system.
        raise GeoInputError(field, f"a {kind} document with a <!DOCTYPE> is not accepted")
    return root


def _kml_coordinates(field: str, element: Any) -> list[tuple[float, float]]:
    nodes = element.xpath(".//*[local-name()='coordinates']")
    if len(nodes) != 1:
        raise GeoInputError(field, "a KML LinearRing without one <coordinates>")
    positions = []
    for i, token in enumerate((nodes[0].text or "").split()):
        try:
            values = [float(v) for v in token.split(",")]
        except ValueError:
            raise GeoInputError(field, f"coordinate {i}: {token!r:.40} is not lon,lat[,alt]") \
                from None
        positions.append(values)
    return _positions(field, positions, 3)


def polygon_from_kml(text: str, field: str = "area.kml") -> Polygon:
    """The one <Polygon> of a KML document (outer boundary, inner boundaries as holes)."""
    root = _xml_root(field, text, "KML")
    polygons = root.xpath("//*[local-name()='Polygon']")
    if len(polygons) != 1:
        raise GeoInputError(field, f"expected exactly one <Polygon>, found {len(polygons)}")
    outer = polygons[0].xpath("./*[local-name()='outerBoundaryIs']")
    if len(outer) != 1:
        raise GeoInputError(field, "the <Polygon> has no <outerBoundaryIs>")
    shell = _kml_coordinates(field, outer[0])
    holes = [_kml_coordinates(field, inner)
             for inner in polygons[0].xpath("./*[local-name()='innerBoundaryIs']")]
    return checked_polygon(field, shell, holes)


def _gpx(field: str, text: str) -> Any:
    import gpxpy
    import gpxpy.gpx

    _xml_root(field, text, "GPX")  # the same safe XML check first
    try:
        return gpxpy.parse(text)
    except (gpxpy.gpx.GPXException, ValueError, TypeError, AttributeError, KeyError,
            IndexError) as error:
        raise GeoInputError(field, f"not a readable GPX document: {error}") from None


def _gpx_lines(field: str, text: str) -> list[list[tuple[float, float]]]:
    gpx = _gpx(field, text)
    lines = [[(p.longitude, p.latitude) for p in segment.points]
             for track in gpx.tracks for segment in track.segments]
    lines += [[(p.longitude, p.latitude) for p in route.points] for route in gpx.routes]
    return [line for line in lines if line]


def polygon_from_gpx(text: str, field: str = "area.gpx") -> Polygon:
    """The area as a GPX file draws it: its one track (segments joined) or route, closed."""
    lines = _gpx_lines(field, text)
    if len(lines) != 1:
        raise GeoInputError(field, f"expected exactly one track segment or route outlining "
                            f"the area, found {len(lines)}")
    return checked_polygon(field, _positions(field, lines[0], 3))


def line_from_gpx(text: str, field: str) -> LineString | MultiLineString:
    """Every track segment and route of a GPX file, as lines."""
    lines = _gpx_lines(field, text)
    if not lines:
        raise GeoInputError(field, "the GPX file has no track or route")
    checked = [_positions(f"{field}[{i}]", line, 2) for i, line in enumerate(lines)]
    return LineString(checked[0]) if len(checked) == 1 else MultiLineString(checked)


# -- the local frame and the grid --------------------------------------------------------


class LocalFrame:
    """An azimuthal equidistant projection centred on home: x east, y north, in metres."""

    def __init__(self, home_lat: float, home_lon: float) -> None:
        if not (math.isfinite(home_lat) and -89.0 <= home_lat <= 89.0):
            raise GeoInputError("area.home.lat", f"{home_lat!r} is outside [-89, 89]")
        if not (math.isfinite(home_lon) and -180.0 <= home_lon <= 180.0):
            raise GeoInputError("area.home.lon", f"{home_lon!r} is outside [-180, 180]")
        self.home_lat = float(home_lat)
        self.home_lon = float(home_lon)
        self.crs = CRS.from_dict({"proj": "aeqd", "lat_0": self.home_lat,
                                  "lon_0": self.home_lon, "datum": "WGS84", "units": "m"})
        geographic = CRS.from_epsg(4326)
        self._forward = Transformer.from_crs(geographic, self.crs, always_xy=True)
        self._inverse = Transformer.from_crs(self.crs, geographic, always_xy=True)

    def to_local(self, lon: Any, lat: Any) -> tuple[Any, Any]:
        """(east, north) metres from home."""
        return self._forward.transform(lon, lat)

    def to_lonlat(self, east: Any, north: Any) -> tuple[Any, Any]:
        return self._inverse.transform(east, north)

    def project(self, geometry: Any) -> Any:
        """A lon/lat shapely geometry in local metres, its edges densified first."""
        dense = shapely.segmentize(geometry, DENSIFY_DEG)
        return shapely.transform(dense, self._forward.transform, interleaved=False)


@dataclass(frozen=True)
class SearchGrid:
    """The n x n grid in the local frame: cell (x, y)'s outer corner (0, 0) at
    `origin_ne_m` (north, east from home), +y along the compass bearing `heading_deg`,
    +x 90 degrees clockwise from it. The mapping is `drone_agent.grid`'s, from home."""

    frame: LocalFrame
    n: int
    cell_m: float
    heading_deg: float
    origin_ne_m: tuple[float, float]

    @property
    def _axes(self) -> tuple[float, float]:
        heading = math.radians(self.heading_deg)
        return math.cos(heading), math.sin(heading)

    def grid_to_local(self, u: Any, v: Any) -> tuple[Any, Any]:
        """Grid metres (u along +x, v along +y, from the corner) to (east, north)."""
        cos_h, sin_h = self._axes
        north0, east0 = self.origin_ne_m
        u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
        return east0 + u * cos_h + v * sin_h, north0 - u * sin_h + v * cos_h

    def local_to_grid(self, east: Any, north: Any) -> tuple[Any, Any]:
        cos_h, sin_h = self._axes
        north0, east0 = self.origin_ne_m
        de = np.asarray(east, dtype=float) - east0
        dn = np.asarray(north, dtype=float) - north0
        return de * cos_h - dn * sin_h, de * sin_h + dn * cos_h

    def centres_local(self) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) of every cell centre, as n x n arrays indexed [y][x]."""
        ys, xs = np.mgrid[0:self.n, 0:self.n]
        return self.grid_to_local((xs + 0.5) * self.cell_m, (ys + 0.5) * self.cell_m)

    def centre_lonlat(self, x: float, y: float) -> tuple[float, float]:
        east, north = self.grid_to_local((x + 0.5) * self.cell_m, (y + 0.5) * self.cell_m)
        lon, lat = self.frame.to_lonlat(float(east), float(north))
        return float(lon), float(lat)

    def cell_of_local(self, east: float, north: float) -> tuple[int, int] | None:
        """The cell holding a local point, or None outside the grid."""
        u, v = self.local_to_grid(east, north)
        x, y = math.floor(float(u) / self.cell_m), math.floor(float(v) / self.cell_m)
        return (x, y) if 0 <= x < self.n and 0 <= y < self.n else None

    def cell_of_lonlat(self, lon: float, lat: float) -> tuple[int, int] | None:
        return self.cell_of_local(*self.frame.to_local(lon, lat))

    @cached_property
    def _corners_lonlat(self) -> np.ndarray:
        """[lon, lat] of every cell corner, (n + 1) x (n + 1) x 2, indexed [y][x]."""
        ys, xs = np.mgrid[0:self.n + 1, 0:self.n + 1]
        east, north = self.grid_to_local(xs * self.cell_m, ys * self.cell_m)
        lon, lat = self.frame.to_lonlat(east, north)
        return np.stack([lon, lat], axis=-1)

    def cell_ring_lonlat(self, x: int, y: int) -> list[list[float]]:
        """The cell's outline, closed, [lon, lat]. Counter-clockwise: (x, y), (x + 1, y),
        (x + 1, y + 1), (x, y + 1) turns left in the grid, the grid is the local frame
        turned (not mirrored), and the projection keeps orientation."""
        table = self._corners_lonlat
        corners = [table[y, x], table[y, x + 1], table[y + 1, x + 1], table[y + 1, x],
                   table[y, x]]
        return [[float(c[0]), float(c[1])] for c in corners]

    def field_block(self) -> dict[str, Any]:
        """The mapping as the API's `field` block gives it (without the levels)."""
        return {"origin_ned_m": [float(self.origin_ne_m[0]), float(self.origin_ne_m[1])],
                "heading_deg": float(self.heading_deg), "cell_m": float(self.cell_m)}


def lay_grid(polygon_lonlat: Polygon, frame: LocalFrame, cell_m: float,
             heading_deg: float = 0.0, max_n: int = MAX_N) -> tuple[SearchGrid, np.ndarray]:
    """The smallest n x n grid of `cell_m` cells at `heading_deg` that holds the polygon and
    home, and its mask (n x n booleans, [y][x]: the cell's centre is inside the polygon)."""
    if not (math.isfinite(cell_m) and cell_m > 0.0):
        raise GeoInputError("area.cell_m", f"{cell_m!r} is not a positive number of metres")
    local = frame.project(polygon_lonlat)
    coords = np.asarray(local.exterior.coords)
    reach = float(np.hypot(coords[:, 0], coords[:, 1]).max()) if np.isfinite(coords).all() \
        else math.inf
    if reach > MAX_REACH_M:
        raise GeoInputError("area.home", f"the area reaches {reach / 1000:.0f} km from home; "
                            f"the drone flies from home: keep it within {MAX_REACH_M / 1000:g} km")
    heading = math.radians(heading_deg)
    cos_h, sin_h = math.cos(heading), math.sin(heading)
    east, north = np.asarray(local.exterior.coords).T
    east, north = np.append(east, 0.0), np.append(north, 0.0)  # home is in the grid too
    u, v = east * cos_h - north * sin_h, east * sin_h + north * cos_h
    width, height = float(u.max() - u.min()), float(v.max() - v.min())
    side = max(width, height)
    n = max(3, math.ceil(side / cell_m - 1e-9))
    if n > max_n:
        raise GeoInputError("area.cell_m", f"the area and home span {width:.0f} m x "
                            f"{height:.0f} m along the grid's axes: at {cell_m:g} m a cell that "
                            f"is {n} cells a side, over the planner's limit of {max_n} cells a "
                            f"side (planner.config.MAX_N); use cell_m of at least "
                            f"{math.ceil(side / max_n * 10) / 10:g} m or a smaller area")
    u0 = (u.max() + u.min()) / 2.0 - n * cell_m / 2.0
    v0 = (v.max() + v.min()) / 2.0 - n * cell_m / 2.0
    origin = (float(-u0 * sin_h + v0 * cos_h), float(u0 * cos_h + v0 * sin_h))  # (north, east)
    grid = SearchGrid(frame=frame, n=n, cell_m=float(cell_m), heading_deg=float(heading_deg),
                      origin_ne_m=origin)
    centres_e, centres_n = grid.centres_local()
    mask = shapely.contains_xy(local, centres_e, centres_n)
    if not mask.any():
        raise GeoInputError("area.cell_m", f"no cell's centre lies inside the polygon at "
                            f"{cell_m:g} m a cell; use a smaller cell_m")
    return grid, np.asarray(mask, dtype=bool)


def mask_outline_lonlat(grid: SearchGrid, mask: np.ndarray) -> Any:
    """The union of the area's cells, as a shapely geometry in lon/lat."""
    cells = [Polygon(grid.cell_ring_lonlat(x, y)) for y in range(grid.n) for x in range(grid.n)
             if mask[y, x]]
    return shapely.union_all(cells)
