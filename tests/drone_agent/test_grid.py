"""The grid laid in local NED: property tests of the mapping and of the geofence."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from drone_agent.grid import Cell, FieldConfig, GridMapping, NedPoint, footprint_altitude_m

fields = st.builds(
    FieldConfig,
    origin_ned_m=st.tuples(st.floats(-2000, 2000), st.floats(-2000, 2000)),
    heading_deg=st.floats(-360, 360),
    cell_m=st.floats(2.0, 40.0),
    camera_hfov_deg=st.floats(40.0, 120.0),
    min_alt_m=st.floats(1.0, 10.0),
    max_alt_m=st.just(1000.0),
    fence_margin_m=st.floats(0.0, 20.0),
)


def mapping_or_none(field: FieldConfig, n: int, levels: int) -> GridMapping | None:
    try:
        return GridMapping(field, n, levels)
    except ValueError:
        return None  # levels collapsed by the floor: refused on purpose (tested below)


@settings(max_examples=150, deadline=None)
@given(field=fields, n=st.integers(1, 12), data=st.data())
def test_every_cell_maps_to_a_point_that_maps_back_to_it(field, n, data):
    levels = data.draw(st.integers(1, n))
    grid = mapping_or_none(field, n, levels)
    assume(grid is not None)
    for cell in grid.cells():
        assert grid.nearest_cell(grid.setpoint(cell)) == cell


@settings(max_examples=150, deadline=None)
@given(field=fields, n=st.integers(1, 12), data=st.data())
def test_every_setpoint_of_every_cell_is_inside_the_geofence(field, n, data):
    levels = data.draw(st.integers(1, n))
    grid = mapping_or_none(field, n, levels)
    assume(grid is not None)
    for cell in grid.cells():
        assert grid.fence.contains(grid.setpoint(cell))


@settings(max_examples=100, deadline=None)
@given(field=fields, n=st.integers(2, 10), jitter=st.tuples(st.floats(-0.49, 0.49), st.floats(-0.49, 0.49)),
       data=st.data())
def test_a_position_within_the_cell_maps_to_that_cell(field, n, jitter, data):
    grid = mapping_or_none(field, n, 1)
    assume(grid is not None)
    cell = Cell(data.draw(st.integers(0, n - 1)), data.draw(st.integers(0, n - 1)), 1)
    centre = grid.setpoint(cell)
    heading = math.radians(field.heading_deg)
    du, dv = jitter[0] * field.cell_m, jitter[1] * field.cell_m
    # grid +x is heading + 90 degrees, +y is heading
    north = centre.north_m + du * -math.sin(heading) + dv * math.cos(heading)
    east = centre.east_m + du * math.cos(heading) + dv * math.sin(heading)
    assert grid.nearest_cell(NedPoint(north, east, centre.down_m)) == cell


@settings(max_examples=100, deadline=None)
@given(field=fields, n=st.integers(2, 10), distance=st.floats(0.01, 500.0), data=st.data())
def test_points_beyond_the_margin_are_outside_the_fence(field, n, distance, data):
    grid = mapping_or_none(field, n, 1)
    assume(grid is not None)
    # Walk out of the field's west edge (grid -x), perpendicular to it.
    cell = Cell(0, data.draw(st.integers(0, n - 1)), 1)
    centre = grid.setpoint(cell)
    heading = math.radians(field.heading_deg)
    out = field.cell_m / 2 + field.fence_margin_m + distance
    point = NedPoint(centre.north_m + out * math.sin(heading), centre.east_m - out * math.cos(heading), centre.down_m)
    assert not grid.fence.contains(point)
    above = NedPoint(centre.north_m, centre.east_m, -(grid.altitudes_m[-1] + field.fence_margin_m + distance))
    assert not grid.fence.contains(above)


def test_altitudes_follow_the_camera_footprint_with_the_floor():
    grid = GridMapping(FieldConfig(cell_m=10.0, camera_hfov_deg=70.0, min_alt_m=5.0), n=7)
    expected = [(z - 0.5) * 10.0 / math.tan(math.radians(35.0)) for z in range(1, 8)]
    assert grid.altitudes_m == pytest.approx(expected)
    assert grid.altitudes_m[0] == pytest.approx(7.1407, abs=1e-3)
    floored = GridMapping(FieldConfig(cell_m=4.0, camera_hfov_deg=90.0, min_alt_m=5.0), n=4)
    assert floored.altitudes_m[0] == 5.0  # h(1) = 2 m, floored
    assert floored.altitudes_m[1] == pytest.approx(footprint_altitude_m(2, 4.0, 90.0))


def test_heading_and_origin_place_the_grid():
    grid = GridMapping(FieldConfig(origin_ned_m=(100.0, -50.0), heading_deg=90.0, cell_m=10.0), n=3)
    # Heading 90: the grid's +y points east, its +x points south.
    point = grid.setpoint(Cell(0, 0, 1))
    assert (point.north_m, point.east_m) == pytest.approx((95.0, -45.0))
    point = grid.setpoint(Cell(0, 2, 1))
    assert (point.north_m, point.east_m) == pytest.approx((95.0, -25.0))
    point = grid.setpoint(Cell(2, 0, 1))
    assert (point.north_m, point.east_m) == pytest.approx((75.0, -45.0))


@pytest.mark.parametrize(
    ("field", "levels", "message"),
    [
        (FieldConfig(cell_m=1.0, min_alt_m=5.0), 7, "less than 0.5 m apart"),
        (FieldConfig(altitudes_m=(10.0, 9.0, 20.0)), 3, "not increasing"),
        (FieldConfig(altitudes_m=(10.0, 20.0)), 3, "expected 3 altitudes"),
        (FieldConfig(altitudes_m=(3.0, 20.0, 30.0)), 3, "below min_alt_m"),
        (FieldConfig(cell_m=30.0), 7, "above max_alt_m"),
    ],
)
def test_unflyable_fields_are_refused_with_a_clear_error(field, levels, message):
    with pytest.raises(ValueError, match=message):
        GridMapping(field, n=7, levels=levels)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"cell_m": 0}, "field.cell_m"),
        ({"cell_m": "ten"}, "field.cell_m"),
        ({"origin_ned_m": [1]}, "field.origin_ned_m"),
        ({"heading_deg": math.inf}, "field.heading_deg"),
        ({"camera_hfov_deg": 180}, "field.camera_hfov_deg"),
        ({"altitudes_m": "high"}, "field.altitudes_m"),
        ({"altitude": 3}, "field.altitude: unknown"),
        ({"min_alt_m": True}, "field.min_alt_m"),
    ],
)
def test_bad_field_config_names_the_field(data, message):
    with pytest.raises(ValueError, match=message):
        FieldConfig.from_dict(data)


def test_field_config_round_trips_and_takes_the_contract_shape():
    data = {"origin_ned_m": [0, 0], "heading_deg": 0, "cell_m": 10, "altitudes_m": None,
            "camera_hfov_deg": 70, "min_alt_m": 5}
    field = FieldConfig.from_dict(data)
    assert FieldConfig.from_dict(field.to_dict()) == field


def test_start_cell_defaults_to_the_centre_at_the_top_and_is_checked(grid):
    assert grid.start_cell(None) == Cell(2, 2, 5)
    assert grid.start_cell({"x": 0, "y": 4, "z": 2}) == Cell(0, 4, 2)
    with pytest.raises(ValueError, match="start"):
        grid.start_cell({"x": 5})
    with pytest.raises(ValueError, match="start.z"):
        grid.start_cell({"z": 1.5})


def test_actions_match_the_planner_where_both_are_installed():
    planner_config = pytest.importorskip("planner.config")
    world = pytest.importorskip("planner.world")
    from drone_agent import actions

    assert actions.ACTION_NAMES == planner_config.ACTION_NAMES
    assert actions.DISPLACEMENTS == world.DISPLACEMENTS
    for z in range(1, 8):
        assert actions.detector_accuracy(0.88, z) == world.detector_accuracy(0.88, z)
