"""The chart of a field mission carries its search effort: the probability of success so far
and of the target inside the searched area, from the service's step stats."""

from __future__ import annotations

from pathlib import Path

from playwright.sync_api import Page, expect
from web_helpers import Flight, Service

from planner.config import ModelConfig
from planner.world import SearchWorld

# Pixels of the success curve's colour (#0a7a3d) on the chart.
SUCCESS_PIXELS = """() => {
  const canvas = document.getElementById('chart-canvas');
  const data = canvas.getContext('2d').getImageData(0, 0, canvas.width, canvas.height).data;
  let count = 0;
  for (let i = 0; i < data.length; i += 4) {
    if (Math.abs(data[i] - 10) < 12 && Math.abs(data[i + 1] - 122) < 12 &&
        Math.abs(data[i + 2] - 61) < 12 && data[i + 3] > 200) count += 1;
  }
  return count;
}"""


def test_a_field_missions_chart_draws_its_search_effort(page: Page, service: Service,
                                                        console_errors: list[str],
                                                        artifacts: Path) -> None:
    model = {"variant": "field", "n": 7, "levels": 3}
    created = service.create(model, {"algorithm": "heuristic"}, start={"x": 0, "y": 0, "z": 3})
    world = SearchWorld(ModelConfig(**model), seed=2, start={"x": 0, "y": 0, "z": 3},
                        target=(6, 6))
    flight = Flight(service, created, world)
    flight.fly(12)
    assert flight.decisions[-1]["stats"]["p_success"] > 0.0
    page.goto(service.page_url(token=service.token, mission_id=created["id"]))
    expect(page.locator("#chart-canvas")).to_have_attribute("data-effort", "drawn")
    assert page.evaluate(SUCCESS_PIXELS) > 20
    page.locator(".chart-panel").screenshot(path=str(artifacts / "chart-effort.png"))

    paper = service.create({"variant": "paper", "n": 5}, {"algorithm": "heuristic"},
                           start={"z": 3})
    Flight(service, paper, SearchWorld(ModelConfig(variant="paper", n=5), seed=2,
                                       start={"z": 3})).fly(3)
    page.goto(service.page_url(token=service.token, mission_id=paper["id"]))
    expect(page.locator("#chart-canvas")).to_have_attribute("data-effort", "none")
    assert page.evaluate(SUCCESS_PIXELS) == 0
    assert console_errors == []
