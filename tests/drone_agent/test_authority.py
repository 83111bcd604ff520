"""Who commands the vehicle: the pilot and the autopilot first, then the operator, then the agent.

A takeover (RC, a PX4 failsafe, a ground station) in any state, the link-loss hold
included; a vehicle that goes silent; the operator's hold, resume, return, land and
release; the rules of the flight's start (takeoff before offboard, offboard confirmed
in time, every setpoint fenced). Simulated vehicle, fake link; each test is bounded.
"""

from __future__ import annotations

import asyncio

import pytest
from agent_fakes import (
    FakeLink,
    assert_steps_exact,
    bounded,
    homing,
    make_agent,
    make_vehicle,
    scripted,
    spy_on,
    wait_for,
)

from drone_agent.agent import Failsafe
from drone_agent.grid import Cell, Geofence

pytestmark = pytest.mark.timeout(45)

# What the agent must never do while the pilot has the vehicle.
COMMANDING = {"set_setpoint", "start_offboard", "stop_offboard", "hold", "land", "return_to_launch"}


def commands_since(vehicle, index: int) -> set[str]:
    return set(vehicle.commands[index:])


# -- takeovers ---------------------------------------------------------------------------------------


def test_rc_takeover_yields_until_released_then_the_mission_goes_on(grid):
    async def main():
        async with FakeLink(homing((4, 4))) as link:
            vehicle = make_vehicle(grid, speed_m_s=20.0)  # slow enough to take over mid-move
            agent = make_agent(grid, link.url, vehicle=vehicle, target=(4, 4))
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 2)
                vehicle.rc_takeover()
                taken_at = len(vehicle.commands)
                await wait_for(lambda: link.events("takeover"), timeout_s=5)
                reported_at_takeover = len(link.reported())
                await asyncio.sleep(1.0)  # the pilot flies; the agent must keep its hands off
                during = commands_since(vehicle, taken_at)
                mode_during = vehicle.mode
                reported_during = len(link.reported()) - reported_at_takeover
                await link.command("release", by="alice")
                result = await bounded(task)
            return link, vehicle, result, during, mode_during, reported_during

    link, vehicle, result, during, mode_during, reported_during = asyncio.run(main())
    assert not during & COMMANDING, during
    assert mode_during == "posctl"  # nobody took it back from the pilot
    assert reported_during <= 1  # at most the observation already on its way
    assert link.events("takeover")[0]["mode"] == "posctl"
    release = link.answers("release")
    assert release and release[0]["accepted"] and release[0]["by"] == "alice"
    assert result.outcome == "found", result.reason
    assert result.takeovers == 1
    assert vehicle.commands.count("start_offboard") == 2  # re-entered only after the release
    assert_steps_exact(link)


def test_after_a_takeover_an_abort_commands_nothing(grid):
    async def main():
        async with FakeLink(scripted(["look"] * 100_000)) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 3)
                vehicle.set_mode("return")  # e.g. the ground station's RTL
                await wait_for(lambda: link.events("takeover"), timeout_s=5)
                taken_at = len(vehicle.commands)
                await link.command("hold", by="bob")  # refused: the pilot/autopilot has it
                await wait_for(lambda: link.answers("hold"))
                await link.abort()
                result = await bounded(task)
            return link, vehicle, result, taken_at

    link, vehicle, result, taken_at = asyncio.run(main())
    assert result.outcome == "aborted"
    assert result.end_action == "release"
    assert not commands_since(vehicle, taken_at) & COMMANDING
    assert link.answers("hold")[0]["accepted"] is False
    assert vehicle.mode in ("return", "land", "ready")


