"""A PX4-like multicopter at the MAVLink level, written with pymavlink.

Nothing installable here emulates PX4 over MAVLink (SITL needs binaries or
Docker), so this fake speaks just enough MAVLink 2 (common dialect) for MAVSDK
4.x to accept it as a PX4 autopilot and fly an offboard mission through it:
`docs/vehicle.md` lists what MAVSDK needs, and this sends exactly that.
It is what the MAVSDK tests fly and what `uav-search demo --mavlink` flies, so
the agent can be pointed at it as at a real PX4 (`udpin://0.0.0.0:PORT` on the
agent's side; this sends to that port).

Behaviour kept from PX4, because the agent's failsafes are designed for it:
- armed state and flight mode travel only in the 1 Hz HEARTBEAT;
- offboard is refused without a recent setpoint, and left after
  `offboard_loss_s` (PX4's COM_OF_LOSS_T, 1 s) without one, to
  `offboard_loss_mode` (COM_OBL_RC_ACT, PX4's default position mode; a
  companion-only vehicle should use hold or land, `docs/px4-setup.md`);
- `rc_takeover()` does what a pilot's mode switch does: position mode;
- takeoff climbs to the vehicle's own takeoff altitude (MIS_TAKEOFF_ALT) and
  holds; land descends and disarms; return climbs, flies home and lands;
- PX4's default speeds, each a parameter: takeoff MPC_TKO_SPEED 1.5 m/s, climb
  MPC_Z_VEL_MAX_UP 3 m/s, descent MPC_Z_VEL_MAX_DN 1.5 m/s, landing
  MPC_LAND_SPEED 0.7 m/s, horizontal MPC_XY_VEL_MAX 12 m/s in offboard and
  MPC_XY_CRUISE 5 m/s in return; the horizontal and vertical motions are
  limited apart, as PX4 limits them. `speed_scale` multiplies them all (the
  tests' and the demo's `--fast`); `speed_m_s` sets one speed for every motion;
- the estimator's origin (`origin_*`, answered to GPS_GLOBAL_ORIGIN requests) is
  not home: the vehicle boots at `home_ned_m` from it, and home is there;
- the world is not perfect: `position_noise_m` on the reported position
  (seeded), a steady `wind_m` that holds the vehicle off its setpoint,
  `refuse_arming(reason)`, `set_gps(False)` (no position; after PX4's
  COM_POS_FS_DELAY, 1 s, it lands), battery drain.

It runs in a thread of its own (pymavlink sockets block) and is a context
manager: `with FakePx4(port) as px4: ...`.
"""

from __future__ import annotations

import logging
import math
import random
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

logger = logging.getLogger(__name__)

# PX4 custom modes: main_mode << 16 | sub_mode << 24.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

MODE_NAMES = {
    (MAIN_MANUAL, 0): "manual",
    (MAIN_ALTCTL, 0): "altctl",
    (MAIN_POSCTL, 0): "posctl",
    (MAIN_AUTO, SUB_READY): "ready",
    (MAIN_AUTO, SUB_TAKEOFF): "takeoff",
    (MAIN_AUTO, SUB_LOITER): "hold",
    (MAIN_AUTO, SUB_MISSION): "mission",
    (MAIN_AUTO, SUB_RTL): "return",
    (MAIN_AUTO, SUB_LAND): "land",
    (MAIN_OFFBOARD, 0): "offboard",
}
MODES_BY_NAME = {name: mode for mode, name in MODE_NAMES.items()}

# What SYS_STATUS must say for MAVSDK's health flags to be all right.
_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
_EARTH_RADIUS_M = 6_371_000.0
# PX4's COM_OBL_RC_ACT values for the offboard-loss modes this fake knows.
_OBL_VALUES = {"posctl": 0, "return": 3, "land": 4, "hold": 5}


@dataclass
class FakePx4Snapshot:
    """A consistent copy of the fake's state, for tests and logs."""

    armed: bool
    mode: str
    north_m: float
    east_m: float
    down_m: float
    in_air: bool
    battery_percent: float
    setpoints_received: int
    commands: list[int]


