"""The create form's search area as the browser tests drive it: open it, fill it, read a
pixel of its preview."""

from __future__ import annotations

import json

from geo_areas import HOME, LKP, POLYGON
from playwright.sync_api import Page, expect
from web_helpers import Service

# A canvas pixel at grid point (u, v) (grid units: cells from the corner of cell (0, 0)),
# in the layout field_view.gridLayout gives (margins 26 left, 8 top, 8 right, 22 bottom).
PIXEL = """([id, n, u, v]) => {
  const canvas = document.getElementById(id);
  const ratio = canvas.width / canvas.clientWidth;
  const size = Math.min(canvas.clientWidth - 34, canvas.clientHeight - 30);
  const cell = size / n;
  const px = (26 + u * cell) * ratio;
  const py = (8 + (n - v) * cell) * ratio;
  return Array.from(canvas.getContext('2d').getImageData(Math.round(px), Math.round(py), 1, 1).data);
}"""
MISSIONS = "/api/v1/missions"


def count(service: Service) -> int:
    return len(service.client.get(MISSIONS).json()["missions"])


def open_area_form(page: Page, service: Service) -> None:
    page.goto(service.page_url(token=service.token))
    expect(page.locator("#service-status")).to_have_text("connected")
    page.locator("#create-details").evaluate("d => { d.open = true; }")
    page.select_option("#f-area-mode", "area")
    expect(page.locator("#f-area-polygon")).to_be_visible()


def fill_area(page: Page, **changes: str) -> None:
    """The L-shaped area of the geo tests, a hiker last seen inside it; `changes` by field."""
    values = {"polygon": json.dumps(POLYGON), "cell_m": "50", "home-lat": str(HOME["lat"]),
              "home-lon": str(HOME["lon"]), "lkp-lat": str(LKP["lat"]),
              "lkp-lon": str(LKP["lon"]), "category": "hiker", **changes}
    for name, value in values.items():
        if name == "category":
            page.select_option(f"#f-area-{name}", value)
        else:
            page.fill(f"#f-area-{name}", value)


def pixel(page: Page, canvas: str, n: int, u: float, v: float) -> list[int]:
    return page.evaluate(PIXEL, [canvas, n, u, v])
