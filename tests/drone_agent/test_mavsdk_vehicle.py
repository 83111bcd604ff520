"""The MAVSDK path: the real MAVSDK 4.x core on loopback, talking to the pymavlink PX4 fake.

Each test takes a fresh UDP port (two processes can bind one UDP port without
error and split the traffic). MAVSDK's timeouts are wall-clock, so these take
seconds each: keep them few.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import pytest
from agent_fakes import FakeLink, fast_config, homing, scripted, wait_for

pytest.importorskip("mavsdk")
pytest.importorskip("pymavlink")

from drone_agent.agent import Agent  # noqa: E402
from drone_agent.detectors import SimulatedDetector  # noqa: E402
from drone_agent.grid import Cell, FieldConfig, GridMapping, NedPoint  # noqa: E402
from drone_agent.link import LinkClient  # noqa: E402
from drone_agent.mavsdk_vehicle import MavsdkVehicle  # noqa: E402
from drone_agent.vehicle import VehicleError  # noqa: E402
from simulation.px4_like import FakePx4  # noqa: E402

# Failsafe tests: each well under a minute, even through the real MAVSDK core.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(55)]

MAVSDK_CONFIG = dict(
    connect_timeout_s=10.0,
    health_timeout_s=10.0,
    takeoff_timeout_s=15.0,
    settle_tolerance_m=0.5,
    settle_still_s=0.5,
    settle_timeout_s=15.0,
    answer_timeout_s=5.0,
    offboard_confirm_s=5.0,
    watchdog_s=2.0,
    poll_s=0.05,
)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def small_field() -> GridMapping:
    return GridMapping(FieldConfig(cell_m=10.0, camera_hfov_deg=70.0, min_alt_m=5.0), n=3)


def mavsdk_agent(grid: GridMapping, link: FakeLink, vehicle: MavsdkVehicle, target: tuple[int, int],
                 **config) -> Agent:
    return Agent(
        vehicle=vehicle,
        detector=SimulatedDetector(target, obs_accuracy=1.0, seed=1),
        link=LinkClient(link.url, link.mission_id, link.token, backoff_initial_s=0.05),
        grid=grid,
        start=Cell(1, 1, 2),
        config=fast_config(**{**MAVSDK_CONFIG, **config}),
    )


class PacedDetector(SimulatedDetector):
    """A look takes a while, as a camera's does: the mission outlasts the takeover."""

    async def detect(self, cell):
        await asyncio.sleep(0.2)
        return await super().detect(cell)


@dataclass
class LookingFlight:
    px4: FakePx4
    link: FakeLink
    agent: Agent
    task: asyncio.Task
    px4_at_end: Any = None  # the PX4 fake once the link and MAVSDK closed, before it stops


@contextlib.asynccontextmanager
async def looking_flight(**px4_options) -> AsyncIterator[LookingFlight]:
    """A mission of nothing but slow looks, flown through MAVSDK to a PX4 fake on a fresh port,
    under way (three observations reported)."""
    port = free_udp_port()
    with FakePx4(port, speed_m_s=20.0, **px4_options) as px4:
        async with FakeLink(scripted(["look"] * 100_000)) as link, \
                MavsdkVehicle(f"udpin://127.0.0.1:{port}") as vehicle:
            agent = mavsdk_agent(small_field(), link, vehicle, (0, 0))
            agent.detector = PacedDetector((0, 0), obs_accuracy=1.0)
            task = asyncio.create_task(agent.run())
            await wait_for(lambda: len(link.observations) >= 3, timeout_s=40)
            flight = LookingFlight(px4, link, agent, task)
            yield flight
        flight.px4_at_end = px4.snapshot()


def test_a_short_mission_through_mavsdk_until_found_then_return_and_land():
    """Home 36 m from the estimator's origin, as on a real PX4: the target's position is
    the vehicle's own, and the return lands at home."""
    grid = small_field()
    port = free_udp_port()

    async def main():
        with FakePx4(port, speed_m_s=20.0, home_ned_m=(30.0, 20.0), offboard_loss_mode="hold") as px4:
            async with FakeLink(homing((2, 1))) as link, MavsdkVehicle(f"udpin://127.0.0.1:{port}") as vehicle:
                agent = mavsdk_agent(grid, link, vehicle, (2, 1), on_found="return", wait_landed_s=20.0)
                result = await agent.run()
                status = vehicle.status()
            return result, px4.snapshot(), link, status

    result, px4, link, status = asyncio.run(main())
    assert result.outcome == "found", result.reason
    assert [s.action for s in result.steps] == ["east", "down", None]
    assert link.reported()[-1] == {"x": 2, "y": 1, "z": 1, "found": True}
    assert result.target is not None and result.target.cell == Cell(2, 1, 1)
    # Cell (2, 1) is 15 m north and 25 m east of the estimator's origin (FakePx4's default
    # origin), not of home: 1e-6 degrees is 0.1 m, home is 36 m away.
    assert result.target.source == "vehicle"
    assert result.target.latitude_deg == pytest.approx(47.397742 + 15.0 / 111_194.9, abs=1e-6)
    assert result.target.longitude_deg == pytest.approx(
        8.545594 + 25.0 / (111_194.9 * math.cos(math.radians(47.397742))), abs=1e-6)
    assert status.origin is not None and status.origin.latitude_deg == pytest.approx(47.397742, abs=1e-7)
    assert result.end_action == "return"
    assert not px4.armed and px4.mode in ("hold", "land")  # landed at home and disarmed
    assert abs(px4.north_m - 30.0) < 0.5 and abs(px4.east_m - 20.0) < 0.5
    assert 400 in px4.commands and 22 in px4.commands and 176 in px4.commands  # arm, takeoff, set mode
    assert status.home is not None