class FakePx4:
    """A PX4-like vehicle on MAVLink over UDP, sending to `127.0.0.1:port`.

    `speed_m_s` is the speed of every motion; `battery_drain_per_s` lowers the
    battery (percent per second of flight) so that low-battery failsafes can be
    shown; `home_lat_deg`/`home_lon_deg` place the local origin on the globe.
    """

    def __init__(
        self,
        port: int,
        host: str = "127.0.0.1",
        *,
        speed_m_s: float | None = None,
        speed_scale: float = 1.0,
        takeoff_alt_m: float = 2.5,
        rtl_alt_m: float = 30.0,
        offboard_loss_s: float = 1.0,
        offboard_loss_mode: str = "posctl",
        battery_percent: float = 100.0,
        battery_drain_per_s: float = 0.0,
        origin_lat_deg: float = 47.397742,
        origin_lon_deg: float = 8.545594,
        origin_alt_m: float = 488.0,
        home_ned_m: tuple[float, float] = (0.0, 0.0),
        position_noise_m: float = 0.0,
        wind_m: tuple[float, float] = (0.0, 0.0),
        seed: int = 0,
        tick_s: float = 0.02,
        setpoint_filter: Callable[[tuple[float, float, float], tuple[float, float, float]],
                                  tuple[float, float, float]] | None = None,
    ) -> None:
        if offboard_loss_mode not in ("hold", "land", "return", "posctl"):
            raise ValueError(f"offboard_loss_mode: {offboard_loss_mode!r} is not hold, land, return or posctl")
        if speed_scale <= 0 or (speed_m_s is not None and speed_m_s <= 0):
            raise ValueError("speed_scale and speed_m_s must be positive")
        self.address = f"{host}:{port}"
        self.speed_scale = speed_scale
        self.rtl_alt_m = rtl_alt_m
        self.offboard_loss_s = offboard_loss_s
        self.offboard_loss_mode = offboard_loss_mode
        self.battery_drain_per_s = battery_drain_per_s
        self.origin = (origin_lat_deg, origin_lon_deg, origin_alt_m)
        self.home_ned = (float(home_ned_m[0]), float(home_ned_m[1]), 0.0)
        self.position_noise_m = position_noise_m
        self.wind_m = wind_m
        self._rng = random.Random(seed)
        self.tick_s = tick_s
        # Maps (position, new setpoint) to the point actually flown: a disturbance model
        # (the demo gives it the search model's move noise). Applied once per new setpoint.
        self.setpoint_filter = setpoint_filter
        self._raw_setpoint: tuple[float, float, float] | None = None
        self.params: dict[str, tuple[float, int]] = {
            "MIS_TAKEOFF_ALT": (takeoff_alt_m, mavlink.MAV_PARAM_TYPE_REAL32),
            "RTL_RETURN_ALT": (rtl_alt_m, mavlink.MAV_PARAM_TYPE_REAL32),
            "COM_OF_LOSS_T": (offboard_loss_s, mavlink.MAV_PARAM_TYPE_REAL32),
            "COM_OBL_RC_ACT": (float(_OBL_VALUES[offboard_loss_mode]), mavlink.MAV_PARAM_TYPE_INT32),
        }
        # PX4's defaults (m/s); one `speed_m_s` replaces them all.
        speeds = {"MPC_TKO_SPEED": 1.5, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5, "MPC_LAND_SPEED": 0.7,
                  "MPC_XY_VEL_MAX": 12.0, "MPC_XY_CRUISE": 5.0}
        for name, value in speeds.items():
            self.params[name] = (value if speed_m_s is None else speed_m_s, mavlink.MAV_PARAM_TYPE_REAL32)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._connection: Any = None
        self._boot = time.monotonic()
        # Vehicle state, guarded by _lock.
        self._armed = False
        self._mode = (MAIN_AUTO, SUB_READY)
        self._position = list(self.home_ned)  # north, east, down (m) from the estimator's origin
        self._velocity = [0.0, 0.0, 0.0]
        self._setpoint: list[float] | None = None  # where hold and position mode stay
        self._offboard_setpoint: list[float] | None = None
        self._last_setpoint_at = -math.inf
        self._setpoints_received = 0
        self._battery = battery_percent
        self._commands: list[int] = []
        self._rtl_phase = ""
        self._silent = False
        self._dropping_setpoints = False
        self._arming_refusal: str | None = None
        self._gps = True
        self._gps_lost_at: float | None = None
        self._pending_text: str | None = None

    # -- life cycle ----------------------------------------------------------------

    def start(self) -> FakePx4:
        self._connection = mavutil.mavlink_connection(
            f"udpout:{self.address}", source_system=1, source_component=1, dialect="common"
        )
        self._connection.mav.robust_parsing = True
        self._thread = threading.Thread(target=self._run, name=f"fake-px4-{self.address}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        if self._connection is not None:
            self._connection.close()
            self._connection = None

    def __enter__(self) -> FakePx4:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- what tests and the demo do to it ----------------------------------------

    def snapshot(self) -> FakePx4Snapshot:
        with self._lock:
            return FakePx4Snapshot(
                armed=self._armed,
                mode=MODE_NAMES.get(self._mode, "unknown"),
                north_m=self._position[0],
                east_m=self._position[1],
                down_m=self._position[2],
                in_air=self._in_air(),
                battery_percent=self._battery,
                setpoints_received=self._setpoints_received,
                commands=list(self._commands),
            )

    def position_now(self) -> tuple[float, float, float]:
        """The position (north, east, down, m) as it stands, read without the lock: for code
        that runs under another fake's lock (a team's `simulation.airspace`), where taking
        this one's too could deadlock."""
        return (self._position[0], self._position[1], self._position[2])

    def rc_takeover(self) -> None:
        """A pilot flips the mode switch: position mode, offboard setpoints ignored."""
        with self._lock:
            self._set_mode(MODES_BY_NAME["posctl"])

    def set_battery(self, percent: float) -> None:
        with self._lock:
            self._battery = float(percent)

    def drop_setpoints(self, drop: bool) -> None:
        """Lose (or stop losing) every setpoint on the way in: a failing companion link."""
        with self._lock:
            self._dropping_setpoints = drop

    def refuse_arming(self, reason: str | None) -> None:
        """Deny every arming request with `reason` (a failing pre-arm check); None accepts again."""
        with self._lock:
            self._arming_refusal = reason

    def set_gps(self, available: bool) -> None:
        """Lose (or regain) GPS: no position is sent; after 1 s in the air PX4 lands."""
        with self._lock:
            self._gps = available
            self._gps_lost_at = None if available else time.monotonic()

    def set_mode(self, name: str) -> None:
        """A ground station (or PX4 itself) changes the mode."""
        with self._lock:
            self._set_mode(MODES_BY_NAME[name])

    def set_silent(self, silent: bool) -> None:
        """Stop (or resume) sending anything: a cut radio or a dead autopilot."""
        with self._lock:
            self._silent = silent

    # -- the loop ------------------------------------------------------------------

    def _run(self) -> None:
        last_heartbeat = last_telemetry = last_slow = -math.inf
        last_tick = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                self._receive_all()
            except (OSError, ValueError) as error:  # a malformed datagram must not kill the vehicle
                logger.debug("fake px4: receive failed: %s", error)
            with self._lock:
                self._advance(now - last_tick, now)
                silent = self._silent
            last_tick = now
            if not silent:
                try:
                    if now - last_heartbeat >= 1.0:
                        self._send_heartbeat()
                        last_heartbeat = now
                    if now - last_telemetry >= 0.1:
                        self._send_position()
                        last_telemetry = now
                    if now - last_slow >= 0.5:
                        self._send_status()
                        last_slow = now
                except OSError as error:
                    # Nobody listening yet (ICMP port unreachable on loopback): keep trying.
                    logger.debug("fake px4: send failed: %s", error)
            self._stop.wait(self.tick_s)

    def _receive_all(self) -> None:
        while True:
            message = self._connection.recv_match(blocking=False)
            if message is None:
                return
            if self._silent:
                continue
            kind = message.get_type()
            if kind == "COMMAND_LONG" or kind == "COMMAND_INT":
                self._on_command(message)
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                self._on_setpoint(message)
            elif kind == "PARAM_REQUEST_READ":
                self._on_param_read(message)
            elif kind == "PARAM_REQUEST_LIST":
                for index, name in enumerate(self.params):
                    self._send_param(name, index)
            elif kind == "PARAM_SET":
                self._on_param_set(message)

    # -- commands ------------------------------------------------------------------

    def _ack(self, message: Any, result: int) -> None:
        self._connection.mav.command_ack_send(
            message.command, result, 0, 0, message.get_srcSystem(), message.get_srcComponent()
        )

    def _on_command(self, message: Any) -> None:
        command = int(message.command)
        with self._lock:
            self._commands.append(command)
            self._pending_text = None
            result = self._execute(command, message)
            text = self._pending_text
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE and result == mavlink.MAV_RESULT_ACCEPTED:
            self._send_requested(int(message.param1))
        self._ack(message, result)
        if text is not None:
            self._connection.mav.statustext_send(mavlink.MAV_SEVERITY_CRITICAL, text.encode()[:50])

    def _execute(self, command: int, message: Any) -> int:
        accepted, denied = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if message.param1 >= 0.5:
                refusal = self._arming_refusal or ("battery too low" if self._battery < 5.0 else None)
                if refusal is not None:
                    self._pending_text = f"Arming denied: {refusal}"
                    return denied
                self._armed = True
            else:
                if self._in_air() and message.param2 != 21196.0:
                    return denied
                self._armed = False
            return accepted
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not self._armed:
                return denied
            self._set_mode((MAIN_AUTO, SUB_TAKEOFF))
            return accepted
        if command == mavlink.MAV_CMD_NAV_LAND:
            if not self._armed:
                return denied
            self._set_mode((MAIN_AUTO, SUB_LAND))
            return accepted
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if not self._armed:
                return denied
            self._set_mode((MAIN_AUTO, SUB_RTL))
            return accepted
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            mode = (int(message.param2), int(message.param3) if int(message.param2) == MAIN_AUTO else 0)
            if mode not in MODE_NAMES:
                return denied
            if mode[0] == MAIN_OFFBOARD and time.monotonic() - self._last_setpoint_at > 0.5:
                return denied  # PX4 wants the setpoint stream before the switch
            if mode in ((MAIN_AUTO, SUB_LOITER), (MAIN_AUTO, SUB_RTL), (MAIN_AUTO, SUB_LAND)) and not self._armed:
                return denied
            self._set_mode(mode)
            return accepted
        if command in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE):
            return accepted
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _set_mode(self, mode: tuple[int, int]) -> None:
        if mode != self._mode:
            logger.debug("fake px4: mode %s -> %s", MODE_NAMES.get(self._mode), MODE_NAMES.get(mode))
        self._mode = mode
        self._rtl_phase = "climb" if mode == (MAIN_AUTO, SUB_RTL) else ""
        if mode == (MAIN_AUTO, SUB_LOITER) or mode[0] == MAIN_POSCTL:
            self._setpoint = list(self._position)

    def _on_setpoint(self, message: Any) -> None:
        with self._lock:
            if self._dropping_setpoints:
                return
            self._last_setpoint_at = time.monotonic()
            self._setpoints_received += 1
            # Position bits (0..2) clear in type_mask: a position setpoint.
            if not message.type_mask & 0b111:
                raw = (float(message.x), float(message.y), float(message.z))
                if raw != self._raw_setpoint:  # MAVSDK repeats each setpoint at 20 Hz
                    self._raw_setpoint = raw
                    flown = raw
                    if self.setpoint_filter is not None and self._mode[0] == MAIN_OFFBOARD:
                        flown = self.setpoint_filter(tuple(self._position), raw)
                    self._offboard_setpoint = list(flown)

    def _on_param_read(self, message: Any) -> None:
        name = message.param_id if isinstance(message.param_id, str) else message.param_id.decode()
        names = list(self.params)
        if message.param_index >= 0 and not name:
            if message.param_index < len(names):
                self._send_param(names[message.param_index], message.param_index)
            return
        if name in self.params:
            self._send_param(name, names.index(name))

    def _on_param_set(self, message: Any) -> None:
        name = message.param_id if isinstance(message.param_id, str) else message.param_id.decode()
        if name not in self.params:
            return  # PX4 stays silent for an unknown parameter
        with self._lock:
            self.params[name] = (float(message.param_value), self.params[name][1])
            if name == "COM_OF_LOSS_T":
                self.offboard_loss_s = float(message.param_value)
            elif name == "COM_OBL_RC_ACT":
                raw = struct.unpack("<i", struct.pack("<f", float(message.param_value)))[0]
                chosen = {value: mode for mode, value in _OBL_VALUES.items()}.get(raw)
                if chosen is not None:
                    self.offboard_loss_mode = chosen
                    self.params[name] = (float(raw), self.params[name][1])
        self._send_param(name, list(self.params).index(name))

    def _send_param(self, name: str, index: int) -> None:
        value, kind = self.params[name]
        if kind == mavlink.MAV_PARAM_TYPE_INT32:
            # MAVLink carries integer parameters bytewise in the float field.
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        self._connection.mav.param_value_send(name.encode(), value, kind, len(self.params), index)

    def _send_requested(self, message_id: int) -> None:
        if message_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            capabilities = (
                mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            )
            self._connection.mav.autopilot_version_send(
                capabilities, 0x010F0000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1
            )
        elif message_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            self._send_home()
        elif message_id == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            lat, lon, alt = self.origin
            self._connection.mav.gps_global_origin_send(int(lat * 1e7), int(lon * 1e7), int(alt * 1000))

    # -- kinematics ----------------------------------------------------------------

    def _in_air(self) -> bool:
        return self._armed and self._position[2] < -0.2

    def _advance(self, dt: float, now: float) -> None:
        if dt <= 0:
            return
        if self._armed and self._in_air():
            self._battery = max(0.0, self._battery - self.battery_drain_per_s * dt)
        mode = self._mode
        target: list[float] | None = None
        if not self._armed:
            self._velocity = [0.0, 0.0, 0.0]
            return
        if not self._gps and self._gps_lost_at is not None and self._in_air() and mode != (MAIN_AUTO, SUB_LAND):
            if now - self._gps_lost_at > 1.0:  # COM_POS_FS_DELAY: no position, so it lands
                self._set_mode((MAIN_AUTO, SUB_LAND))
                logger.info("fake px4: position lost, failsafe to land")
                mode = self._mode
        vertical_up, vertical_down = self._param("MPC_Z_VEL_MAX_UP"), self._param("MPC_Z_VEL_MAX_DN")
        horizontal = self._param("MPC_XY_CRUISE")
        if mode == (MAIN_AUTO, SUB_TAKEOFF):
            altitude = self.params["MIS_TAKEOFF_ALT"][0]
            target = [self._position[0], self._position[1], -altitude]
            vertical_up = self._param("MPC_TKO_SPEED")
            if abs(self._position[2] + altitude) < 0.05:
                self._set_mode((MAIN_AUTO, SUB_LOITER))
        elif mode[0] == MAIN_OFFBOARD:
            if now - self._last_setpoint_at > self.offboard_loss_s:
                # PX4's offboard-loss failsafe (COM_OBL_RC_ACT).
                self._set_mode(MODES_BY_NAME[self.offboard_loss_mode])
                logger.info("fake px4: offboard setpoints lost, failsafe to %s", self.offboard_loss_mode)
                return
            target = self._offboard_setpoint
            horizontal = self._param("MPC_XY_VEL_MAX")
        elif mode == (MAIN_AUTO, SUB_LAND):
            target = [self._position[0], self._position[1], 0.0]
            vertical_down = self._param("MPC_LAND_SPEED")
            if self._position[2] >= -0.01:
                self._position[2] = 0.0
                self._armed = False
                self._set_mode((MAIN_AUTO, SUB_LOITER))
                return
        elif mode == (MAIN_AUTO, SUB_RTL):
            climb = -max(self.rtl_alt_m, -self._position[2])
            if self._rtl_phase == "climb":
                target = [self._position[0], self._position[1], climb]
                if abs(self._position[2] - climb) < 0.05:
                    self._rtl_phase = "home"
            elif self._rtl_phase == "home":
                target = [self.home_ned[0], self.home_ned[1], self._position[2]]
                if math.hypot(self._position[0] - self.home_ned[0], self._position[1] - self.home_ned[1]) < 0.05:
                    self._rtl_phase = ""
                    self._set_mode((MAIN_AUTO, SUB_LAND))
        else:  # hold, position mode: stay
            target = self._setpoint
        if target is None:
            self._velocity = [0.0, 0.0, 0.0]
            return
        if self.wind_m != (0.0, 0.0) and (mode[0] in (MAIN_OFFBOARD, MAIN_POSCTL) or mode == (MAIN_AUTO, SUB_LOITER)):
            # A steady wind: the vehicle holds off its setpoint by this much.
            target = [target[0] + self.wind_m[0], target[1] + self.wind_m[1], target[2]]
        self._move_towards(target, dt, horizontal, vertical_up, vertical_down)

    def _param(self, name: str) -> float:
        return self.params[name][0] * self.speed_scale

    def _move_towards(self, target: list[float], dt: float, horizontal: float, up: float, down: float) -> None:
        """Fly towards `target`, the horizontal and the vertical speed limited apart (as PX4 does)."""
        dn, de, dd = (t - p for t, p in zip(target, self._position, strict=True))
        distance_h = math.hypot(dn, de)
        step_h = horizontal * dt
        if distance_h <= step_h:
            vn, ve = (dn / dt, de / dt) if distance_h > 1e-9 else (0.0, 0.0)
            self._position[0], self._position[1] = target[0], target[1]
        else:
            vn, ve = dn / distance_h * horizontal, de / distance_h * horizontal
            self._position[0] += vn * dt
            self._position[1] += ve * dt
        limit = down if dd > 0 else up
        if abs(dd) <= limit * dt:
            vd = dd / dt if abs(dd) > 1e-9 else 0.0
            self._position[2] = target[2]
        else:
            vd = math.copysign(limit, dd)
            self._position[2] += vd * dt
        self._velocity = [vn, ve, vd]
        if max(abs(vn), abs(ve), abs(vd)) * dt < 1e-9:
            self._velocity = [0.0, 0.0, 0.0]

    # -- telemetry ------------------------------------------------------------------

    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._boot) * 1000) & 0xFFFFFFFF

    def _send_heartbeat(self) -> None:
        with self._lock:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if self._armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            main, sub = self._mode
            custom = main << 16 | sub << 24
            status = mavlink.MAV_STATE_ACTIVE if self._armed else mavlink.MAV_STATE_STANDBY
        self._connection.mav.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom, status
        )

    def _global(self, north: float, east: float, down: float) -> tuple[int, int, int, int]:
        lat0, lon0, alt0 = self.origin
        lat = lat0 + math.degrees(north / _EARTH_RADIUS_M)
        lon = lon0 + math.degrees(east / (_EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(lat * 1e7), int(lon * 1e7), int((alt0 - down) * 1000), int(-down * 1000)

    def _send_position(self) -> None:
        with self._lock:
            if not self._gps:
                return  # no position estimate without GPS (this vehicle has no other aiding)
            north, east, down = self._position
            vn, ve, vd = self._velocity
            if self.position_noise_m > 0:
                sigma = self.position_noise_m
                north += self._rng.gauss(0.0, sigma)
                east += self._rng.gauss(0.0, sigma)
                down += self._rng.gauss(0.0, sigma / 2)
        lat, lon, alt, relative = self._global(north, east, down)
        mav = self._connection.mav
        mav.local_position_ned_send(self._boot_ms(), north, east, down, vn, ve, vd)
        mav.global_position_int_send(
            self._boot_ms(), lat, lon, alt, relative, int(vn * 100), int(ve * 100), int(vd * 100), 0
        )

    def _send_home(self) -> None:
        lat, lon, alt, _ = self._global(*self.home_ned)
        self._connection.mav.home_position_send(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)

    def _send_status(self) -> None:
        with self._lock:
            battery = self._battery
            gps = self._gps
            landed = (
                mavlink.MAV_LANDED_STATE_IN_AIR if self._in_air() else mavlink.MAV_LANDED_STATE_ON_GROUND
            )
            if self._mode == (MAIN_AUTO, SUB_TAKEOFF):
                landed = mavlink.MAV_LANDED_STATE_TAKEOFF
            elif self._mode == (MAIN_AUTO, SUB_LAND) and self._in_air():
                landed = mavlink.MAV_LANDED_STATE_LANDING
            north, east, down = self._position
        mav = self._connection.mav
        voltage_mv = int(14_000 + 2_800 * battery / 100.0)
        healthy = _SENSORS if gps else _SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        mav.sys_status_send(_SENSORS, _SENSORS, healthy, 200, voltage_mv, 1000, int(battery), 0, 0, 0, 0, 0, 0)
        mav.battery_status_send(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500,
            [voltage_mv // 4] * 4 + [65535] * 6, 1000, -1, -1, int(battery),
        )
        mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
        lat, lon, alt, _ = self._global(north, east, down)
        fix, satellites = (3, 12) if gps else (0, 0)
        mav.gps_raw_int_send(self._boot_ms() * 1000, fix, lat, lon, alt, 80, 120, 0, 0, satellites)
        self._send_home()
