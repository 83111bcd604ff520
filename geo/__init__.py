"""The map side of a search: areas in latitude and longitude, grids and exports.

- `area`: a search area polygon (GeoJSON, KML or GPX) laid out as the planner's n x n grid
  in a local projection centred on home: the cells inside it, the grid-to-NED mapping the
  drone agent flies, and the conversions between cells and latitude/longitude;
- `prior`: the lost-person prior over those cells, from the last known point and the
  subject's category (`planner.priors`), with a corridor and already-searched layers;
- `export`: a mission's path, looks, searched cells, belief and find as GeoJSON, KML, GPX;
- `report`: a self-contained HTML search summary.

Concepts, formats and limits: `docs/geo.md`. The drone agent never imports this package:
the Pi gets its NED mapping from the mission's `field` block.
"""
