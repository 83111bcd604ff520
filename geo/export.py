"""A mission's trace as GeoJSON (RFC 7946), KML 2.2 or GPX 1.1, for CalTopo, QGIS and
Google Earth.

GeoJSON and KML carry everything: the area, home, the last known point and its rings, the
flown path, each look, the searched cells with their cumulative POD, the belief as one
polygon per cell with its `probability`, regions searched before, and the find. GPX holds
only points and lines: waypoints (home, last known point, looks, find) and tracks (the
flown path, the area's outline). Every feature says what it is in `kind`. A team mission
has a path per drone (a feature, a placemark, a track each), and its looks and find say
their `drone`; a single drone's export has no `drone` anywhere.

Coordinates are WGS 84 longitude/latitude. Altitudes are above ground (home's level) and
go in properties (`altitude_m`), not in a third coordinate, which GeoJSON and GPX read as
height above the ellipsoid or the geoid; KML's path says `relativeToGround`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely
from shapely.geometry import Point, mapping
from shapely.geometry.polygon import orient

from geo.plan import AreaPlan
from geo.trace import MissionTrace, drone_colour, iso

FORMATS = ("geojson", "kml", "gpx")
MEDIA_TYPES = {"geojson": "application/geo+json",
               "kml": "application/vnd.google-earth.kml+xml",
               "gpx": "application/gpx+xml"}
KML_NS = "http://www.opengis.net/kml/2.2"


def _lonlat(trace: MissionTrace, x: int, y: int) -> list[float]:
    lon, lat = trace.cell_lonlat(x, y)
    return [lon, lat]


def _rings_lonlat(trace: MissionTrace) -> list[tuple[float, Any]]:
    """(radius, polygon in lon/lat) of each ring around the last known point."""
    area = trace.area
    if not area.get("lkp") or not area.get("rings_m"):
        return []
    frame = trace.grid.frame
    centre = Point(frame.to_local(area["lkp"]["lon"], area["lkp"]["lat"]))
    return [(radius, orient(shapely.transform(centre.buffer(radius, quad_segs=32), frame.to_lonlat,
                                            interleaved=False), 1.0))
            for radius in area["rings_m"]]


def features(trace: MissionTrace) -> list[dict[str, Any]]:
    """Every GeoJSON feature of the export, in drawing order."""
    area, grid = trace.area, trace.grid
    out: list[dict[str, Any]] = []

    def feature(geometry: dict[str, Any], **properties: Any) -> None:
        out.append({"type": "Feature", "geometry": geometry, "properties": properties})

    feature(area["polygon"], kind="area", cell_m=grid.cell_m, n=grid.n,
            heading_deg=grid.heading_deg, cells_in_area=area["cells_in_area"],
            area_m2=area["area_m2"])
    feature({"type": "Point", "coordinates": [area["home"]["lon"], area["home"]["lat"]]},
            kind="home")
    if area.get("lkp"):
        feature({"type": "Point", "coordinates": [area["lkp"]["lon"], area["lkp"]["lat"]]},
                kind="lkp", category=area.get("category"))
    for (radius, ring), percent in zip(_rings_lonlat(trace), (25, 50, 75, 95), strict=False):
        feature(_plain(mapping(ring)), kind="ring", percentile=percent, radius_m=radius)
    for index, region in enumerate(area.get("searched") or ()):
        feature(region["polygon"], kind="searched_before", index=index, pod=region["pod"])
    if area.get("corridor"):
        feature(area["corridor"]["line"], kind="corridor",
                halfwidth_m=area["corridor"]["halfwidth_m"], factor=area["corridor"]["factor"])
    for path in trace.paths:
        if len(path) < 2:
            continue
        feature({"type": "LineString",
                 "coordinates": [_lonlat(trace, p.x, p.y) for p in path]},
                kind="path", **_drone(path[0].drone), seqs=[p.seq for p in path],
                levels=[p.z for p in path],
                altitudes_m=[p.altitude_m for p in path],
                times=[iso(p.at) for p in path])
    for look in trace.looks:
        feature({"type": "Point", "coordinates": _lonlat(trace, look.x, look.y)}, kind="look",
                **_drone(look.drone), seq=look.seq, x=look.x, y=look.y, level=look.z,
                altitude_m=look.altitude_m, detection=look.detection, pod=look.pod,
                footprint_cells=2 * look.z - 1, time=iso(look.at))
    looks = trace.looks_per_cell()
    for y in range(grid.n):
        for x in range(grid.n):
            if looks[y, x]:
                feature({"type": "Polygon", "coordinates": [grid.cell_ring_lonlat(x, y)]},
                        kind="searched", x=x, y=y, pod=float(trace.pod[y, x]),
                        looks=int(looks[y, x]), in_area=bool(trace.mask[y, x]))
    if trace.belief is not None:
        belief = trace.belief
        for y in range(grid.n):
            for x in range(grid.n):
                if trace.mask[y, x] or belief[y, x] > 0.0:
                    feature({"type": "Polygon", "coordinates": [grid.cell_ring_lonlat(x, y)]},
                            kind="belief", x=x, y=y, probability=float(belief[y, x]),
                            prior=float(trace.prior[y, x]), in_area=bool(trace.mask[y, x]))
    if trace.found is not None:
        found = trace.found
        feature({"type": "Point", "coordinates": _lonlat(trace, found.x, found.y)},
                kind="found", **_drone(found.drone), seq=found.seq, x=found.x, y=found.y, time=iso(found.at))
    return out


def _drone(drone: int | None) -> dict[str, int]:
    """A team drone's `drone` property; a single drone's export has none."""
    return {} if drone is None else {"drone": drone}


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def to_geojson(trace: MissionTrace) -> dict[str, Any]:
    """A GeoJSON FeatureCollection (RFC 7946: lon/lat, outer rings counter-clockwise)."""
    return {"type": "FeatureCollection", "features": features(trace),
            "properties": {"mission_id": trace.mission_id, "state": trace.state}}


# -- KML ---------------------------------------------------------------------------------


def _kml_colour(share: float, alpha: int = 0x99) -> str:
    """aabbggrr from white (0) to red (1)."""
    level = int(round(255 * (1.0 - min(1.0, max(0.0, share)))))
    return f"{alpha:02x}{level:02x}{level:02x}ff"


def to_kml(trace: MissionTrace) -> bytes:
    """A KML 2.2 document: one folder per kind, data in ExtendedData."""
    from lxml import etree

    def sub(parent: Any, tag: str, text: Any = None, **attrs: str) -> Any:
        element = etree.SubElement(parent, f"{{{KML_NS}}}{tag}", **attrs)
        if text is not None:
            element.text = str(text)
        return element

    root = etree.Element(f"{{{KML_NS}}}kml", nsmap={None: KML_NS})
    document = sub(root, "Document")
    sub(document, "name", f"uav-search mission {trace.mission_id}")
    sub(document, "description", f"state: {trace.state}")
    folders: dict[str, Any] = {}
    peak = 0.0
    if trace.belief is not None and trace.belief.size:
        peak = float(np.max(trace.belief)) or 1.0

    def coordinates(points: list[list[float]]) -> str:
        return " ".join(f"{lon:.8f},{lat:.8f}" for lon, lat, *_ in points)

    for item in features(trace):
        kind = item["properties"]["kind"]
        if kind not in folders:
            folders[kind] = sub(document, "Folder")
            sub(folders[kind], "name", kind)
        placemark = sub(folders[kind], "Placemark")
        properties = item["properties"]
        sub(placemark, "name", _kml_name(properties))
        data = sub(placemark, "ExtendedData")
        for key, value in properties.items():
            if isinstance(value, list):
                continue  # the path's per-vertex lists: in the GeoJSON export
            entry = sub(data, "Data", name=key)
            sub(entry, "value", "" if value is None else
                (str(value).lower() if isinstance(value, bool) else value))
        if kind in ("belief", "searched"):
            share = properties["probability"] / peak if kind == "belief" and peak else \
                properties.get("pod", 0.0)
            style = sub(placemark, "Style")
            sub(sub(style, "PolyStyle"), "color", _kml_colour(share))
            sub(sub(style, "LineStyle"), "color", "40000000")
        if kind == "path" and "drone" in properties:
            style = sub(placemark, "Style")
            line_style = sub(style, "LineStyle")
            sub(line_style, "color", _kml_hex(drone_colour(properties["drone"])))
            sub(line_style, "width", "3")
        geometry = item["geometry"]
        if geometry["type"] == "Point":
            sub(sub(placemark, "Point"), "coordinates", coordinates([geometry["coordinates"]]))
        elif geometry["type"] == "LineString":
            line = sub(placemark, "LineString")
            if kind == "path":
                sub(line, "altitudeMode", "relativeToGround")
                points = [[lon, lat, alt] for (lon, lat), alt in
                          zip(geometry["coordinates"], properties["altitudes_m"], strict=True)]
                sub(line, "coordinates", " ".join(f"{lon:.8f},{lat:.8f},{alt:.1f}"
                                                  for lon, lat, alt in points))
            else:
                sub(line, "coordinates", coordinates(geometry["coordinates"]))
        elif geometry["type"] == "MultiLineString":
            multi = sub(placemark, "MultiGeometry")
            for part in geometry["coordinates"]:
                sub(sub(multi, "LineString"), "coordinates", coordinates(part))
        elif geometry["type"] == "Polygon":
            polygon = sub(placemark, "Polygon")
            for index, ring in enumerate(geometry["coordinates"]):
                boundary = sub(polygon, "outerBoundaryIs" if index == 0 else "innerBoundaryIs")
                sub(sub(boundary, "LinearRing"), "coordinates", coordinates(ring))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _kml_hex(colour: str) -> str:
    """#rrggbb as KML's opaque aabbggrr."""
    red, green, blue = colour[1:3], colour[3:5], colour[5:7]
    return f"ff{blue}{green}{red}"


