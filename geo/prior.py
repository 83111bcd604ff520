"""The prior over a search area's cells, from the last known point and the subject category.

The rings are `planner.priors.lost_person_prior`'s (Koester's ISRID distances, cited
there), centred on the last known point's cell. Optional layers multiply in, each a factor
per cell, taken at the cell's centre in the local frame:

- a corridor (a trail or a river, drawn as a line or a GPX track): cells within
  `halfwidth_m` of it times `factor`;
- areas already searched, each a polygon with the probability of detection (POD) of that
  search: cells inside times (1 - POD), the chance the search missed the subject there
  (Bayes' rule for an unsuccessful search);
- the area's mask: cells outside the polygon times 0.

The product is normalised; then `floor` (a share of the mass) is spread evenly over the
area's cells so that none is ruled out. Without a last known point the rings are left out
(uniform over the area, layers still applied).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely

from geo.area import GeoInputError, SearchGrid
from planner.priors import CATEGORIES, lost_person_prior, ring_radii_km


def ring_radii_m(category: str) -> tuple[float, ...]:
    """The 25/50/75/95% distances of a category, in metres; `GeoInputError` if unknown."""
    try:
        return tuple(r * 1000.0 for r in ring_radii_km(category))
    except ValueError:
        raise GeoInputError("area.category", f"{category!r} is not a subject category "
                            f"(one of {', '.join(CATEGORIES)})") from None


def area_prior(grid: SearchGrid, mask: np.ndarray, *, lkp_cell: tuple[int, int] | None = None,
               category: str | None = None, corridor_local: Any = None,
               corridor_halfwidth_m: float = 50.0, corridor_factor: float = 3.0,
               searched_local: Sequence[tuple[Any, float]] = (), floor: float = 0.0
               ) -> np.ndarray:
    """The prior as n*n weights (index y * n + x, as `ModelConfig.prior`), summing to 1,
    zero outside the mask."""
    n = grid.n
    if lkp_cell is not None:
        if category is None:
            raise GeoInputError("area.category", "a last known point needs the subject's "
                                f"category (one of {', '.join(CATEGORIES)})")
        ring_radii_m(category)
        weight = lost_person_prior(n, lkp_cell, grid.cell_m, category).reshape(n, n)
    else:
        if category is not None:
            raise GeoInputError("area.lkp", "a subject category needs the last known point")
        weight = np.ones((n, n))
    east, north = grid.centres_local()
    if corridor_local is not None:
        distance = shapely.distance(shapely.points(east, north), corridor_local)
        weight = np.where(distance <= corridor_halfwidth_m, weight * corridor_factor, weight)
    for index, (polygon, pod) in enumerate(searched_local):
        if not 0.0 <= pod <= 1.0:
            raise GeoInputError(f"area.searched[{index}].pod", f"{pod!r} is outside [0, 1]")
        inside = shapely.contains_xy(polygon, east, north)
        weight = np.where(inside, weight * (1.0 - pod), weight)
    weight = np.where(mask, weight, 0.0)
    total = float(weight.sum())
    cells = int(mask.sum())
    if not total > 0.0:
        if floor <= 0.0:
            raise GeoInputError("area.searched", "the layers leave no probability inside the "
                                "area (every cell searched with POD 1, or a corridor factor "
                                "of 0); give a floor above 0")
        weight = np.zeros((n, n))
    else:
        weight = weight / total
    prior = (1.0 - floor) * weight + np.where(mask, floor / cells, 0.0)
    if not total > 0.0:
        prior = np.where(mask, 1.0 / cells, 0.0)
    return prior.ravel()