@pytest.mark.parametrize("who", ["pilot", "px4_failsafe"])
def test_a_takeover_during_the_link_loss_hold_is_kept_when_the_link_returns(grid, who):
    """The service stops answering: the agent holds. The pilot (or PX4) changes the mode
    during the hold. When the link returns the agent must not re-enter offboard."""

    async def main():
        async with FakeLink(homing((4, 4)), silent_from_seq=2) as link:
            vehicle = make_vehicle(grid, speed_m_s=10.0)  # PX4's return still under way at the end
            agent = make_agent(grid, link.url, vehicle=vehicle, target=(4, 4), link_lost_s=30.0,
                               settle_timeout_s=10.0)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: vehicle.mode == "hold" and "stop_offboard" in vehicle.commands)
                if who == "pilot":
                    vehicle.rc_takeover()
                else:
                    vehicle.set_mode("return")  # e.g. PX4's battery failsafe
                await wait_for(lambda: agent.taken_over is not None, timeout_s=5)
                taken_at = len(vehicle.commands)
                link.silent_from_seq = None  # the service answers again
                await wait_for(lambda: 2 in link.decisions)
                await asyncio.sleep(0.5)
                after = commands_since(vehicle, taken_at)
                mode_after = vehicle.mode
                await link.abort()
                result = await bounded(task)
            return vehicle, result, after, mode_after, link

    vehicle, result, after, mode_after, link = asyncio.run(main())
    assert not after & COMMANDING, after
    assert mode_after in (("posctl",) if who == "pilot" else ("return", "land"))
    assert vehicle.commands.count("start_offboard") == 1
    assert result.end_action == "release"
    assert link.events("takeover")


@pytest.mark.parametrize("who", ["pilot", "px4_failsafe"])
def test_a_takeover_during_the_link_loss_hold_is_never_overridden_by_the_lost_link_action(grid, who):
    async def main():
        async with FakeLink(homing((4, 4)), silent_from_seq=1) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, link_lost_s=1.5)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: vehicle.mode == "hold" and "stop_offboard" in vehicle.commands)
                if who == "pilot":
                    vehicle.rc_takeover()
                else:
                    vehicle.set_mode("return")
                await wait_for(lambda: agent.taken_over is not None, timeout_s=5)
                taken_at = len(vehicle.commands)
                result = await bounded(task)
            return vehicle, result, taken_at

    vehicle, result, taken_at = asyncio.run(main())
    # PX4's return may land and disarm before the lost-link time runs out: either way, nothing commanded
    assert result.outcome == "link_lost" if who == "pilot" else result.outcome in ("link_lost", "taken_over")
    assert result.end_action == "release"
    assert not commands_since(vehicle, taken_at) & COMMANDING
    assert vehicle.mode in (("posctl",) if who == "pilot" else ("return", "land", "ready"))


def test_a_pilot_who_lands_after_a_takeover_ends_the_flight(grid):
    async def main():
        async with FakeLink(scripted(["look"] * 100_000)) as link:
            vehicle = make_vehicle(grid, speed_m_s=200.0)
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 2)
                vehicle.rc_takeover()
                await wait_for(lambda: agent.taken_over is not None, timeout_s=5)
                vehicle.set_mode("land")  # the pilot lands it; the sim disarms on the ground
                result = await bounded(task)
            return vehicle, result

    vehicle, result = asyncio.run(main())
    assert result.outcome == "taken_over"
    assert result.end_action == "release"
    assert not vehicle.status().armed


def test_release_is_refused_while_the_agent_has_the_vehicle(grid):
    async def main():
        async with FakeLink(scripted(["look"] * 100_000)) as link:
            agent = make_agent(grid, link.url)
            async with agent.vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 2)
                await link.command("release")
                await link.command("fly to the moon")
                await wait_for(lambda: link.answers("release") and link.answers("fly to the moon"))
                await link.abort()
                await bounded(task)
            return link

    link = asyncio.run(main())
    assert link.answers("release")[0]["accepted"] is False
    assert link.answers("fly to the moon")[0]["accepted"] is False


def test_a_restarted_agent_does_not_take_a_vehicle_from_the_pilot(grid, tmp_path):
    from drone_agent.agent import StepJournal

    journal = StepJournal(tmp_path / "journal.jsonl")

    async def main():
        async with FakeLink(homing((4, 2))) as link:
            observation = {"x": 2, "y": 2, "z": 3, "detection": None}
            link.observations.append((0, observation))
            link.decisions[0] = {"type": "action", "seq": 0, "action": "east", "state": "flying"}
            journal.append({"seq": 0, "observation": observation, "action": "east"})
            vehicle = make_vehicle(grid, start=grid.setpoint(Cell(2, 2, 3)))
            await vehicle.connect(1.0)
            await vehicle.arm()
            vehicle.rc_takeover()  # the pilot flies it while the agent is down
            agent = make_agent(grid, link.url, vehicle=vehicle, journal=journal, target=(4, 2))
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: link.events("takeover"), timeout_s=5)
                await asyncio.sleep(0.5)
                during = set(vehicle.commands)
                await link.command("release")
                result = await bounded(task)
            return link, result, during

    link, result, during = asyncio.run(main())
    assert not during & COMMANDING
    assert result.outcome == "found", result.reason
    assert_steps_exact(link)