def _kml_name(properties: dict[str, Any]) -> str:
    kind = properties["kind"]
    drone = f"drone {properties['drone']} " if "drone" in properties else ""
    if kind == "look":
        seen = "seen" if properties["detection"] else "not seen"
        return f"{drone}look {properties['seq']}: level {properties['level']}, {seen}"
    if kind in ("path", "found") and drone:
        return f"{drone}{'path' if kind == 'path' else 'found the target'}"
    if kind == "belief":
        return f"cell {properties['x']},{properties['y']}: p = {properties['probability']:.4f}"
    if kind == "searched":
        return f"cell {properties['x']},{properties['y']}: POD {properties['pod']:.2f}"
    if kind == "ring":
        return f"{properties['percentile']}% ring ({properties['radius_m']:.0f} m)"
    return kind


# -- GPX ---------------------------------------------------------------------------------


def to_gpx(trace: MissionTrace) -> str:
    """GPX 1.1: waypoints and tracks (GPX has no polygons; see GeoJSON or KML for cells)."""
    import gpxpy.gpx

    gpx = gpxpy.gpx.GPX()
    gpx.creator = "uav-search"
    gpx.name = f"uav-search mission {trace.mission_id}"
    gpx.description = f"state: {trace.state}; altitudes above ground are in each point's comment"
    area = trace.area

    def waypoint(lon: float, lat: float, name: str, kind: str, comment: str | None = None,
                 at: float | None = None) -> None:
        point = gpxpy.gpx.GPXWaypoint(latitude=lat, longitude=lon, name=name, comment=comment,
                                      type=kind)
        if at is not None:
            point.time = _datetime(at)
        gpx.waypoints.append(point)

    waypoint(area["home"]["lon"], area["home"]["lat"], "home", "home")
    if area.get("lkp"):
        waypoint(area["lkp"]["lon"], area["lkp"]["lat"], "last known point", "lkp",
                 area.get("category"))
    for look in trace.looks:
        lon, lat = trace.cell_lonlat(look.x, look.y)
        name = f"look {look.seq}" if look.drone is None else f"drone {look.drone} look {look.seq}"
        waypoint(lon, lat, name, "look",
                 f"level {look.z} at {look.altitude_m:.1f} m above ground; "
                 f"{'seen' if look.detection else 'not seen'}; POD {look.pod:.3f}", look.at)
    if trace.found is not None:
        lon, lat = trace.cell_lonlat(trace.found.x, trace.found.y)
        waypoint(lon, lat, "found", "found", None if trace.found.drone is None else
                 f"by drone {trace.found.drone}", trace.found.at)
    for path in trace.paths:
        if not path:
            continue
        drone = path[0].drone
        track = gpxpy.gpx.GPXTrack(name="flown path" if drone is None else
                                   f"flown path, drone {drone}")
        track.type = "path"
        if drone is not None:
            track.number = drone
        segment = gpxpy.gpx.GPXTrackSegment()
        for position in path:
            lon, lat = trace.cell_lonlat(position.x, position.y)
            point = gpxpy.gpx.GPXTrackPoint(latitude=lat, longitude=lon,
                                            comment=f"seq {position.seq}, level {position.z}, "
                                            f"{position.altitude_m:.1f} m above ground")
            if position.at is not None:
                point.time = _datetime(position.at)
            segment.points.append(point)
        track.segments.append(segment)
        gpx.tracks.append(track)
    outline = gpxpy.gpx.GPXTrack(name="search area")
    outline.type = "area"
    segment = gpxpy.gpx.GPXTrackSegment()
    for lon, lat, *_ in area["polygon"]["coordinates"][0]:
        segment.points.append(gpxpy.gpx.GPXTrackPoint(latitude=lat, longitude=lon))
    outline.segments.append(segment)
    gpx.tracks.append(outline)
    return gpx.to_xml(version="1.1")


