"""A search area laid out as the planner's grid: where the agent flies each cell, which cells
are in the area, true distances from home, and every kind of bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from geo_areas import BOW_TIE, HOME, L_SHAPE, POLYGON, area_block, gpx_of, kml_of
from pyproj import CRS, Geod, Transformer
from shapely.geometry import Point, Polygon

from drone_agent.grid import Cell, FieldConfig, GridMapping
from geo.area import GeoInputError, mask_outline_lonlat
from geo.plan import MAX_ALT_M, plan_area
from planner.config import MAX_N


@pytest.mark.parametrize("heading", [0.0, 30.0, -75.0, 180.0])
def test_the_agent_flies_each_cell_over_its_place_on_the_map(heading):
    """The `field` block, read by the drone agent's own mapping, puts every cell's setpoint
    where the geo grid says the cell is; home is inside the agent's fence."""
    plan = plan_area(area_block(heading_deg=heading))
    agent = GridMapping(FieldConfig.from_dict(plan.field), plan.grid.n, plan.levels)
    east, north = plan.grid.centres_local()
    for x, y in [(0, 0), (plan.grid.n - 1, 0), (3, plan.grid.n - 2), (5, 7)]:
        setpoint = agent.setpoint(Cell(x, y, 1))
        assert setpoint.north_m == pytest.approx(north[y, x], abs=1e-6)
        assert setpoint.east_m == pytest.approx(east[y, x], abs=1e-6)
    assert agent.fence.contains_horizontal(0.0, 0.0)
    assert agent.altitudes_m == pytest.approx(plan.altitudes_m)
    start = plan.start
    assert agent.nearest_cell(agent.setpoint(Cell(start["x"], start["y"], 1))) == \
        Cell(start["x"], start["y"], 1)


def test_cells_in_the_area_are_those_whose_centre_is_inside_the_polygon():
    plan = plan_area(area_block())
    polygon = Polygon(L_SHAPE)
    for y in range(plan.grid.n):
        for x in range(plan.grid.n):
            lon, lat = plan.grid.centre_lonlat(x, y)
            assert bool(plan.mask[y, x]) == polygon.contains(Point(lon, lat)), (x, y)
    # The L's notch (north-east) is outside; its foot (south) is inside.
    assert not plan.mask[plan.grid.n - 2, plan.grid.n - 2]
    assert plan.mask[2, plan.grid.n - 3]


def test_local_metres_are_true_distances_from_home():
    """Azimuthal equidistant: a cell centre's distance from home on the ellipsoid (pyproj's
    Geod, independent of the projection) is its distance in the local frame."""
    plan = plan_area(area_block())
    geod = Geod(ellps="WGS84")
    east, north = plan.grid.centres_local()
    for x, y in [(0, 0), (15, 15), (4, 11)]:
        lon, lat = plan.grid.centre_lonlat(x, y)
        _az, _back, distance = geod.inv(HOME["lon"], HOME["lat"], lon, lat)
        assert distance == pytest.approx(math.hypot(east[y, x], north[y, x]), rel=1e-6)


@pytest.mark.parametrize("heading", [0.0, 40.0])
def test_the_cells_give_back_the_outline_within_one_cell(heading):
    plan = plan_area(area_block(heading_deg=heading))
    utm = CRS.from_epsg(32632)  # UTM 32N: another projection than the grid's
    to_utm = Transformer.from_crs(CRS.from_epsg(4326), utm, always_xy=True).transform
    outline = shapely.transform(mask_outline_lonlat(plan.grid, plan.mask), to_utm,
                                interleaved=False)
    polygon = shapely.transform(Polygon(L_SHAPE), to_utm, interleaved=False)
    assert outline.hausdorff_distance(polygon) <= plan.grid.cell_m * math.sqrt(2)
    assert abs(outline.area - polygon.area) < 0.1 * polygon.area


def test_kml_and_gpx_give_the_same_grid_as_geojson():
    plan = plan_area(area_block())
    for source in ({"kml": kml_of(L_SHAPE)}, {"gpx": gpx_of(L_SHAPE[:-1])}):
        other = plan_area(area_block(polygon=None, **source))
        assert other.grid.n == plan.grid.n
        assert other.field["origin_ned_m"] == pytest.approx(plan.field["origin_ned_m"])
        assert (other.mask == plan.mask).all()
        assert np.allclose(other.prior, plan.prior)


def test_home_outside_the_polygon_widens_the_grid_to_hold_it():
    near = plan_area(area_block())
    far = plan_area(area_block(home={"lat": 45.9150, "lon": 6.8550}))
    assert far.grid.n > near.grid.n
    assert int(far.mask.sum()) == pytest.approx(int(near.mask.sum()), rel=0.1)
    assert far.grid.cell_of_local(0.0, 0.0) is not None


def test_levels_come_from_the_camera_altitudes_or_footprints():
    derived = plan_area(area_block(cell_m=20))
    assert derived.altitudes_m[-1] <= MAX_ALT_M
    assert derived.levels == max(z for z in range(1, 30)
                                 if (z - 0.5) * 20 / math.tan(math.radians(35)) <= MAX_ALT_M)
    given = plan_area(area_block(altitudes_m=[10, 30, 60]))
    assert given.levels == 3 and given.altitudes_m == (10, 30, 60)
    footprints = plan_area(area_block(footprints_m=[50, 150], camera_hfov_deg=90))
    assert footprints.altitudes_m == pytest.approx((25.0, 75.0))


def error_of(**changes) -> GeoInputError:
    with pytest.raises(GeoInputError) as caught:
        plan_area(area_block(**changes))
    return caught.value