def test_rc_takeover_through_mavsdk_stops_the_setpoints():
    async def main():
        async with looking_flight() as flight:
            px4, link, task = flight.px4, flight.link, flight.task
            px4.rc_takeover()
            await wait_for(lambda: link.events("takeover"), timeout_s=10)
            # MAVSDK stops repeating the last setpoint about 3 s after offboard was left.
            await asyncio.sleep(4.0)
            first = px4.snapshot().setpoints_received
            await asyncio.sleep(1.5)
            second = px4.snapshot().setpoints_received
            commands_before_abort = list(px4.snapshot().commands)
            await link.abort()
            result = await asyncio.wait_for(task, 30)
        return result, flight.px4_at_end, first, second, commands_before_abort

    result, px4, first, second, commands_before_abort = asyncio.run(main())
    assert result.outcome == "aborted"
    assert result.end_action == "release"
    assert px4.commands == commands_before_abort  # the abort commanded nothing: the pilot has it
    assert px4.mode == "posctl"  # nobody took it back from the pilot
    assert px4.armed
    assert second == first, "setpoints still streamed after the takeover"


def test_px4_offboard_loss_mid_mission_ends_the_agents_setpoints():
    """The setpoints stop reaching PX4 (a failing companion link): PX4's offboard-loss
    failsafe holds after COM_OF_LOSS_T, and the agent, seeing offboard left, lets go."""
    async def main():
        async with looking_flight(offboard_loss_mode="hold") as flight:
            px4, link, task = flight.px4, flight.link, flight.task
            px4.drop_setpoints(True)
            await wait_for(lambda: link.events("takeover"), timeout_s=15)
            await link.abort()
            result = await asyncio.wait_for(task, 30)
        return result, flight.px4_at_end, link

    result, px4, link = asyncio.run(main())
    assert result.outcome == "aborted"
    assert link.events("takeover")[0]["mode"] == "hold"
    assert result.end_action == "release"
    assert px4.mode == "hold" and px4.armed and px4.in_air


def test_watchdog_through_mavsdk_holds_a_hung_agent_that_mavsdk_keeps_alive():
    """The agent's loop blocks: MAVSDK's own thread keeps streaming the setpoint, so
    PX4's offboard-loss failsafe never fires; the watchdog thread must hold."""
    grid = small_field()
    port = free_udp_port()

    stall: list[float] = []

    class StallingDetector(SimulatedDetector):
        async def detect(self, cell):
            stall.append(time.monotonic())
            threading.Event().wait(4.0)  # a camera hook that blocks the event loop
            stall.append(time.monotonic())
            return await super().detect(cell)

    async def main():
        with FakePx4(port, speed_m_s=20.0) as px4:
            async with FakeLink(scripted(["look"] * 5)) as link, \
                    MavsdkVehicle(f"udpin://127.0.0.1:{port}") as vehicle:
                agent = mavsdk_agent(grid, link, vehicle, (0, 0))
                agent.detector = StallingDetector((0, 0), obs_accuracy=1.0)
                modes = []
                stop = threading.Event()

                def sample() -> None:  # from a thread: the loop is blocked
                    while not stop.wait(0.1):
                        modes.append((time.monotonic(), px4.snapshot().mode))

                sampler = threading.Thread(target=sample)
                sampler.start()
                try:
                    result = await agent.run()
                finally:
                    stop.set()
                    sampler.join()
            return result, modes

    result, modes = asyncio.run(main())
    assert result.outcome == "watchdog"
    begin, end = stall[0], stall[1]
    during = [mode for at, mode in modes if begin <= at <= end]
    # offboard when the loop stalled, hold while it was still stalled: the watchdog's doing
    # (MAVSDK kept streaming the setpoint, so the fake PX4 alone would have stayed in offboard)
    assert during[0] == "offboard"
    assert "hold" in during
    assert result.end_action == "return"