def _datetime(at: float) -> Any:
    from datetime import UTC, datetime

    return datetime.fromtimestamp(at, UTC)


def export(trace: MissionTrace, fmt: str) -> bytes:
    """The export in one of `FORMATS`, as bytes."""
    if fmt == "geojson":
        import json

        return json.dumps(to_geojson(trace)).encode()
    if fmt == "kml":
        return to_kml(trace)
    if fmt == "gpx":
        return to_gpx(trace).encode()
    raise ValueError(f"format: {fmt!r} is not one of {FORMATS}")


def preview_geojson(plan: AreaPlan) -> dict[str, Any]:
    """An area laid out, before any mission: the area, home, the last known point and its
    rings, the layers, and every cell of the area with its `prior`; the grid and its levels
    in the collection's properties, with the area's record in grid units (`area`, as a
    mission's `config.area`) and the prior as n * n weights (`prior`), for the page to draw
    without any geodesy."""
    config = {"model": {"n": plan.grid.n, "levels": plan.levels, "prior": list(plan.prior)},
              "field": plan.field, "start": plan.start, "area": plan.record}
    trace = MissionTrace("preview", "preview", config, [])
    out = features(trace)
    prior = trace.prior
    for y in range(plan.grid.n):
        for x in range(plan.grid.n):
            if plan.mask[y, x]:
                out.append({"type": "Feature", "properties": {
                    "kind": "prior", "x": x, "y": y, "prior": float(prior[y, x])},
                    "geometry": {"type": "Polygon",
                                 "coordinates": [plan.grid.cell_ring_lonlat(x, y)]}})
    return {"type": "FeatureCollection", "features": out, "properties": {
        "n": plan.grid.n, "levels": plan.levels, "altitudes_m": list(plan.altitudes_m),
        "field": plan.field, "start": plan.start, "cells_in_area": plan.record["cells_in_area"],
        "area_m2": plan.record["area_m2"], "rings_m": plan.record["rings_m"],
        "area": plan.record, "prior": list(plan.prior)}}
