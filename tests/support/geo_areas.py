"""Search areas for the geo tests: one L-shaped area (not convex, so that the mask matters)
given as GeoJSON, KML and GPX, with home at its south-west corner and a last known point
inside it."""

from __future__ import annotations

from typing import Any

# About 800 m east-west and 700 m north-south, in the Alps (lon, lat).
L_SHAPE = [[6.8600, 45.9200], [6.8700, 45.9200], [6.8700, 45.9240], [6.8650, 45.9240],
           [6.8650, 45.9263], [6.8600, 45.9263], [6.8600, 45.9200]]
POLYGON = {"type": "Polygon", "coordinates": [L_SHAPE]}
HOME = {"lat": 45.9199, "lon": 6.8599}
LKP = {"lat": 45.9215, "lon": 6.8630}
# Two regions searched before, inside the L's foot: its west end and its east end.
SEARCHED_WEST = {"type": "Polygon", "coordinates": [[[6.8600, 45.9200], [6.8630, 45.9200],
                                                     [6.8630, 45.9225], [6.8600, 45.9225],
                                                     [6.8600, 45.9200]]]}
SEARCHED_EAST = {"type": "Polygon", "coordinates": [[[6.8665, 45.9200], [6.8700, 45.9200],
                                                     [6.8700, 45.9240], [6.8665, 45.9240],
                                                     [6.8665, 45.9200]]]}
# A crossing outline (a bow tie): not a simple polygon.
BOW_TIE = {"type": "Polygon", "coordinates": [[[6.86, 45.92], [6.87, 45.926], [6.87, 45.92],
                                               [6.86, 45.926], [6.86, 45.92]]]}


def kml_of(ring: list[list[float]]) -> str:
    coordinates = " ".join(f"{lon},{lat},0" for lon, lat in ring)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<kml xmlns="http://www.opengis.net/kml/2.2"><Document><Placemark>'
            '<name>search area</name><Polygon><outerBoundaryIs><LinearRing><coordinates>'
            f'{coordinates}</coordinates></LinearRing></outerBoundaryIs></Polygon>'
            '</Placemark></Document></kml>')


def gpx_of(line: list[list[float]]) -> str:
    points = "".join(f'<trkpt lat="{lat}" lon="{lon}"></trkpt>' for lon, lat in line)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<gpx version="1.1" creator="tests" xmlns="http://www.topografix.com/GPX/1/1">'
            f'<trk><name>line</name><trkseg>{points}</trkseg></trk></gpx>')


def area_block(**changes: Any) -> dict[str, Any]:
    """The L-shaped area at 50 m cells, a hiker last seen inside it."""
    block: dict[str, Any] = {"polygon": POLYGON, "cell_m": 50, "home": HOME, "lkp": LKP,
                             "category": "hiker"}
    block.update(changes)
    return {k: v for k, v in block.items() if v is not None}
