"""A JSON Schema of GeoJSON, written from RFC 7946 (sections 3.1 to 3.3), for validating the
service's exports with an independent validator (jsonschema).

What the RFC says and this schema checks: a position is 2 or 3 numbers (section 3.1.1); a
LineString has at least two positions (3.1.4); a linear ring at least four, the first
equal to the last (3.1.6; equality is checked by `closed_rings`, JSON Schema cannot say
it); a Feature has `type`, `geometry` (a geometry or null) and `properties` (an object or
null) (3.2); a FeatureCollection has `features`, an array of Features (3.3). Longitude and
latitude ranges (WGS 84, section 4) are checked in the schema as well.
"""

from __future__ import annotations

from typing import Any

POSITION = {"type": "array", "minItems": 2, "maxItems": 3,
            "prefixItems": [{"type": "number", "minimum": -180, "maximum": 180},
                            {"type": "number", "minimum": -90, "maximum": 90},
                            {"type": "number"}]}
LINE = {"type": "array", "minItems": 2, "items": {"$ref": "#/$defs/position"}}
RING = {"type": "array", "minItems": 4, "items": {"$ref": "#/$defs/position"}}
POLYGON = {"type": "array", "minItems": 1, "items": {"$ref": "#/$defs/ring"}}


def _geometry(kind: str, coordinates: dict[str, Any]) -> dict[str, Any]:
    return {"type": "object", "required": ["type", "coordinates"],
            "properties": {"type": {"const": kind}, "coordinates": coordinates,
                           "bbox": {"type": "array", "minItems": 4}}}


GEOJSON_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$defs": {
        "position": POSITION,
        "ring": RING,
        "geometry": {"oneOf": [
            _geometry("Point", {"$ref": "#/$defs/position"}),
            _geometry("MultiPoint", {"type": "array", "items": {"$ref": "#/$defs/position"}}),
            _geometry("LineString", LINE),
            _geometry("MultiLineString", {"type": "array", "items": LINE}),
            _geometry("Polygon", POLYGON),
            _geometry("MultiPolygon", {"type": "array", "items": POLYGON}),
        ]},
        "feature": {"type": "object", "required": ["type", "geometry", "properties"],
                    "properties": {
                        "type": {"const": "Feature"},
                        "geometry": {"oneOf": [{"type": "null"}, {"$ref": "#/$defs/geometry"}]},
                        "properties": {"type": ["object", "null"]},
                        "id": {"type": ["string", "number"]}}},
    },
    "type": "object",
    "required": ["type", "features"],
    "properties": {"type": {"const": "FeatureCollection"},
                   "features": {"type": "array", "items": {"$ref": "#/$defs/feature"}}},
}


def closed_rings(collection: dict[str, Any]) -> bool:
    """Every linear ring's first and last positions are equal (RFC 7946, 3.1.6)."""
    for feature in collection["features"]:
        geometry = feature["geometry"] or {}
        polygons = ([geometry["coordinates"]] if geometry.get("type") == "Polygon" else
                    geometry["coordinates"] if geometry.get("type") == "MultiPolygon" else [])
        for polygon in polygons:
            for ring in polygon:
                if ring[0] != ring[-1]:
                    return False
    return True
