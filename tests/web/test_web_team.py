"""A team mission in the browser: every drone in its colour, the drones' table, one drone stopped."""

from __future__ import annotations

from typing import Any

from playwright.sync_api import Page, expect
from web_helpers import Service, overlay_pixel_at

from planner.team import intended_cell

ACTIONS = ["north", "south", "east", "west", "up", "down", "look"]
# js/team_view.js DRONE_COLOURS[1].
DRONE_1_ORANGE = (0xB3, 0x40, 0x0B)
MODEL = {"variant": "field", "n": 9, "levels": 3, "p_move": 1.0, "obs_accuracy": 0.9,
         "max_steps": 200}


class TeamFlight:
    """A team flown over REST, each drone with its own token on its own route; every move
    lands where it was commanded (p_move 1) and every look sees nothing."""

    def __init__(self, service: Service, created: dict[str, Any]) -> None:
        self.service = service
        self.id = created["id"]
        self.tokens = created["tokens"]
        starts = created["config"]["team"]["starts"]
        self.cells = [(s["x"], s["y"], s["z"]) for s in starts]
        self.seq = [0] * len(self.tokens)
        self.pending: list[str | None] = [None] * len(self.tokens)

    def report(self, drone: int, observation: dict[str, Any]) -> dict[str, Any]:
        response = self.service.client.post(
            f"/api/v1/missions/{self.id}/drones/{drone}/steps",
            json={"seq": self.seq[drone], "observation": observation},
            headers={"Authorization": f"Bearer {self.tokens[drone]}"})
        assert response.status_code == 200, response.text
        decision = response.json()
        self.seq[drone] += 1
        self.pending[drone] = decision["action"]
        return decision

    def step(self, drone: int) -> dict[str, Any]:
        """Drone `drone` reports where its last decision took it, and gets the next."""
        action = self.pending[drone]
        detection = None
        if action is not None:
            self.cells[drone] = intended_cell(MODEL["n"], MODEL["levels"], self.cells[drone],
                                              ACTIONS.index(action))
            detection = False if action == "look" else None
        x, y, z = self.cells[drone]
        observation = {"x": x, "y": y, "z": z}
        if detection is not None:
            observation["detection"] = detection
        return self.report(drone, observation)


def team_mission(service: Service) -> TeamFlight:
    created = service.create(MODEL, {"algorithm": "team-search", "time_ms": 100, "seed": 3},
                             team={"drones": 2, "starts": [{"x": 0, "y": 0, "z": 3},
                                                           {"x": 8, "y": 8, "z": 3}]})
    assert len(created["tokens"]) == 2
    return TeamFlight(service, created)


def team_cells(flight: TeamFlight) -> str:
    return ";".join(",".join(str(v) for v in cell) for cell in flight.cells)


def test_every_drone_in_its_colour_and_one_stopped_while_the_other_flies(
        page: Page, service: Service, console_errors: list[str]) -> None:
    flight = team_mission(service)
    for _ in range(3):
        flight.step(0)
        flight.step(1)
    page.goto(service.page_url(token=service.token, mission_id=flight.id))
    rows = page.locator("#team-body tr")
    expect(page.locator("#team-section")).to_be_visible()
    expect(rows).to_have_count(2)
    expect(page.locator('#team-body tr[data-drone="0"]')).to_have_attribute("data-state", "flying")
    expect(page.locator('#team-body tr[data-drone="1"]')).to_have_attribute("data-state", "flying")
    overlay = page.locator("#overlay-layer")
    expect(overlay).to_have_attribute("data-team", team_cells(flight))
    assert overlay_pixel_at(page, "team", 1) == DRONE_1_ORANGE

    # Live: drone 1's report moves drone 1 only, and the heat map shows the belief after it.
    flight.step(1)
    expect(overlay).to_have_attribute("data-team", team_cells(flight))
    expect(page.locator("#belief-layer")).to_have_attribute("data-belief-source", "drone 1")
    expect(page.locator('#team-body tr[data-drone="1"] .drone-decision')).to_have_text(
        f"{flight.seq[1] - 1}: {flight.pending[1]}")
    # Drone 0's timeline kept its own steps: the slider counts drone 0's decisions.
    expect(page.locator("#slider-value")).to_have_text(f"{flight.seq[0] - 1} / {flight.seq[0] - 1}")

    # Stop drone 1: two presses; the other flies on.
    stop = page.locator('#team-body button.drone-stop[data-drone="1"]')
    stop.click()
    expect(stop).to_have_text("Press again to stop drone 1")
    assert service.mission(flight.id)["team"][1]["state"] == "flying"  # one press stops nothing
    page.locator('#team-body button.drone-stop[data-drone="1"]').click()
    expect(page.locator('#team-body tr[data-drone="1"]')).to_have_attribute("data-state", "stopped")
    expect(page.locator("#team-status")).to_contain_text("Drone 1 told to stop")
    detail = service.mission(flight.id)
    assert [d["state"] for d in detail["team"]] == ["flying", "stopped"]
    assert detail["state"] == "flying"
    assert flight.step(0)["action"] is not None
    expect(page.locator('#team-body tr[data-drone="0"]')).to_have_attribute("data-state", "flying")
    expect(page.locator('#team-body button.drone-stop[data-drone="1"]')).to_be_disabled()
    assert console_errors == []


def test_a_find_by_the_second_drone_is_the_missions(page: Page, service: Service,
                                                   console_errors: list[str]) -> None:
    flight = team_mission(service)
    flight.step(0)
    flight.step(1)
    page.goto(service.page_url(token=service.token, mission_id=flight.id))
    expect(page.locator("#team-body tr")).to_have_count(2)
    x, y, _ = flight.cells[1]
    flight.report(1, {"found": True, "x": x, "y": y, "z": 1})
    expect(page.locator("#mission-state")).to_have_text("found")
    expect(page.locator("#found-banner")).to_contain_text(f"Target found at cell ({x}, {y})")
    assert console_errors == []


def test_a_single_drone_mission_has_no_drones_table(page: Page, service: Service) -> None:
    created = service.create(MODEL, {"algorithm": "field-search", "time_ms": 50})
    page.goto(service.page_url(token=service.token, mission_id=created["id"]))
    expect(page.locator("#mission-state")).to_have_text("ready")
    expect(page.locator("#team-section")).to_be_hidden()
    assert page.locator("#overlay-layer").get_attribute("data-team") is None
