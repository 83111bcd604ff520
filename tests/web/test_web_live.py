"""The live search in the browser: create from the form, fly from the test, watch it change."""

from __future__ import annotations

import json
import re
from typing import Any

from playwright.sync_api import Page, expect
from web_helpers import Flight, Service, overlay_pixel_at
from websockets.sync.client import connect

from planner.config import ModelConfig
from planner.world import SearchWorld

DRONE_BLUE = (11, 79, 156)


def canvas_png(page: Page, selector: str) -> str:
    return page.eval_on_selector(selector, "canvas => canvas.toDataURL('image/png')")


def fill_form(page: Page, values: dict[str, str]) -> None:
    for control_id, value in values.items():
        control = page.locator(f"#{control_id}")
        if control.evaluate("e => e.tagName") == "SELECT":
            control.select_option(value)
        else:
            control.fill(value)


def test_live_mission_from_form_to_found(page: Page, service: Service, console_errors: list[str],
                                         artifacts: Any) -> None:
    page.goto(service.page_url(token=service.token))
    expect(page.locator("#service-status")).to_have_text("connected")
    # The token left the address bar, and the session keeps it.
    assert "token=" not in page.url

    # The form folds away once there are missions to watch; the operator unfolds it.
    if not page.locator("#create-details").evaluate("d => d.open"):
        page.click("#create-details > summary")
    # A small POMCP budget keeps the test fast and deterministic.
    fill_form(page, {"f-model-variant": "field", "f-model-n": "7", "f-planner-algorithm": "pomcp",
                     "f-planner-time_ms": "", "f-planner-simulations": "300", "f-planner-seed": "3",
                     "f-start-x": "1", "f-start-y": "1", "f-start-z": "4"})
    page.click("#create-submit")
    expect(page.locator("#create-result")).to_contain_text("created")
    mission_token = page.locator("#created-token").inner_text()
    mission_id = page.locator("#create-result").get_attribute("data-mission-id")
    assert mission_id is not None
    expect(page.locator("#mission-title")).to_have_attribute("title", mission_id)
    expect(page.locator("#mission-state")).to_have_text("ready")
    row = page.locator(f"#missions-body tr[data-mission-id='{mission_id}']")
    expect(row).to_contain_text("ready")
    expect(row).to_contain_text("pomcp")

    config = service.mission(mission_id)["config"]
    assert config["planner"]["simulations"] == 300
    assert config["start"] == {"x": 1, "y": 1, "z": 4}
    model = ModelConfig.from_dict(config["model"])
    world = SearchWorld(model, seed=5, start=config["start"], target=(5, 4))
    flight = Flight(service, {"id": mission_id, "token": mission_token}, world)

    # The page watches the mission's events websocket, not a poll.
    expect(page.locator("#feed-status")).to_have_text("live")
    flight.step()
    expect(page.locator("#mission-step")).to_have_text("1")
    expect(page.locator("#mission-state")).to_have_text("flying")
    expect(page.locator("#overlay-layer")).to_have_attribute("data-drone", "1,1,4")
    expect(page.locator("#belief-layer")).to_have_attribute("data-belief-seq", "0")
    assert overlay_pixel_at(page) == DRONE_BLUE
    heat_before = canvas_png(page, "#belief-layer")
    overlay_before = canvas_png(page, "#overlay-layer")
    drone_before = page.locator("#overlay-layer").get_attribute("data-drone")

    # Fly until the drone has moved and looked: the heat map, the marker and the count change.
    while not flight.ended and (flight.seq < 6 or not any(d["action"] == "look" for d in flight.decisions)):
        flight.step()
    last_seq = len(flight.decisions) - 1
    expect(page.locator("#mission-step")).to_have_text(str(last_seq + 1))
    expect(page.locator("#belief-layer")).to_have_attribute("data-belief-seq", str(last_seq))
    last_obs = flight.observations[-1]
    expect(page.locator("#overlay-layer")).to_have_attribute("data-drone", f"{last_obs['x']},{last_obs['y']},{last_obs['z']}")
    assert canvas_png(page, "#belief-layer") != heat_before
    # The legend names the likeliest cell, as the service's belief has it.
    grid = service.belief(mission_id)["grid"]
    peak = max(grid[y][x] for y in range(7) for x in range(7))
    peaks = [f"cell ({x}, {y})" for y in range(7) for x in range(7) if grid[y][x] == peak]
    legend = page.locator("#legend-text").inner_text()
    assert any(f"likeliest {cell}" in legend for cell in peaks), (legend, peaks)
    assert canvas_png(page, "#overlay-layer") != overlay_before
    if page.locator("#overlay-layer").get_attribute("data-drone") != drone_before:
        assert overlay_pixel_at(page) == DRONE_BLUE
    # The planner's mind: seven root actions with visit counts that add up to the simulations.
    expect(page.locator("#mind-body tr")).to_have_count(7)
    visits = [int(v.replace(",", "")) for v in page.locator("#mind-body tr td:nth-child(3)").all_inner_texts()]
    last_stats = flight.decisions[-1]["stats"]
    assert visits == last_stats["visit_counts"]
    expect(page.locator("#mind-simulations")).to_have_text(f"{last_stats['simulations']:,}")
    expect(page.locator("#feed-status")).to_have_text("live")

    # The drone's link: its telemetry and its own events reach the page.
    link_url = (service.base_url.replace("http", "ws", 1)
                + f"/api/v1/missions/{mission_id}/link?token={mission_token}")
    with connect(link_url, open_timeout=10) as link:
        expect(page.locator("#link-status")).to_have_text("connected")
        link.send(json.dumps({"type": "telemetry", "flight_mode": "OFFBOARD", "armed": True,
                              "in_air": True, "battery_percent": 81.0,
                              "cell": {"x": last_obs["x"], "y": last_obs["y"], "z": last_obs["z"]},
                              "position": {"north_m": 12.5, "east_m": -3.0, "down_m": -36.0}}))
        expect(page.locator("#telemetry-text")).to_contain_text("battery 81%")
        expect(page.locator("#telemetry-text")).to_contain_text("mode OFFBOARD")
        expect(page.locator("#telemetry-text")).to_contain_text("36.0 m up")
        link.send(json.dumps({"type": "telemetry", "flight_mode": "HOLD", "battery_percent": 80.0,
                              "event": "link", "message": "no answer to observation 9: holding"}))
        expect(page.locator("#drone-events li")).to_have_text(
            [re.compile(r"link: no answer to observation 9: holding$")])
        page.screenshot(path=str(artifacts / "mission-in-flight.png"), full_page=True)
    expect(page.locator("#link-status")).to_have_text("not connected")

    flight.fly(400)
    assert flight.ended, "the simulated mission did not end within 400 steps"
    final = flight.decisions[-1]
    assert final["state"] == "found"
    expect(page.locator("#mission-state")).to_have_text("found")
    expect(page.locator("#overlay-layer")).to_have_attribute("data-target", "5,4")
    # Where to send the ground team: cell (5, 4) of 10 m cells from the corner at home,
    # heading 0: 45 m north (y), 55 m east (x), the cell's centre.
    expect(page.locator("#found-banner")).to_have_text(
        f"Target found at cell (5, 4) after {len(flight.decisions) - 1} actions: "
        "45.0 m north, 55.0 m east of home (cell centre).")
    expect(page.locator("#abort-button")).to_be_disabled()
    page.screenshot(path=str(artifacts / "mission-found.png"), full_page=True)
    assert console_errors == []