# -- the vehicle lost --------------------------------------------------------------------------------


def test_a_vehicle_silent_for_5_s_stops_the_mission_and_resumes_in_offboard_at_the_cell(grid):
    """The telemetry stops (the setpoints still arrive): nothing is reported while it is silent;
    back in offboard where it was sent, the agent goes on, and every step is one that happened."""

    async def main():
        async with FakeLink(homing((4, 4))) as link:
            vehicle = make_vehicle(grid, p_move=1.0)
            agent = make_agent(grid, link.url, vehicle=vehicle, target=(4, 4), vehicle_lost_s=1.0)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 2)
                vehicle.lose_link(uplink=True)
                await wait_for(lambda: link.events("vehicle_lost"), timeout_s=5)
                reported_at_loss = len(link.reported())
                await asyncio.sleep(4.0)
                reported_while_lost = len(link.reported()) - reported_at_loss
                vehicle.restore_link()
                result = await bounded(task)
            return link, vehicle, result, reported_while_lost

    link, vehicle, result, reported_while_lost = asyncio.run(main())
    assert reported_while_lost == 0
    assert link.events("vehicle_back")
    assert result.outcome == "found", result.reason
    assert result.takeovers == 0
    assert_steps_exact(link)
    # every reported move is one the vehicle flew
    moves = [s for s in result.steps if s.action not in (None, "look")]
    assert len(vehicle.moves) == len(moves)


def test_a_vehicle_back_from_silence_out_of_offboard_is_held_off_as_a_takeover(grid):
    """The whole link is lost: no setpoints reach PX4 either, whose offboard-loss failsafe
    holds. When it is back, the agent does not take it back without a release."""

    async def main():
        async with FakeLink(scripted(["north", "south"] * 50_000)) as link:
            vehicle = make_vehicle(grid, offboard_loss_s=0.5)
            agent = make_agent(grid, link.url, vehicle=vehicle, vehicle_lost_s=1.0)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 3)
                vehicle.lose_link()
                await wait_for(lambda: link.events("vehicle_lost"), timeout_s=5)
                lost_at = len(vehicle.commands)
                reported_at_loss = len(link.reported())
                await asyncio.sleep(4.0)
                reported_while_lost = len(link.reported()) - reported_at_loss
                mode_while_lost = vehicle.mode
                vehicle.restore_link()
                await wait_for(lambda: agent.taken_over is not None, timeout_s=5)
                await asyncio.sleep(0.5)
                after = commands_since(vehicle, lost_at)
                await link.abort()
                result = await bounded(task)
            return vehicle, result, reported_while_lost, mode_while_lost, after

    vehicle, result, reported_while_lost, mode_while_lost, after = asyncio.run(main())
    assert reported_while_lost == 0
    assert mode_while_lost == "hold"
    assert not after & (COMMANDING - {"set_setpoint"}), after  # setpoints sent blind are lost on the way
    assert result.end_action == "release"
    assert vehicle.mode == "hold"


def test_a_disconnected_vehicle_is_told_nothing_and_nothing_is_made_up(grid):
    """MAVSDK says disconnected and the position freezes: no move is reported as made."""

    async def main():
        async with FakeLink(scripted(["east", "west"] * 50_000)) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 3)
                vehicle.set_connected(False)
                await wait_for(lambda: link.events("vehicle_lost"), timeout_s=5)
                at_loss = len(link.reported())
                await asyncio.sleep(3.5)  # MAVSDK's own disconnect comes after 3 s
                during = len(link.reported()) - at_loss
                await link.abort()
                result = await bounded(task)
            return result, during

    result, during = asyncio.run(main())
    assert during == 0
    assert result.outcome == "aborted"
    assert result.end_action == "release"  # the vehicle is lost: nothing is commanded blind


# -- the operator ------------------------------------------------------------------------------------


