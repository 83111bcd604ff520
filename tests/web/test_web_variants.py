"""The other shapes a mission takes: the paper variant's relative view, a large field."""

from __future__ import annotations

from pathlib import Path

import pytest
from playwright.sync_api import Page, expect
from web_helpers import Flight, Service

from planner.config import ModelConfig
from planner.world import SearchWorld


def belief_pixel(page: Page, x: int, y: int) -> tuple[int, int, int]:
    """The heat map's colour near the top-left corner of display cell (x, y), away from any text."""
    return tuple(page.evaluate(
        """([x, y]) => {
          const canvas = document.getElementById('belief-layer');
          const n = Number(canvas.dataset.n);
          const ratio = canvas.width / canvas.clientWidth;
          const size = Math.min(canvas.clientWidth - 34, canvas.clientHeight - 30);
          const cell = size / n;
          const px = (26 + (x + 0.2) * cell) * ratio;
          const py = (8 + (n - 1 - y + 0.8) * cell) * ratio;
          const d = canvas.getContext('2d').getImageData(Math.round(px), Math.round(py), 1, 1).data;
          return [d[0], d[1], d[2]];
        }""",
        [x, y],
    ))


def test_paper_variant_is_shown_around_the_drone(page: Page, service: Service,
                                                 console_errors: list[str], artifacts: Path) -> None:
    created = service.create({"variant": "paper", "n": 7},
                             {"algorithm": "pomcp", "time_ms": None, "simulations": 200},
                             start={"z": 3})
    flight = Flight(service, created, SearchWorld(ModelConfig(variant="paper", n=7), seed=9,
                                                  start={"z": 3}))
    # Fly until a look has been answered, so that the belief is not flat any more.
    while not flight.ended and (flight.seq < 4 or not any(d["action"] == "look" for d in flight.decisions[:-1])):
        flight.step()
    assert not flight.ended
    page.goto(service.page_url(token=service.token, mission_id=created["id"]))
    z = flight.observations[-1]["z"]
    overlay = page.locator("#overlay-layer")
    expect(overlay).to_have_attribute("data-drone", f"?,?,{z}")
    expect(page.locator("#field-caption")).to_contain_text("centred on the drone")
    expect(page.locator("#level-text")).to_contain_text(f"level {z} of 7")
    # No altitude in metres: the paper variant has no mapping to the world.
    expect(page.locator("#level-text")).not_to_contain_text(" m ")
    # The heat map is the belief turned around: display cell (x, y) is the target at
    # (x - h, y - h) from the drone, i.e. the drone's offset (h - x, h - y) from it.
    grid = service.belief(created["id"])["grid"]
    h = 3
    cells = [(x, y) for y in range(7) for x in range(7)]
    likeliest = max(cells, key=lambda c: grid[h - c[1] + h][h - c[0] + h])
    least = min(cells, key=lambda c: grid[h - c[1] + h][h - c[0] + h])
    dark, pale = belief_pixel(page, *likeliest), belief_pixel(page, *least)
    assert sum(dark) < sum(pale), (likeliest, dark, least, pale)
    page.screenshot(path=str(artifacts / "paper-in-flight.png"), full_page=True)
    assert console_errors == []


def test_a_large_field_draws_and_stays_responsive(page: Page, service: Service,
                                                  console_errors: list[str], artifacts: Path) -> None:
    model = {"variant": "field", "n": 41, "levels": 8}
    created = service.create(model, {"algorithm": "heuristic"})
    flight = Flight(service, created, SearchWorld(ModelConfig.from_dict(model), seed=1,
                                                  target=(3, 37)))
    flight.fly(30)
    page.goto(service.page_url(token=service.token, mission_id=created["id"]))
    expect(page.locator("#mission-step")).to_have_text(str(len(flight.decisions)))
    expect(page.locator("#belief-layer")).to_have_attribute("data-belief-seq", str(len(flight.decisions) - 1))
    obs = flight.observations[-1]
    expect(page.locator("#overlay-layer")).to_have_attribute("data-drone", f"{obs['x']},{obs['y']},{obs['z']}")
    # Dragging back through the whole replay, a frame a step, as a finger on a tablet does.
    page.evaluate("""async () => {
      const slider = document.getElementById('step-slider');
      for (let k = Number(slider.max); k >= 0; k -= 1) {
        slider.value = String(k);
        slider.dispatchEvent(new Event('input'));
        await new Promise(requestAnimationFrame);
      }
    }""")
    expect(page.locator("#slider-value")).to_have_text(f"0 / {len(flight.decisions) - 1}")
    start = flight.observations[0]
    expect(page.locator("#overlay-layer")).to_have_attribute("data-drone", f"{start['x']},{start['y']},{start['z']}")
    page.screenshot(path=str(artifacts / "large-field.png"), full_page=True)
    assert console_errors == []


def test_the_pages_ground_positions_are_the_drone_agents(page: Page, service: Service) -> None:
    # The found banner tells the ground team where to go; it must be where the drone flew.
    from drone_agent.grid import Cell, FieldConfig, GridMapping

    page.goto(service.page_url(token=service.token))
    field = {"origin_ned_m": [5.0, -7.0], "heading_deg": 30.0, "cell_m": 12.0,
             "altitudes_m": None, "camera_hfov_deg": 70.0, "min_alt_m": 5.0}
    mapping = GridMapping(FieldConfig.from_dict(field), n=6)
    cells = [(0, 0), (5, 0), (3, 4), (5, 5)]
    ours = page.evaluate("""async ([field, cells]) => {
      const { cellCentreNed, levelAltitude } = await import('./js/timeline.js');
      const config = { variant: 'field', n: 6, levels: 6, field };
      return { centres: cells.map(([x, y]) => cellCentreNed(config, x, y)),
               altitudes: [1, 2, 5, 6].map((z) => levelAltitude(config, z)) };
    }""", [field, cells])
    for (x, y), centre in zip(cells, ours["centres"], strict=True):
        theirs = mapping.setpoint(Cell(x, y, 1))
        assert centre["north"] == pytest.approx(theirs.north_m, abs=1e-9)
        assert centre["east"] == pytest.approx(theirs.east_m, abs=1e-9)
    for z, altitude in zip([1, 2, 5, 6], ours["altitudes"], strict=True):
        assert altitude == pytest.approx(-mapping.setpoint(Cell(0, 0, z)).down_m, abs=1e-9)
