"""Helpers of the team-mission tests: a body, a seeded world a drone at a time, a flight."""

from __future__ import annotations

import random
from typing import Any

import httpx
from service_helpers import error_of

from planner.config import ACTION_NAMES, LOOK
from planner.models import detector_accuracy
from planner.team import intended_cell

TEAM_MODEL = {"variant": "field", "n": 7, "levels": 3, "p_move": 0.9, "obs_accuracy": 0.9}


def team_body(drones: int = 2, starts: list[dict[str, int]] | None = None,
              model: dict[str, Any] | None = None, **planner: Any) -> dict[str, Any]:
    team: dict[str, Any] = {"drones": drones}
    if starts is not None:
        team["starts"] = starts
    return {"model": dict(model or TEAM_MODEL),
            "planner": {"simulations": 200, "seed": 3, **planner}, "team": team}


class TeamSim:
    """The world of a team flown one drone step at a time: a static target, each move going
    as commanded with p_move (else to another in-field neighbour), a landing in another
    drone's cell held (its avoidance), a look's detection right with the model's accuracy
    for the level. Seeded: the same calls give the same reports."""

    def __init__(self, model: dict[str, Any], starts: list[list[int]], target: tuple[int, int],
                 seed: int = 0) -> None:
        self.n, self.levels = model["n"], model["levels"]
        self.p_move, self.accuracy = model["p_move"], model["obs_accuracy"]
        self.cells = [tuple(c) for c in starts]
        self.target = target
        self.rng = random.Random(seed)

    def start(self, drone: int) -> dict[str, int]:
        x, y, z = self.cells[drone]
        return {"x": x, "y": y, "z": z}

    def step(self, drone: int, action_name: str) -> dict[str, Any]:
        action = ACTION_NAMES.index(action_name)
        cell = self.cells[drone]
        x, y, z = cell
        if action == LOOK:
            inside = abs(x - self.target[0]) <= z - 1 and abs(y - self.target[1]) <= z - 1
            right = self.rng.random() < detector_accuracy(self.accuracy, z)
            return {"x": x, "y": y, "z": z, "detection": inside == right}
        landing = intended_cell(self.n, self.levels, cell, action)
        if self.rng.random() >= self.p_move:
            around = [intended_cell(self.n, self.levels, cell, a) for a in range(LOOK)]
            around = [c for c in around if c != cell]
            landing = self.rng.choice(around)
        if landing not in self.cells:
            self.cells[drone] = landing
        x, y, z = self.cells[drone]
        if z == 1 and (x, y) == self.target:
            return {"found": True, "x": x, "y": y}
        return {"x": x, "y": y, "z": z, "detection": None}


def post_step(client: httpx.Client, mission_id: str, drone: int, seq: int,
              observation: dict[str, Any], token: str | None = None) -> httpx.Response:
    headers = {"Authorization": f"Bearer {token}"} if token is not None else None
    return client.post(f"/api/v1/missions/{mission_id}/drones/{drone}/steps",
                       json={"seq": seq, "observation": observation}, headers=headers)


class TeamFlight:
    """Flies a team mission over REST, drones in turn, each with its own token."""

    def __init__(self, client: httpx.Client, mission: dict[str, Any], sim: TeamSim) -> None:
        self.client, self.mission, self.sim = client, mission, sim
        self.next_seq = [0] * len(mission["tokens"])
        self.pending: list[dict[str, Any] | None] = [sim.start(i) for i in
                                                     range(len(mission["tokens"]))]
        self.decisions: list[dict[str, Any]] = []
        self.done = [False] * len(mission["tokens"])
        self.cursor = 0

    def step(self, drone: int) -> dict[str, Any] | None:
        """Drone `drone` reports and flies its decision; None once the mission has ended."""
        observation = self.pending[drone]
        assert observation is not None and not self.done[drone]
        response = post_step(self.client, self.mission["id"], drone, self.next_seq[drone],
                             observation, self.mission["tokens"][drone])
        if response.status_code == 409 and error_of(response)["code"] == "mission_ended":
            self.done = [True] * len(self.done)
            return None
        assert response.status_code == 200, response.text
        decision = response.json()
        assert decision["seq"] == self.next_seq[drone] and decision["drone"] == drone
        self.decisions.append(decision)
        self.next_seq[drone] += 1
        if decision["action"] is None:
            self.done[drone] = True
            if decision["state"] != "flying":
                self.done = [True] * len(self.done)
            return decision
        commanded = intended_cell(self.sim.n, self.sim.levels, self.sim.cells[drone],
                                  decision["action_index"])
        assert list(commanded) not in decision["reserved"], decision
        self.pending[drone] = self.sim.step(drone, decision["action"])
        return decision

    def fly(self, order: list[int], steps: int) -> None:
        """`steps` drone steps, drones taken in `order` over and over (skipping done ones);
        the next call goes on where this one stopped in `order`."""
        taken = 0
        while taken < steps and not all(self.done):
            drone = order[self.cursor % len(order)]
            self.cursor += 1
            if not self.done[drone]:
                self.step(drone)
                taken += 1
