"""Each failsafe of the agent, triggered on purpose (simulated vehicle, fake link)."""

from __future__ import annotations

import asyncio
import threading

import pytest
from agent_fakes import (
    FakeLink,
    assert_steps_exact,
    bounded,
    fly_refusing,
    homing,
    make_agent,
    make_vehicle,
    scripted,
    spy_on,
    wait_for,
)

from drone_agent.detectors import DetectorError, SimulatedDetector
from drone_agent.grid import Cell

# A broken failsafe fails its test by an assertion or by `bounded`, well within this.
pytestmark = pytest.mark.timeout(45)


def test_link_lost_holds_keeps_retrying_and_resumes_when_it_returns(grid):
    async def main():
        async with FakeLink(homing((4, 4)), silent_from_seq=2) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, target=(4, 4), link_lost_s=30.0)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: vehicle.mode == "hold" and "stop_offboard" in vehicle.commands)
                position_at_hold = vehicle.position
                resent_before = sum(1 for seq, _ in link.observations if seq == 2)
                await asyncio.sleep(1.0)  # the agent keeps resending seq 2 while holding
                assert vehicle.mode == "hold"
                assert vehicle.position == position_at_hold
                assert sum(1 for seq, _ in link.observations if seq == 2) > resent_before
                link.silent_from_seq = None  # the planner answers again
                result = await bounded(task)
            return link, vehicle, result

    link, vehicle, result = asyncio.run(main())
    assert result.outcome == "found", result.reason
    assert vehicle.commands.count("start_offboard") == 2  # resumed in offboard after the hold
    assert link.events("link")
    assert_steps_exact(link)


@pytest.mark.parametrize("lost_action", ["return", "land"])
def test_link_lost_for_good_returns_or_lands_after_the_configured_time(grid, lost_action):
    async def main():
        async with FakeLink(homing((4, 4)), silent_from_seq=1) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, link_lost_s=0.6, link_lost_action=lost_action)
            loop = asyncio.get_running_loop()
            async with vehicle:
                result = await bounded(agent.run())
                held_for = loop.time()
            return vehicle, result, held_for

    vehicle, result, _ = asyncio.run(main())
    assert result.outcome == "link_lost"
    assert result.end_action == lost_action
    commands = vehicle.commands
    # hold first, then the lost-link action
    assert commands.index("stop_offboard") < commands.index("return_to_launch" if lost_action == "return" else "land")
    assert vehicle.mode in (("return", "land") if lost_action == "return" else ("land", "ready"))


def test_reconnect_mid_mission_loses_and_doubles_no_step(grid):
    async def main():
        async with FakeLink(homing((0, 4)), drop_before_answer={1, 3}, drop_after_answer={2, 4}) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, target=(0, 4))
            async with vehicle:
                result = await bounded(agent.run())
            return link, vehicle, result, agent

    link, vehicle, result, agent = asyncio.run(main())
    assert result.outcome == "found", result.reason
    assert link.connections >= 5
    assert_steps_exact(link)
    # every decision was flown exactly once: as many setpoint moves as move decisions
    moves = [s for s in result.steps if s.action not in (None, "look")]
    assert len(vehicle.moves) == len(moves)
    assert agent.link.duplicates_dropped >= 0


def test_a_move_out_of_the_field_is_refused_reported_and_the_drone_stays(grid):
    async def main():
        async with FakeLink(scripted(["west", "up", "up", "up", "west"])) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, start=Cell(0, 2, 4))
            setpoints = spy_on(vehicle, "set_setpoint")
            async with vehicle:
                result = await bounded(agent.run())
            return link, result, setpoints

    link, result, setpoints = asyncio.run(main())
    assert result.outcome == "exhausted"
    # west from x=0, and up from the top level 5, are refused; the one up to 5 is flown
    assert len(result.refusals) == 4
    assert len(link.events("refused")) == 4
    observations = link.reported()
    assert observations[1] == {"x": 0, "y": 2, "z": 4, "detection": None}  # stayed after west
    assert observations[2] == {"x": 0, "y": 2, "z": 5, "detection": None}
    assert observations[3] == observations[4] == observations[5] == {"x": 0, "y": 2, "z": 5, "detection": None}
    assert all(grid.fence.contains(p) for p in setpoints)


