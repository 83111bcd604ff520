"""Whole missions of the agent with the simulated vehicle, against the fake link."""

from __future__ import annotations

import asyncio

from agent_fakes import FakeLink, homing, make_agent, make_vehicle, scripted

from drone_agent.detectors import SimulatedDetector
from drone_agent.grid import Cell


def test_mission_flies_until_found_and_holds_over_the_target(grid):
    async def main():
        async with FakeLink(homing((4, 1))) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, target=(4, 1))
            async with vehicle:
                result = await agent.run()
            return link, vehicle, result

    link, vehicle, result = asyncio.run(main())
    assert result.outcome == "found", result.reason
    assert result.end_action == "hold"
    assert vehicle.mode == "hold"
    assert result.target is not None and result.target.cell == Cell(4, 1, 1)
    # The target is reported on the ground under the cell's centre, with latitude/longitude.
    centre = grid.setpoint(Cell(4, 1, 1))
    assert (result.target.ned.north_m, result.target.ned.east_m, result.target.ned.down_m) == (
        centre.north_m, centre.east_m, 0.0)
    assert result.target.latitude_deg is not None and result.target.longitude_deg is not None
    # p_move = 1: east twice, south once, down twice, then found on arrival at level 1.
    assert [s.action for s in result.steps] == ["east", "east", "south", "down", "down", None]
    assert link.reported()[-1] == {"x": 4, "y": 1, "z": 1, "found": True}
    assert link.decided_seqs() == list(range(6))
    assert link.events("target") and link.events("target")[0]["target"]["cell"] == {"x": 4, "y": 1}
    assert vehicle.commands[:4] == ["connect", "wait_healthy", "arm", "takeoff"]
    assert "start_offboard" in vehicle.commands


def test_every_observation_is_the_cell_the_vehicle_reached_under_move_noise(grid):
    """p_move = 0.5: the vehicle often goes elsewhere; the agent reports where it is."""

    async def main():
        async with FakeLink(homing((0, 4))) as link:
            vehicle = make_vehicle(grid, p_move=0.5, seed=3)
            agent = make_agent(grid, link.url, vehicle=vehicle, target=(0, 4))
            async with vehicle:
                result = await agent.run()
            return link, vehicle, result

    link, vehicle, result = asyncio.run(main())
    assert result.outcome == "found", result.reason
    noisy = [m for m in vehicle.moves if m[1] != m[2]]
    assert noisy, "with p_move 0.5 some moves must go elsewhere"
    for observation, (frm, _, flown) in zip(link.reported()[1:], vehicle.moves, strict=False):
        assert (observation["x"], observation["y"], observation["z"]) == (flown.x, flown.y, flown.z)
        assert frm != flown


def test_looks_report_the_detector_and_moves_report_none(grid):
    async def main():
        async with FakeLink(scripted(["look", "down", "look"])) as link:
            detector = SimulatedDetector((2, 2), obs_accuracy=1.0)
            agent = make_agent(grid, link.url, detector=detector, start=Cell(2, 2, 3))
            async with agent.vehicle:
                result = await agent.run()
            return link, result, detector

    link, result, detector = asyncio.run(main())
    assert result.outcome == "exhausted"
    assert result.end_action == "return"
    observations = link.reported()
    assert observations == [
        {"x": 2, "y": 2, "z": 3, "detection": None},
        {"x": 2, "y": 2, "z": 3, "detection": True},
        {"x": 2, "y": 2, "z": 2, "detection": None},
        {"x": 2, "y": 2, "z": 2, "detection": True},
    ]
    assert len(detector.looks) == 2


def test_no_flight_without_the_service(grid):
    async def main():
        async with FakeLink(homing((0, 0)), refuse_status=401) as link:
            agent = make_agent(grid, link.url)
            async with agent.vehicle:
                result = await agent.run()
            return result, agent.vehicle

    result, vehicle = asyncio.run(main())
    assert result.outcome == "not_started"
    assert "401" in result.reason
    assert "arm" not in vehicle.commands


def test_no_flight_when_launching_outside_the_fence(grid):
    from drone_agent.grid import NedPoint

    async def main():
        async with FakeLink(homing((0, 0))) as link:
            vehicle = make_vehicle(grid, start=NedPoint(-100.0, 0.0, 0.0))
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                return await agent.run(), vehicle

    result, vehicle = asyncio.run(main())
    assert result.outcome == "not_started"
    assert "outside the field's geofence" in result.reason
    assert "arm" not in vehicle.commands
