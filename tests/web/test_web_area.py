"""A mission created from an area on the map: the page veils the cells outside the area and
draws its outline, home and the last known point over the field view."""

from __future__ import annotations

from pathlib import Path

from geo_areas import area_block
from playwright.sync_api import Page, expect
from web_helpers import Service

PIXEL = """([layer, n, x, y]) => {
  const canvas = document.getElementById(layer);
  const ratio = canvas.width / canvas.clientWidth;
  const size = Math.min(canvas.clientWidth - 34, canvas.clientHeight - 30);
  const cell = size / n;
  const px = (26 + (x + 0.5) * cell) * ratio;
  const py = (8 + (n - 1 - y + 0.5) * cell) * ratio;
  return Array.from(canvas.getContext('2d').getImageData(Math.round(px), Math.round(py), 1, 1).data);
}"""


def test_the_area_is_drawn_over_the_field(page: Page, service: Service,
                                          console_errors: list[str], artifacts: Path) -> None:
    created = service.create({"variant": "field"}, {"algorithm": "heuristic"},
                             area=area_block())
    n = created["config"]["model"]["n"]
    prior = created["config"]["model"]["prior"]
    page.goto(service.page_url(token=service.token, mission_id=created["id"]))
    expect(page.locator("#area-layer")).to_have_attribute("data-area", "drawn")
    outside, inside = (12, 12), (4, 5)
    assert prior[outside[1] * n + outside[0]] == 0.0 and prior[inside[1] * n + inside[0]] > 0.0
    veiled = page.evaluate(PIXEL, ["area-layer", n, *outside])
    clear = page.evaluate(PIXEL, ["area-layer", n, *inside])
    assert veiled[3] > 0, veiled  # the grey veil over a cell outside the area
    assert clear[3] == 0, clear  # nothing over a cell inside it
    page.locator("#field-stack").screenshot(path=str(artifacts / "area-layer.png"))
    # A mission without an area draws nothing on that layer.
    plain = service.create({"variant": "field", "n": 6, "levels": 3}, {"algorithm": "heuristic"})
    page.goto(service.page_url(token=service.token, mission_id=plain["id"]))
    expect(page.locator("#area-layer")).to_have_attribute("data-area", "none")
    assert console_errors == []
