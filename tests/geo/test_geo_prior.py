"""The prior over an area: the category's rings from the last known point, the mask, and the
corridor and already-searched layers."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from geo_areas import L_SHAPE, area_block, gpx_of

from geo.plan import plan_area
from planner.priors import lost_person_prior

# A trail across the L's foot, west to east.
TRAIL = [[6.8600, 45.9210], [6.8700, 45.9215]]
SOUTH_WEST = {"type": "Polygon", "coordinates": [[[6.8600, 45.9200], [6.8640, 45.9200],
                                                  [6.8640, 45.9220], [6.8600, 45.9220],
                                                  [6.8600, 45.9200]]]}


def grid_prior(plan) -> np.ndarray:
    return np.asarray(plan.prior).reshape(plan.grid.n, plan.grid.n)


def test_the_rings_are_the_planners_restricted_to_the_area():
    plan = plan_area(area_block(category="dementia"))
    n = plan.grid.n
    rings = lost_person_prior(n, plan.record["lkp_cell"], plan.grid.cell_m,
                              "dementia").reshape(n, n)
    expected = np.where(plan.mask, rings, 0.0)
    expected /= expected.sum()
    assert np.allclose(grid_prior(plan), expected)
    assert grid_prior(plan)[~plan.mask].sum() == 0.0
    assert grid_prior(plan).sum() == pytest.approx(1.0)
    assert plan.record["rings_m"] == [300.0, 800.0, 1900.0, 8300.0]


def test_a_corridor_multiplies_the_cells_near_it():
    plain = grid_prior(plan_area(area_block()))
    for corridor in ({"line": {"type": "LineString", "coordinates": TRAIL}},
                     {"gpx": gpx_of(TRAIL)}):
        plan = plan_area(area_block(corridor={**corridor, "halfwidth_m": 40, "factor": 4}))
        prior = grid_prior(plan)
        ratio = np.where(plain > 0, prior / np.where(plain > 0, plain, 1.0), 0.0)
        inside = plan.mask
        ratios = np.unique(np.round(ratio[inside] / ratio[inside].min(), 6))
        assert list(ratios) == [1.0, 4.0], ratios  # near the trail 4x, elsewhere 1x
        assert plan.record["corridor"]["factor"] == 4.0


def test_searched_regions_keep_what_their_search_missed():
    plain = grid_prior(plan_area(area_block()))
    plan = plan_area(area_block(searched=[{"polygon": SOUTH_WEST, "pod": 0.75}]))
    prior = grid_prior(plan)
    ratio = prior[plan.mask] / plain[plan.mask]
    values = sorted(set(np.round(ratio / ratio.max(), 6)))
    assert values == [0.25, 1.0]  # inside the searched region: times 1 - POD


def test_searched_regions_are_recorded_in_grid_units_where_the_prior_falls():
    """The page draws `searched_cells` over the grid: a cell centre inside those rings is
    exactly a cell whose prior the region lowered."""
    plain = grid_prior(plan_area(area_block(lkp=None, category=None)))
    plan = plan_area(area_block(lkp=None, category=None,
                                searched=[{"polygon": SOUTH_WEST, "pod": 0.75}]))
    (region,) = plan.record["searched_cells"]
    assert region["pod"] == 0.75
    outline = shapely.Polygon(region["rings"][0], region["rings"][1:])
    n = plan.grid.n
    ys, xs = np.mgrid[0:n, 0:n]
    inside = shapely.contains_xy(outline, xs + 0.5, ys + 0.5)
    lowered = plan.mask & (grid_prior(plan) < plain * 0.5)
    assert inside.sum() > 4
    assert np.array_equal(inside & plan.mask, lowered)
    assert plan_area(area_block()).record["searched_cells"] == []


def test_a_floor_keeps_every_cell_of_the_area_possible():
    searched = [{"polygon": {"type": "Polygon", "coordinates": [L_SHAPE]}, "pod": 1.0}]
    plan = plan_area(area_block(searched=searched, floor=0.1))
    prior = grid_prior(plan)
    assert np.allclose(prior[plan.mask], 1.0 / plan.mask.sum())
    assert prior[~plan.mask].sum() == 0.0
    floored = grid_prior(plan_area(area_block(floor=0.2)))
    assert floored[plan.mask].min() >= 0.2 / plan.mask.sum() - 1e-12


def test_without_a_last_known_point_the_prior_is_uniform_over_the_area():
    plan = plan_area(area_block(lkp=None, category=None))
    prior = grid_prior(plan)
    assert np.allclose(prior[plan.mask], 1.0 / plan.mask.sum())
    assert plan.record["rings_m"] is None