ENTITY_KML = ('<?xml version="1.0"?><!DOCTYPE kml [<!ENTITY coords SYSTEM "file:///etc/hostname">]>'
              '<kml xmlns="http://www.opengis.net/kml/2.2"><Placemark><Polygon><outerBoundaryIs>'
              '<LinearRing><coordinates>&coords;</coordinates></LinearRing></outerBoundaryIs>'
              '</Polygon></Placemark></kml>')


@pytest.mark.parametrize(("changes", "field", "words"), [
    ({"polygon": BOW_TIE}, "area.polygon", "Self-intersection"),
    ({"polygon": {"type": "Polygon", "coordinates": []}}, "area.polygon.coordinates", "empty"),
    ({"polygon": {"type": "Polygon", "coordinates": [[[6.86, 45.92], [6.87, 45.92],
                                                      [6.86, 45.92]]]}},
     "area.polygon.coordinates[0]", "distinct"),
    ({"polygon": {"type": "Polygon", "coordinates": [[[6.86, 45.92], [6.87, 45.92],
                                                      [6.88, 45.92], [6.86, 45.92]]]}},
     "area.polygon", "empty"),
    ({"polygon": {"type": "Point", "coordinates": [6.86, 45.92]}}, "area.polygon.type",
     "Polygon"),
    ({"polygon": {"type": "MultiPolygon", "coordinates": [POLYGON["coordinates"]] * 2}},
     "area.polygon.coordinates", "one part"),
    ({"polygon": {"type": "Polygon", "coordinates": [[[6.86, 95.0], [6.87, 45.92],
                                                      [6.87, 45.93], [6.86, 95.0]]]}},
     "area.polygon.coordinates[0][0]", "latitude"),
    ({"cell_m": 5}, "area.cell_m", f"limit of {MAX_N} cells a side"),
    ({"lkp": {"lat": 45.9255, "lon": 6.8690}}, "area.lkp", "outside the search area"),
    ({"category": "astronaut"}, "area.category", "not a subject category"),
    ({"category": None}, "area.category", "needs the subject's category"),
    ({"polygon": None, "kml": "<kml><Polygon>"}, "area.kml", "well-formed"),
    ({"polygon": None, "kml": "<kml xmlns='http://www.opengis.net/kml/2.2'/>"}, "area.kml",
     "exactly one <Polygon>"),
    ({"polygon": None, "kml": ENTITY_KML}, "area.kml", "DOCTYPE"),
    ({"polygon": None, "kml": "\ud800"}, "area.kml", "Unicode"),
    ({"polygon": {"type": "Polygon", "coordinates": [[[-100, 45.92], [-100.01, 45.92],
                                                      [-100.01, 45.93], [-100, 45.92]]]}},
     "area.home", "km from home"),
    ({"polygon": None, "gpx": "<gpx><trk>"}, "area.gpx", "well-formed"),
    ({"polygon": None, "gpx": gpx_of(L_SHAPE).replace("</trk>", "</trk><trk><trkseg><trkpt "
                                                      'lat="45.92" lon="6.86"/></trkseg></trk>')},
     "area.gpx", "exactly one"),
    ({"polygon": None}, "area.polygon", "exactly one of"),
    ({"levels": 9}, "area.levels", "ceiling"),
    ({"altitudes_m": [30, 20]}, "area.altitudes_m", "apart"),
    ({"altitudes_m": [3, 20], "min_alt_m": 5}, "area.altitudes_m", "below min_alt_m"),
    ({"searched": [{"polygon": POLYGON, "pod": 1.0}]}, "area.searched", "no probability"),
])
def test_bad_input_names_the_field(changes, field, words):
    error = error_of(**changes)
    assert error.field == field, str(error)
    assert str(error).startswith(f"{field}: ")
    assert words in str(error)


def test_an_external_entity_in_a_kml_file_is_never_read():
    """The KML reader does not resolve entities: the file's text stays out of the area."""
    for key in ("kml", "gpx"):
        text = ENTITY_KML if key == "kml" else \
            gpx_of(L_SHAPE).replace("?>", '?><!DOCTYPE gpx [<!ENTITY x SYSTEM "file:///etc/hostname">]>', 1)
        error = error_of(polygon=None, **{key: text})
        assert error.field == f"area.{key}" and "DOCTYPE" in str(error)


def test_the_size_limit_says_the_smallest_cell_that_fits():
    error = error_of(cell_m=5)
    smallest = float(str(error).split("cell_m of at least ")[1].split(" m")[0])
    assert plan_area(area_block(cell_m=smallest)).grid.n <= MAX_N


@pytest.mark.parametrize(("heading", "cell_m"), [(0.0, 50.0), (30.0, 12.0), (-75.0, 100.0)])
def test_web_mercator_metres_map_to_the_grid_within_the_stated_error(heading, cell_m):
    """The affine map the page draws map tiles with puts every cell centre, projected to Web
    Mercator independently, on its cell, within the error the record states."""
    plan = plan_area(area_block(heading_deg=heading, cell_m=cell_m))
    fit = plan.record["mercator_to_cells"]
    (a, b, c), (d, e, f) = fit["matrix"]
    to_mercator = Transformer.from_crs(CRS.from_epsg(4326), CRS.from_epsg(3857), always_xy=True)
    worst = 0.0
    for x, y in [(0, 0), (plan.grid.n - 1, 0), (0, plan.grid.n - 1), (5, 7),
                 (plan.grid.n // 2, plan.grid.n // 3)]:
        mx, my = to_mercator.transform(*plan.grid.centre_lonlat(x, y))
        mx, my = mx - fit["x0"], my - fit["y0"]
        u, v = a * mx + b * my + c, d * mx + e * my + f
        worst = max(worst, math.hypot(u - (x + 0.5), v - (y + 0.5)))
    assert worst <= fit["max_error_cells"] + 1e-6
    assert fit["max_error_cells"] < 0.05
