"""The ground station restarts mid-mission: the page says so, reconnects, and loses nothing."""

from __future__ import annotations

import re
from pathlib import Path

from playwright.sync_api import Page, expect
from web_helpers import OPERATOR_TOKEN, Flight, free_port, running_service

from planner.config import ModelConfig
from planner.world import SearchWorld

# While the service is down the browser itself logs each refused connection.
SERVICE_DOWN = re.compile(r"(Failed to load resource: net::ERR_CONNECTION_REFUSED"
                          r"|WebSocket connection to 'ws://127\.0\.0\.1:\d+/api/v1/missions/[^']+' failed)")


def test_page_rides_out_a_service_restart(page: Page, tmp_path: Path,
                                          console_errors: list[str]) -> None:
    port = free_port()
    model = ModelConfig(variant="field", n=7)
    with running_service(tmp_path, port, OPERATOR_TOKEN) as first:
        created = first.create({"variant": "field", "n": 7}, {"algorithm": "heuristic"})
        flight = Flight(first, created, SearchWorld(model, seed=4, target=(6, 0)))
        flight.fly(4)
        page.goto(first.page_url(token=OPERATOR_TOKEN, mission_id=created["id"]))
        expect(page.locator("#feed-status")).to_have_text("live")
        expect(page.locator("#mission-step")).to_have_text("4")

    # Down: the page says so instead of showing a frozen picture as if it were live.
    expect(page.locator("#feed-status")).to_contain_text("reconnecting", timeout=10_000)
    expect(page.locator("#service-status")).to_have_text("service unreachable", timeout=10_000)

    with running_service(tmp_path, port, OPERATOR_TOKEN) as second:
        # Back: the feed reconnects by itself (its backoff tops out at 8 s).
        expect(page.locator("#feed-status")).to_have_text("live", timeout=20_000)
        expect(page.locator("#service-status")).to_have_text("connected", timeout=10_000)
        flight.service = second
        flight.fly(2)
        expect(page.locator("#mission-step")).to_have_text("6")
        obs = flight.observations[-1]
        expect(page.locator("#overlay-layer")).to_have_attribute(
            "data-drone", f"{obs['x']},{obs['y']},{obs['z']}")
        # Every step before the restart is still there to replay.
        page.locator("#step-slider").fill("1")
        first_obs = flight.observations[1]
        expect(page.locator("#overlay-layer")).to_have_attribute(
            "data-drone", f"{first_obs['x']},{first_obs['y']},{first_obs['z']}")
    unexpected = [e for e in console_errors if not SERVICE_DOWN.search(e)]
    assert unexpected == []