def test_px4_offboard_loss_failsafe_catches_a_dead_agent():
    """When the agent process dies, MAVSDK's setpoint stream stops with it and PX4 holds."""
    port = free_udp_port()

    async def main():
        with FakePx4(port, speed_m_s=20.0, offboard_loss_mode="hold") as px4:
            vehicle = MavsdkVehicle(f"udpin://127.0.0.1:{port}")
            await vehicle.connect(10.0)
            await vehicle.wait_healthy(10.0)
            await vehicle.arm()
            await vehicle.takeoff(5.0)
            await wait_for(lambda: px4.snapshot().down_m < -4.9, timeout_s=15)
            await vehicle.start_offboard(NedPoint(0.0, 0.0, -5.0))
            await vehicle.set_setpoint(NedPoint(5.0, 5.0, -8.0))
            await wait_for(lambda: px4.snapshot().mode == "offboard", timeout_s=5)
            await vehicle.close()  # the agent is gone: nothing streams setpoints any more
            died = time.monotonic()
            await wait_for(lambda: px4.snapshot().mode != "offboard", timeout_s=10)
            return px4.snapshot(), time.monotonic() - died

    px4, after = asyncio.run(main())
    assert px4.mode == "hold"
    assert 0.5 < after < 3.0
    assert px4.armed and px4.in_air


def test_connect_times_out_cleanly_without_a_vehicle():
    port = free_udp_port()

    async def main():
        vehicle = MavsdkVehicle(f"udpin://127.0.0.1:{port}")
        started = time.monotonic()
        with pytest.raises(VehicleError, match="no autopilot"):
            await vehicle.connect(1.0)
        await vehicle.close()
        return time.monotonic() - started

    assert asyncio.run(main()) < 5.0


def test_a_vehicle_silent_for_5_s_through_mavsdk_is_lost_then_held_off():
    """The autopilot goes silent (and deaf) for 5 s: MAVSDK's position stops, the agent reports
    vehicle_lost and tells the planner nothing; PX4's offboard-loss failsafe (its default,
    position mode) has acted meanwhile, so on its return the agent holds off as for a takeover."""
    async def main():
        async with looking_flight() as flight:
            px4, link, task = flight.px4, flight.link, flight.task
            px4.set_silent(True)
            await wait_for(lambda: link.events("vehicle_lost"), timeout_s=5)
            at_loss = len(link.reported())
            commands_at_loss = len(px4.snapshot().commands)
            await asyncio.sleep(5.0)
            during = len(link.reported()) - at_loss
            px4.set_silent(False)
            await wait_for(lambda: flight.agent.taken_over is not None, timeout_s=15)
            await wait_for(lambda: link.events("vehicle_back"), timeout_s=5)
            await asyncio.sleep(0.5)
            commands = px4.snapshot().commands[commands_at_loss:]
            await link.abort()
            result = await asyncio.wait_for(task, 30)
        return result, flight.px4_at_end, during, commands, link

    result, px4, during, commands, link = asyncio.run(main())
    assert during == 0
    assert px4.mode == "posctl" and px4.armed
    assert not {400, 22, 21, 20, 176} & set(commands), commands  # no arm, takeoff, land, return, mode
    assert result.outcome == "aborted" and result.end_action == "release"
    assert link.events("vehicle_back")


def test_an_arming_refusal_through_mavsdk_flies_nothing():
    grid = small_field()
    port = free_udp_port()

    async def main():
        with FakePx4(port, speed_m_s=20.0) as px4:
            px4.refuse_arming("Preflight Fail: ekf2 not ready")
            async with FakeLink(homing((0, 0))) as link, MavsdkVehicle(f"udpin://127.0.0.1:{port}") as vehicle:
                agent = mavsdk_agent(grid, link, vehicle, (0, 0))
                result = await asyncio.wait_for(agent.run(), 40)
            return result, px4.snapshot()

    result, px4 = asyncio.run(main())
    assert result.outcome == "not_started" and "arm" in result.reason
    assert 22 not in px4.commands and not px4.armed


def test_gps_loss_through_mavsdk_stops_the_mission_and_leaves_the_landing_to_px4():
    """GPS lost: no position (the vehicle is lost to the agent, which reports nothing more);
    PX4's position-loss failsafe lands, a mode the agent did not command: it yields, and the
    flight ends when PX4 has landed and disarmed."""
    async def main():
        async with looking_flight() as flight:
            px4, link, task = flight.px4, flight.link, flight.task
            px4.set_gps(False)
            await wait_for(lambda: link.events("vehicle_lost"), timeout_s=5)
            at_loss = len(link.reported())
            commands_at_loss = len(px4.snapshot().commands)
            result = await asyncio.wait_for(task, 40)
        return (result, flight.px4_at_end, len(link.reported()) - at_loss,
                flight.px4_at_end.commands[commands_at_loss:])

    result, px4, reported_after, commands = asyncio.run(main())
    assert reported_after == 0
    assert result.outcome == "taken_over" and result.end_action == "release"
    assert not px4.armed
    assert not {400, 22, 21, 20, 176} & set(commands), commands