def test_operator_hold_pauses_the_mission_and_resume_goes_on(grid):
    async def main():
        async with FakeLink(homing((4, 4))) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, target=(4, 4))
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 2)
                await link.command("hold", by="carol")
                await wait_for(lambda: vehicle.mode == "hold")
                await asyncio.sleep(0.3)
                paused_at = len(link.reported())
                position = vehicle.position
                await asyncio.sleep(1.0)
                paused = (len(link.reported()) - paused_at, vehicle.position == position, vehicle.mode)
                await link.command("resume", by="carol", frame_id=2)
                result = await bounded(task)
            return link, result, paused

    link, result, paused = asyncio.run(main())
    assert paused == (0, True, "hold")
    hold, resume = link.answers("hold")[0], link.answers("resume")[0]
    assert hold["accepted"] and hold["by"] == "carol"
    assert resume["accepted"] and resume["id"] == 2
    assert result.outcome == "found", result.reason
    assert result.takeovers == 0  # the agent's own hold is no takeover
    assert_steps_exact(link)


@pytest.mark.parametrize(("command", "vehicle_command"), [("return", "return_to_launch"), ("land", "land")])
def test_operator_return_or_land_ends_the_flight(grid, command, vehicle_command):
    async def main():
        async with FakeLink(scripted(["look"] * 100_000)) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle)
            async with vehicle:
                task = asyncio.create_task(agent.run())
                await wait_for(lambda: len(link.observations) >= 2)
                await link.command(command, by="dave")
                result = await bounded(task)
            return link, vehicle, result

    link, vehicle, result = asyncio.run(main())
    assert result.outcome == f"operator_{command}"
    assert result.end_action == command
    assert vehicle_command in vehicle.commands
    assert link.answers(command)[0]["by"] == "dave"


# -- the start of a flight -----------------------------------------------------------------------------


def test_offboard_starts_only_once_the_takeoff_has_reached_its_altitude(grid):
    async def main():
        async with FakeLink(scripted(["look"])) as link:
            vehicle = make_vehicle(grid, takeoff_speed_m_s=8.0)  # PX4 climbs slowly on takeoff
            agent = make_agent(grid, link.url, vehicle=vehicle)
            at_start = spy_on(vehicle, "start_offboard", lambda _point: -vehicle.position.down_m)
            async with vehicle:
                result = await bounded(agent.run())
            return result, at_start

    result, at_start = asyncio.run(main())
    assert result.outcome == "exhausted", result.reason
    takeoff_alt = grid.altitudes_m[0]
    assert at_start and at_start[0] >= 0.9 * takeoff_alt


def test_a_vehicle_that_never_enters_offboard_is_a_fault_in_time(grid):
    async def main():
        async with FakeLink(scripted(["look"] * 100_000)) as link:
            vehicle = make_vehicle(grid)
            vehicle.stay_out_of_offboard()
            agent = make_agent(grid, link.url, vehicle=vehicle, offboard_confirm_s=1.0)
            async with vehicle:
                result = await bounded(agent.run(), 10.0)
            return result, vehicle

    result, vehicle = asyncio.run(main())
    assert result.outcome == "fault" and "did not enter offboard" in result.reason
    assert result.end_action == "return"


def test_every_setpoint_is_fenced_the_climb_to_the_start_included(grid):
    """A start cell outside a (narrowed) fence: the climb's setpoint is refused, never sent."""
    side = grid.n * grid.field.cell_m
    narrowed = Geofence([(0.0, 0.0), (side, 0.0), (side, 0.6 * side), (0.0, 0.6 * side)],
                        ceiling_m=grid.fence.ceiling_m)

    async def main():
        async with FakeLink(scripted(["look"])) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, start=Cell(4, 2, 3))
            agent.grid.fence = narrowed
            sent = spy_on(vehicle, "set_setpoint")
            async with vehicle:
                result = await bounded(agent.run())
            return result, sent

    result, sent = asyncio.run(main())
    assert result.outcome == "fence", result.reason
    assert result.end_action == "hold"
    assert all(narrowed.contains(p) for p in sent)


def test_set_setpoint_refuses_a_point_outside_the_fence_before_anything_else(grid):
    async def main():
        async with FakeLink(scripted([])) as link:
            agent = make_agent(grid, link.url)
            with pytest.raises(Failsafe) as caught:
                await agent._set_setpoint(grid.setpoint(Cell(0, 0, 1)).__class__(-500.0, 0.0, -10.0))
            return caught.value, agent.vehicle.commands

    failsafe, commands = asyncio.run(main())
    assert failsafe.outcome == "fence"
    assert "set_setpoint" not in commands
