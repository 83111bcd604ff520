"""`SimulatedVehicle`: the search model's world in process, behind the agent's `Vehicle`.

It flies the grid with simple kinematics whose moves are noisy exactly as the search
model says (`MoveNoise`), and it has the fault hooks the agent's failsafe tests and the
demo use. It is not part of what flies: the agent sees only `drone_agent.vehicle.Vehicle`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import random
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from types import TracebackType

from drone_agent.actions import DISPLACEMENTS
from drone_agent.grid import Cell, GridMapping, NedPoint
from drone_agent.vehicle import (
    DEFAULT_HOME,
    ORIGIN,
    GeoPoint,
    VehicleError,
    VehicleStatus,
)

logger = logging.getLogger(__name__)


class MoveNoise:
    """The model's move noise, applied to position setpoints on the grid.

    A setpoint that is the centre of a neighbouring cell of the cell the vehicle is
    at (one of the six unit displacements) is a move of the model: kept with
    probability `p_move`, else replaced by the centre of one of the other in-bounds
    neighbours, each equally likely (`docs/model.md`, Moves). Any other setpoint is
    returned as it is. `moves` records (from, commanded, flown) for each move.

    `avoidance` (a team's `simulation.airspace.Airspace` member): given the cell the
    vehicle is in and the one the move would land in, the cell it flies to; a landing
    another vehicle has is not flown, and the vehicle holds its cell.
    """

    def __init__(self, grid: GridMapping, p_move: float, rng: random.Random,
                 avoidance: Callable[[Cell, Cell], Cell] | None = None) -> None:
        if not 0.0 < p_move <= 1.0:
            raise ValueError(f"p_move: {p_move!r} is outside (0, 1]")
        self.grid = grid
        self.p_move = p_move
        self.rng = rng
        self.avoidance = avoidance
        self.moves: list[tuple[Cell, Cell, Cell]] = []

    def apply(self, position: NedPoint, setpoint: NedPoint) -> NedPoint:
        grid = self.grid
        here = grid.nearest_cell(position)
        commanded = grid.nearest_cell(setpoint)
        tolerance = 0.25 * grid.field.cell_m
        is_cell_move = (
            position.distance_to(grid.setpoint(here)) <= tolerance
            and setpoint.distance_to(grid.setpoint(commanded)) <= 1e-6
        )
        delta = (commanded.x - here.x, commanded.y - here.y, commanded.z - here.z)
        if not is_cell_move or delta not in DISPLACEMENTS:
            return setpoint
        others = []
        for displacement in DISPLACEMENTS:
            if displacement == delta:
                continue
            cell = Cell(here.x + displacement[0], here.y + displacement[1], here.z + displacement[2])
            if grid.in_bounds(cell):
                others.append(cell)
        flown = commanded
        if others and self.rng.random() >= self.p_move:
            flown = others[self.rng.randrange(len(others))]
        if self.avoidance is not None:
            flown = self.avoidance(here, flown)
        self.moves.append((here, commanded, flown))
        return grid.setpoint(flown)


class SimulatedVehicle:
    """A multicopter in process, flying the grid with the model's move noise.

    A setpoint that is the centre of a neighbouring cell of the cell the vehicle
    is at (one of the six unit displacements) is a move of the model: with
    probability `p_move` the vehicle flies to it; otherwise to the centre of one
    of the other in-bounds neighbours, each equally likely; where the commanded
    neighbour is the only in-bounds one, it is flown with probability 1
    (`docs/model.md`, Moves). Any other setpoint (takeoff, the climb to the
    start cell, re-centring) is flown exactly. The agent never commands a cell
    outside the field, so the model's out-of-bounds case is the agent's refusal.

    Kinematics: straight lines at `speed_m_s` (takeoff at `takeoff_speed_m_s`),
    advanced every `tick_s` by a task that runs between `connect()` and `close()`.
    PX4-like modes: takeoff climbs and then holds, land descends and disarms, return
    climbs to `rtl_alt_m`, flies home and lands, offboard flies the setpoint.
    `wind_m` is a steady wind's push: where the vehicle holds, off its target by
    that much (north, east). `position_noise_m` is the reported position's noise
    (seeded), `horizontal_accuracy_m` what the vehicle says of it.

    The globe: `origin` is the estimator's origin (local NED 0, 0, 0) and `start`
    where the vehicle stands at boot, which is home (return flies there); home
    need not be the origin, as on a real PX4.

    Fault injection for tests: `rc_takeover()`, `set_mode()`, `set_battery()`,
    `displace()`, `refuse(command)`, `stay_out_of_offboard()`,
    `lose_link(uplink=...)` / `restore_link()` (telemetry stops; MAVSDK reports
    disconnected 3 s later; without the uplink the setpoints stop too, and
    offboard is left for `offboard_loss_mode` after `offboard_loss_s`, PX4's
    COM_OF_LOSS_T); `commands` records every call.
    """

    def __init__(
        self,
        grid: GridMapping,
        p_move: float = 1.0,
        *,
        seed: int | None = None,
        speed_m_s: float = 10.0,
        tick_s: float = 0.05,
        battery_percent: float = 100.0,
        battery_drain_per_s: float = 0.0,
        rtl_alt_m: float | None = None,
        origin: GeoPoint = DEFAULT_HOME,
        start: NedPoint = ORIGIN,
        healthy: bool = True,
        takeoff_speed_m_s: float | None = None,
        wind_m: tuple[float, float] = (0.0, 0.0),
        position_noise_m: float = 0.0,
        horizontal_accuracy_m: float | None = None,
        offboard_loss_s: float = 1.0,
        offboard_loss_mode: str = "hold",
    ) -> None:
        if not 0.0 < p_move <= 1.0:
            raise ValueError(f"p_move: {p_move!r} is outside (0, 1]")
        if speed_m_s <= 0 or tick_s <= 0:
            raise ValueError("speed_m_s and tick_s must be positive")
        self.grid = grid
        self.p_move = p_move
        self.noise = MoveNoise(grid, p_move, random.Random(seed))
        self.speed_m_s = speed_m_s
        self.takeoff_speed_m_s = speed_m_s if takeoff_speed_m_s is None else takeoff_speed_m_s
        self.wind_m = wind_m
        self.position_noise_m = position_noise_m
        self.horizontal_accuracy_m = horizontal_accuracy_m
        self.offboard_loss_s = offboard_loss_s
        self.offboard_loss_mode = offboard_loss_mode
        self._noise_rng = random.Random(None if seed is None else seed + 7919)
        self.tick_s = tick_s
        self.battery_drain_per_s = battery_drain_per_s
        self.rtl_alt_m = grid.altitudes_m[-1] if rtl_alt_m is None else rtl_alt_m
        self.commands: list[str] = []
        self._lock = threading.Lock()  # emergency_hold() comes from another thread
        self._refused: set[str] = set()
        self._healthy = healthy
        self._connected = False
        self._armed = False
        self._mode = "ready"
        self._position = start
        self._target: NedPoint | None = None  # what the current mode flies to
        self._offboard_setpoint: NedPoint | None = None
        self._sending_setpoints = False
        self._takeoff_alt_m = 2.5
        self._rtl_phase = ""
        self._battery = battery_percent
        self._origin = origin
        self._home_ned = start
        self._speed = 0.0
        self._ticker: asyncio.Task[None] | None = None
        self._link_up = True
        self._uplink_up = True
        self._link_lost_at = 0.0
        self._frozen: VehicleStatus | None = None  # what MAVSDK last heard while the link is down
        self._setpoints_lost_at: float | None = None
        self._ignore_offboard = False

    async def __aenter__(self) -> SimulatedVehicle:
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    # -- faults --------------------------------------------------------------------------

    def rc_takeover(self) -> None:
        """A pilot flips the mode switch: position mode; offboard setpoints are ignored."""
        with self._lock:
            self._set_mode("posctl")

    def set_battery(self, percent: float) -> None:
        with self._lock:
            self._battery = percent

    def displace(self, north_m: float, east_m: float, down_m: float = 0.0) -> None:
        """A gust: move the vehicle by this much at once (it then flies back to its target)."""
        with self._lock:
            p = self._position
            self._position = NedPoint(p.north_m + north_m, p.east_m + east_m, p.down_m + down_m)

    def set_mode(self, mode: str) -> None:
        """Someone else changes the mode: a ground station, or PX4's own failsafe."""
        with self._lock:
            self._set_mode(mode)

    def refuse(self, command: str) -> None:
        """Make `command` (a method name) fail from now on."""
        self._refused.add(command)

    def stay_out_of_offboard(self) -> None:
        """Accept `start_offboard` but never switch (a vehicle that silently ignores it)."""
        self._ignore_offboard = True

    def lose_link(self, uplink: bool = False) -> None:
        """The autopilot link goes silent: telemetry stops (frozen where it was); with
        `uplink`, setpoints still reach the vehicle (only the downlink is lost)."""
        with self._lock:
            self._frozen = self._status_now()
            self._link_up = False
            self._uplink_up = uplink
            self._link_lost_at = time.monotonic()

    def restore_link(self) -> None:
        with self._lock:
            self._link_up = self._uplink_up = True
            self._frozen = None

    def set_connected(self, connected: bool) -> None:
        if connected:
            self.restore_link()
        else:
            self.lose_link()

    @property
    def position(self) -> NedPoint:
        return self._position

    @property
    def moves(self) -> list[tuple[Cell, Cell, Cell]]:
        """Every move of the model flown: (from, commanded, flown)."""
        return self.noise.moves

    @property
    def mode(self) -> str:
        return self._mode

    # -- the protocol ----------------------------------------------------------------------

    def _command(self, name: str) -> None:
        self.commands.append(name)
        if name in self._refused:
            raise VehicleError(f"{name}: refused by the vehicle (injected fault)")
        if not self._uplink_up and name not in ("connect", "set_setpoint"):
            raise VehicleError(f"{name}: no answer (the autopilot link is down)")

    async def connect(self, timeout_s: float) -> None:
        self._command("connect")
        self._connected = True
        if self._ticker is None:
            self._ticker = asyncio.create_task(self._run(), name="simulated-vehicle")

    async def wait_healthy(self, timeout_s: float) -> None:
        self._command("wait_healthy")
        if not self._healthy:
            raise VehicleError("health checks did not pass: simulated vehicle is unhealthy")

    def status(self) -> VehicleStatus:
        with self._lock:
            if self._frozen is not None:
                # MAVSDK keeps the last values and reports disconnected after 3 s without heartbeats.
                return replace(self._frozen, connected=time.monotonic() - self._link_lost_at < 3.0)
            return self._status_now()

    def geodetic(self, point: NedPoint) -> GeoPoint:
        """The true latitude/longitude of a local NED point (from the estimator's origin)."""
        lat, lon = self.grid.to_geodetic(point, self._origin.latitude_deg, self._origin.longitude_deg)
        return GeoPoint(lat, lon, self._origin.absolute_altitude_m - point.down_m)

    def _status_now(self) -> VehicleStatus:
        position = self._position
        if self.position_noise_m > 0:
            sigma = self.position_noise_m
            position = NedPoint(position.north_m + self._noise_rng.gauss(0.0, sigma),
                                position.east_m + self._noise_rng.gauss(0.0, sigma),
                                position.down_m + self._noise_rng.gauss(0.0, sigma / 2))
        return VehicleStatus(
            connected=self._connected,
            armed=self._armed,
            in_air=self._armed and self._position.down_m < -0.2,
            flight_mode=self._mode,
            healthy=self._healthy,
            health_problems=() if self._healthy else ("simulated",),
            battery_percent=self._battery,
            position=position,
            speed_m_s=self._speed,
            global_position=self.geodetic(position),
            home=self.geodetic(self._home_ned),
            origin=self._origin,
            horizontal_accuracy_m=self.horizontal_accuracy_m,
            position_at=time.monotonic(),
        )

    async def arm(self) -> None:
        self._command("arm")
        with self._lock:
            if not self._healthy:
                raise VehicleError("arm: denied, health checks fail")
            self._armed = True

    async def takeoff(self, altitude_m: float) -> None:
        self._command("takeoff")
        with self._lock:
            if not self._armed:
                raise VehicleError("takeoff: denied, not armed")
            self._takeoff_alt_m = altitude_m
            self._set_mode("takeoff")

    async def start_offboard(self, setpoint: NedPoint) -> None:
        self._command("start_offboard")
        with self._lock:
            if not self._armed:
                raise VehicleError("start_offboard: denied, not armed")
            self._offboard_setpoint = setpoint
            self._sending_setpoints = True
            if not self._ignore_offboard:
                self._set_mode("offboard")

    async def set_setpoint(self, setpoint: NedPoint) -> None:
        self._command("set_setpoint")
        with self._lock:
            if not self._uplink_up:
                return  # lost on the way
            if self._mode == "offboard" and self._offboard_setpoint is not None:
                setpoint = self.noise.apply(self._position, setpoint)
            self._offboard_setpoint = setpoint
            self._sending_setpoints = True

    async def stop_offboard(self) -> None:
        self._command("stop_offboard")
        with self._lock:
            self._sending_setpoints = False
            if self._mode == "offboard":
                self._set_mode("hold")

    async def release_offboard(self) -> None:
        self._command("release_offboard")
        with self._lock:
            self._sending_setpoints = False

    async def hold(self) -> None:
        self._command("hold")
        with self._lock:
            self._sending_setpoints = False
            self._set_mode("hold")

    async def land(self) -> None:
        self._command("land")
        with self._lock:
            self._sending_setpoints = False
            self._set_mode("land")

    async def return_to_launch(self) -> None:
        self._command("return_to_launch")
        with self._lock:
            self._sending_setpoints = False
            self._set_mode("return")

    def emergency_hold(self) -> None:
        self.commands.append("emergency_hold")
        with self._lock:
            self._sending_setpoints = False
            if self._mode == "offboard":
                self._set_mode("hold")

    async def close(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._ticker
            self._ticker = None

    @property
    def sending_setpoints(self) -> bool:
        """True while setpoints are streamed (what MAVSDK does from its own thread)."""
        return self._sending_setpoints

    # -- kinematics ----------------------------------------------------------------------------

    def _set_mode(self, mode: str) -> None:
        if mode != self._mode:
            logger.debug("simulated vehicle: %s -> %s", self._mode, mode)
        self._mode = mode
        self._rtl_phase = "climb" if mode == "return" else ""
        if mode in ("hold", "posctl"):
            self._target = self._position
        self._setpoints_lost_at = None

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        last = loop.time()
        while True:
            await asyncio.sleep(self.tick_s)
            now = loop.time()
            with self._lock:
                self._advance(now - last)
            last = now

    def _advance(self, dt: float) -> None:
        if not self._armed:
            self._speed = 0.0
            return
        p = self._position
        if p.down_m < -0.2:
            self._battery = max(0.0, self._battery - self.battery_drain_per_s * dt)
        target: NedPoint | None
        if self._mode == "takeoff":
            target = NedPoint(p.north_m, p.east_m, -self._takeoff_alt_m)
            if abs(p.down_m + self._takeoff_alt_m) < 1e-6:
                self._set_mode("hold")
        elif self._mode == "offboard":
            target = self._offboard_setpoint
            if not (self._uplink_up and self._sending_setpoints):
                # PX4's offboard-loss failsafe: COM_OF_LOSS_T without setpoints, then COM_OBL_RC_ACT.
                now = time.monotonic()
                self._setpoints_lost_at = self._setpoints_lost_at or now
                if now - self._setpoints_lost_at >= self.offboard_loss_s:
                    self._set_mode(self.offboard_loss_mode)
                    target = self._target if self._mode in ("hold", "posctl") else None
            else:
                self._setpoints_lost_at = None
        elif self._mode == "land":
            target = NedPoint(p.north_m, p.east_m, 0.0)
            if p.down_m >= -1e-6:
                self._armed = False
                self._set_mode("ready")
                self._speed = 0.0
                return
        elif self._mode == "return":
            climb = -max(self.rtl_alt_m, -p.down_m)
            if self._rtl_phase == "climb":
                target = NedPoint(p.north_m, p.east_m, climb)
                if abs(p.down_m - climb) < 1e-6:
                    self._rtl_phase = "home"
            else:
                home = self._home_ned
                target = NedPoint(home.north_m, home.east_m, p.down_m)
                if math.hypot(p.north_m - home.north_m, p.east_m - home.east_m) < 1e-6:
                    self._set_mode("land")
        else:
            target = self._target
        if target is None:
            self._speed = 0.0
            return
        if self._mode in ("offboard", "hold", "posctl") and self.wind_m != (0.0, 0.0):
            # A steady wind: the position controller holds off the target by this much.
            target = NedPoint(target.north_m + self.wind_m[0], target.east_m + self.wind_m[1], target.down_m)
        distance = p.distance_to(target)
        step = (self.takeoff_speed_m_s if self._mode == "takeoff" else self.speed_m_s) * dt
        if distance <= step:
            self._position = target
            self._speed = 0.0 if distance < 1e-9 else distance / dt
        else:
            f = step / distance
            self._position = replace(
                p,
                north_m=p.north_m + (target.north_m - p.north_m) * f,
                east_m=p.east_m + (target.east_m - p.east_m) * f,
                down_m=p.down_m + (target.down_m - p.down_m) * f,
            )
            self._speed = self.speed_m_s