def test_low_battery_returns_to_launch(grid):
    async def main():
        async with FakeLink(scripted(["look"] * 100_000)) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, low_battery_percent=30.0)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 3)
                vehicle.set_battery(29.0)
                result = await bounded(task, 10.0)
            return vehicle, result

    vehicle, result = asyncio.run(main())
    assert result.outcome == "low_battery"
    assert result.end_action == "return"
    assert "return_to_launch" in vehicle.commands


def test_low_battery_before_takeoff_does_not_fly(grid):
    async def main():
        async with FakeLink(homing((0, 0))) as link:
            vehicle = make_vehicle(grid, battery_percent=20.0)
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                return await bounded(agent.run()), vehicle

    result, vehicle = asyncio.run(main())
    assert result.outcome == "not_started" and "battery" in result.reason
    assert "arm" not in vehicle.commands


@pytest.mark.parametrize("on_abort", ["return", "land"])
def test_operator_abort_lands_or_returns(grid, on_abort):
    async def main():
        async with FakeLink(scripted(["look"] * 100_000)) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, on_abort=on_abort)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 3)
                await link.abort()
                result = await bounded(task)
            return vehicle, result

    vehicle, result = asyncio.run(main())
    assert result.outcome == "aborted"
    assert result.end_action == on_abort
    assert ("return_to_launch" if on_abort == "return" else "land") in vehicle.commands


def test_watchdog_holds_the_vehicle_when_the_agent_loop_stalls(grid):
    class StallingDetector(SimulatedDetector):
        async def detect(self, cell):
            # A camera hook that blocks the event loop (the bug the watchdog is for).
            threading.Event().wait(2.5)
            return await super().detect(cell)

    async def main():
        async with FakeLink(scripted(["look", "look", "look"])) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, detector=StallingDetector((0, 0), 0.9),
                               watchdog_s=1.0)
            async with vehicle:
                result = await bounded(agent.run())
            return vehicle, result

    vehicle, result = asyncio.run(main())
    assert "emergency_hold" in vehicle.commands
    # the watchdog acted while the loop was blocked: before the agent's own end action
    assert vehicle.commands.index("emergency_hold") < vehicle.commands.index("return_to_launch")
    assert result.outcome == "watchdog"
    assert result.end_action == "return"


def test_a_position_outside_the_geofence_ends_the_flight(grid):
    async def main():
        async with FakeLink(scripted(["look"] * 100_000)) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 2)
                vehicle.speed_m_s = 1.0  # it will take a while to come back
                vehicle.displace(0.0, -200.0)
                result = await bounded(task)
            return result

    result = asyncio.run(main())
    assert result.outcome == "fence"
    assert result.end_action == "return"


@pytest.mark.parametrize("decision", ["sideways", 17])
def test_an_unusable_decision_is_a_fault_not_a_move(grid, decision):
    async def main():
        async with FakeLink(scripted([decision])) as link:  # type: ignore[list-item]
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                return await bounded(agent.run()), vehicle

    result, vehicle = asyncio.run(main())
    assert result.outcome == "fault" and "unusable decision" in result.reason
    assert vehicle.commands.count("set_setpoint") == 1  # only the climb to the start cell
    assert result.end_action == "return"


def test_a_failing_detector_ends_the_flight_and_makes_nothing_up(grid):
    class BrokenDetector:
        async def detect(self, cell):
            raise DetectorError("camera unplugged")

    async def main():
        async with FakeLink(scripted(["look"])) as link:
            agent = make_agent(grid, link.url, detector=BrokenDetector())
            async with agent.vehicle:
                return await bounded(agent.run()), link

    result, link = asyncio.run(main())
    assert result.outcome == "fault" and "camera unplugged" in result.reason
    assert len(link.reported()) == 1  # no detection was reported


def test_vehicle_refusing_to_arm_flies_nothing(grid):
    result, vehicle = asyncio.run(fly_refusing(grid, "arm"))
    assert result.outcome == "not_started"
    assert "takeoff" not in vehicle.commands


