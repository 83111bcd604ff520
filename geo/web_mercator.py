"""Where map tiles fall on the grid: Web Mercator metres to grid units, as one affine map.

Map tiles in the XYZ scheme (OpenStreetMap's, and what QGIS, MOBAC or gdal2tiles write for a
folder of tiles) are squares of Web Mercator (EPSG:3857). The grid lives in the azimuthal
equidistant frame centred on home (`geo.area`). Over one search area the map from one to the
other is nearly affine: Mercator's scale changes with latitude only, by about
tan(latitude) x (north-south extent / 6,371 km) across the area. So the page draws each tile
with one affine transform, which the service fits here by least squares over a lattice of
points covering the grid, with pyproj doing the projections; the fit's worst error, in
cells, goes along so that a reader can see how far a tile may sit from where it belongs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pyproj import Transformer

from geo.area import SearchGrid

# Points per side of the lattice the affine map is fitted over (corners included).
LATTICE = 9
_TO_MERCATOR = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)


def mercator_to_cells(grid: SearchGrid) -> dict[str, Any]:
    """The affine map from Web Mercator (x, y) metres to grid units (u, v): cells from the
    outer corner of cell (0, 0), u along +x, v along +y. `matrix` is
    [[a, b, c], [d, e, f]] with u = a x + b y + c and v = d x + e y + f; `max_error_cells` is
    the fit's worst miss over the lattice, in cells.

    The offsets are about a point near the grid (`x0`, `y0`, Web Mercator metres), so that
    the page composes the map with a tile's own offset without losing digits."""
    steps = np.linspace(0.0, float(grid.n), LATTICE)
    us, vs = np.meshgrid(steps, steps)
    east, north = grid.grid_to_local(us.ravel() * grid.cell_m, vs.ravel() * grid.cell_m)
    lon, lat = grid.frame.to_lonlat(east, north)
    x, y = _TO_MERCATOR.transform(lon, lat)
    x, y = np.asarray(x), np.asarray(y)
    x0, y0 = float(np.round(x.mean())), float(np.round(y.mean()))
    design = np.column_stack([x - x0, y - y0, np.ones_like(x)])
    target = np.column_stack([us.ravel(), vs.ravel()])
    solution, *_ = np.linalg.lstsq(design, target, rcond=None)
    miss = np.hypot(*(design @ solution - target).T)
    matrix = solution.T  # rows: u, v
    return {"x0": x0, "y0": y0,
            "matrix": [[float(value) for value in row] for row in matrix],
            "max_error_cells": round(float(miss.max()), 4)}