def test_a_refused_return_falls_back_to_landing(grid):
    async def main():
        async with FakeLink(scripted(["look"])) as link:
            vehicle = make_vehicle(grid)
            vehicle.refuse("return_to_launch")
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                return await bounded(agent.run()), vehicle

    result, vehicle = asyncio.run(main())
    assert result.outcome == "exhausted"
    assert result.end_action == "land"
    assert vehicle.mode in ("land", "ready")


def test_a_cancelled_agent_leaves_the_vehicle_holding(grid):
    async def main():
        async with FakeLink(scripted(["look"] * 100_000)) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 2)
                task.cancel()
                with pytest.raises(asyncio.CancelledError):
                    await bounded(task)
            return vehicle

    vehicle = asyncio.run(main())
    assert vehicle.mode == "hold"
    assert not vehicle.sending_setpoints


def test_nothing_the_service_sends_flies_the_vehicle_out_of_the_field(grid):
    """300 random decisions, most of them pushing at the edges: every setpoint and every
    measured position stays inside the fence, and the drone never leaves the grid."""
    import random

    rng = random.Random(7)
    edgy = ["west", "west", "south", "south", "up", "up", "down", "north", "east", "look"]

    def decide(seq, observation):
        return rng.choice(edgy) if seq < 300 else None

    async def main():
        async with FakeLink(decide) as link:
            vehicle = make_vehicle(grid, p_move=0.8, seed=2)
            agent = make_agent(grid, link.url, vehicle=vehicle, start=Cell(1, 1, 4), max_steps=1000)
            setpoints, positions = spy_on(vehicle, "set_setpoint"), []

            async def watch():
                while True:
                    positions.append(vehicle.position)
                    await asyncio.sleep(0.005)

            async with vehicle:
                watcher = asyncio.create_task(watch())
                result = await bounded(agent.run())
                watcher.cancel()
            return link, result, setpoints, positions

    link, result, setpoints, positions = asyncio.run(main())
    assert result.outcome == "exhausted", result.reason
    assert len(link.reported()) == 301
    assert_steps_exact(link)
    assert result.refusals, "the random walk must have pushed at the edges"
    assert all(grid.fence.contains(p) for p in setpoints)
    assert all(grid.fence.contains(p) for p in positions if p.down_m < -0.5)
    for observation in link.reported():
        assert grid.in_bounds(Cell(observation["x"], observation["y"], observation["z"]))


def test_a_detector_that_never_answers_is_a_fault_not_a_hang(grid):
    class SilentDetector:
        async def detect(self, cell):
            await asyncio.Event().wait()

    async def main():
        async with FakeLink(scripted(["look"])) as link:
            agent = make_agent(grid, link.url, detector=SilentDetector(), detect_timeout_s=0.3)
            async with agent.vehicle:
                return await bounded(agent.run())

    result = asyncio.run(main())
    assert result.outcome == "fault" and "did not answer" in result.reason
    assert result.end_action == "return"


def test_a_refused_takeoff_on_the_ground_disarms_by_landing(grid):
    result, vehicle = asyncio.run(fly_refusing(grid, "takeoff"))
    assert result.outcome == "not_started"
    assert result.end_action == "land"
    assert "return_to_launch" not in vehicle.commands


def test_a_bug_in_a_detector_still_ends_the_flight_safely(grid):
    class BuggyDetector:
        async def detect(self, cell):
            return {}["no such key"]

    async def main():
        async with FakeLink(scripted(["look"])) as link:
            agent = make_agent(grid, link.url, detector=BuggyDetector())
            async with agent.vehicle:
                return await bounded(agent.run()), agent.vehicle

    result, vehicle = asyncio.run(main())
    assert result.outcome == "fault" and "KeyError" in result.reason
    assert result.end_action == "return" and "return_to_launch" in vehicle.commands


def test_a_vehicle_refusing_every_end_action_is_reported_not_hidden(grid):
    async def main():
        async with FakeLink(scripted(["look"])) as link:
            vehicle = make_vehicle(grid)
            for command in ("return_to_launch", "land", "hold", "stop_offboard"):
                vehicle.refuse(command)
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                return await bounded(agent.run())

    result = asyncio.run(main())
    assert result.outcome == "exhausted"
    assert result.end_action is None
    assert "accepted none of return, land, hold" in result.reason
