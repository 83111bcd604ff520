"""The mission loop of the drone agent, its failsafes and its watchdog.

One `Agent.run()` flies one mission: connect to the vehicle and the link, check
health and that the vehicle stands inside the fence, arm, take off, wait until
the takeoff has reached its altitude, enter offboard at the current position,
climb to the start cell; then, step by step, report the observation `seq` and
fly the decision that answers it: a move to the neighbouring cell (wait until
settled, read the cell actually reached from telemetry, re-centre on it) or a
look (ask the detector); until the service says the mission has ended (found,
aborted, exhausted) or a failsafe ends the flight. The end action is configured:
hold over the target and report its position, or return, or land.

Who may command the vehicle (`docs/agent.md` has the states and the frames):
- the pilot and the autopilot first, always. The agent watches the flight mode
  against the mode it last commanded itself (offboard, hold, takeoff). A mode it
  did not command (an RC switch, a PX4 failsafe, a ground station) is a
  takeover: the agent stops its setpoints, commands no mode, reports a
  `takeover` event, and waits until an operator releases the vehicle back to it
  (a `release` command frame); only then does it re-enter offboard where the
  vehicle is, re-centre on the nearest cell and go on. Whatever ends the flight
  while the pilot has the vehicle (an abort, a lost service link), the agent
  commands nothing (`end_action` "release"); a vehicle that lands and disarms
  under the pilot ends the flight as `taken_over`;
- the vehicle lost: no position for `vehicle_lost_s`, or MAVSDK reporting the
  autopilot disconnected. The agent stops stepping the mission and tells the
  planner nothing until the vehicle is back; it reports `vehicle_lost`. Back in
  offboard at the cell it was flying to, the agent goes on; in any other mode or
  place, it holds off as for a takeover;
- the operator's commands over the link: hold (PX4 hold mode; the mission
  pauses), resume, return, land, release; each answered by a `command` event
  naming who asked and whether it was done.

Failsafes (each one is a test in `tests/drone_agent/test_failsafes.py` and a
mutation in `tests/drone_agent/mutations.py`):
- link lost (no answer for `answer_timeout_s`): hold (PX4 hold mode, so a dead
  agent leaves a holding vehicle), keep resending the same `seq`; when the answer
  comes, re-enter offboard and carry the decision out; after `link_lost_s` of
  hold, `link_lost_action` (return or land). The hold is a mode the agent
  commanded: the mode watch goes on through it;
- a move whose setpoint would leave the field or the geofence is refused and
  reported (telemetry event), and the step's observation is the cell the drone
  is still in, which is also what the model says of such a move; every setpoint
  of every kind goes through one fence check (`_set_setpoint`);
- on a team mission, a move into a cell that the decision's `reserved` names (held
  or reserved by another drone) is refused the same way; a decision whose
  `reserved` is malformed, or a team decision without it, is not flown: `on_fault`;
- battery below `low_battery_percent`: `on_low_battery` (return);
- the operator's abort: `on_abort` (return or land);
- the measured position outside the geofence: `on_fault`;
- the vehicle not in offboard `offboard_confirm_s` after the agent started it: `on_fault`;
- the watchdog: a thread that the supervisor task kicks every `poll_s`; if the
  event loop stalls for `watchdog_s` while in offboard (MAVSDK keeps repeating
  the last setpoint from its own thread, so PX4 would never notice), it stops
  the setpoints and holds from its own thread, and the agent then ends with
  `on_fault`.
Whatever happens, `run()` leaves the vehicle holding, returning or landing, or
in the pilot's hands: never flying a setpoint without an agent.

A step counts as settled within `settle_tolerance_m` of its setpoint; by default
that follows the cell and the position's accuracy: max(1 m, a quarter cell, twice
the reported horizontal accuracy), so a vehicle held a metre or two off by wind
still settles.

With a `StepJournal` (the CLI keeps one per mission), every decision is synced
to disk before it is acted on, and an agent restarted mid-mission (the service's
`hello` says the mission is at step k) takes over the vehicle in the air if it
is holding or in offboard (what a dead agent leaves; any other mode is the
pilot's, and waits for a release): it re-centres on the nearest cell, carries
out decision k-1 if the drone is still where that decision was made (else the
move was made, and it reports the cell), and goes on from seq k. Without the
journal such a mission is refused.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import threading
import time
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from drone_agent.actions import ACTION_NAMES, LOOK, action_index
from drone_agent.detectors import Detector, DetectorError
from drone_agent.grid import Cell, GridMapping, NedPoint
from drone_agent.link import LinkClient, LinkRejected
from drone_agent.vehicle import GeoPoint, Vehicle, VehicleError, VehicleStatus

logger = logging.getLogger(__name__)

END_ACTIONS = ("hold", "return", "land")
# What the operator may ask of the agent over the link (`{"type": "command", "command": ...}`).
OPERATOR_COMMANDS = ("hold", "resume", "return", "land", "release")
# How long the vehicle must be heard again before it counts as back (over one heartbeat period).
VEHICLE_BACK_S = 1.2
# The flight modes each mode the agent commands may show without anyone else having acted:
# PX4's takeoff ends in hold (loiter), its return lands at the end.
_MODE_FAMILY = {
    "offboard": ("offboard",),
    "hold": ("hold",),
    "takeoff": ("takeoff", "hold"),
    "return": ("return", "land"),
    "land": ("land",),
}


@dataclass(frozen=True)
class AgentConfig:
    """Every knob of the agent, in one place (seconds, metres, percent)."""

    connect_timeout_s: float = 30.0
    health_timeout_s: float = 60.0
    link_connect_timeout_s: float = 30.0
    # A mission `preparing` (the service solving its offline vectors) is waited for on the
    # ground, before arming: minutes on a slow ground station are harmless there.
    prepare_timeout_s: float = 900.0
    takeoff_alt_m: float | None = None  # None: the altitude of level 1
    takeoff_timeout_s: float = 60.0
    settle_tolerance_m: float | None = None  # None: max(1 m, cell/4, 2 x horizontal accuracy)
    settle_still_s: float = 1.0
    still_speed_m_s: float = 0.2
    settle_timeout_s: float = 60.0
    detect_timeout_s: float = 30.0  # a look that takes longer is a detector fault
    answer_timeout_s: float = 5.0
    link_lost_s: float = 30.0
    link_lost_action: str = "return"
    vehicle_lost_s: float = 1.0  # no position for this long: the vehicle is lost
    low_battery_percent: float = 25.0
    on_low_battery: str = "return"
    on_found: str = "hold"
    on_abort: str = "return"
    on_exhausted: str = "return"
    on_fault: str = "return"
    offboard_confirm_s: float = 5.0
    watchdog_s: float = 2.0
    poll_s: float = 0.1
    telemetry_interval_s: float = 1.0
    max_steps: int = 5000
    wait_landed_s: float = 0.0  # after return/land, keep reporting until landed (0: do not wait)

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if item.name.endswith("_action") or item.name.startswith("on_"):
                allowed = ("return", "land") if item.name in ("link_lost_action", "on_abort") else END_ACTIONS
                if value not in allowed:
                    raise ValueError(f"agent.{item.name}: {value!r} is not one of {allowed}")
            elif item.name == "takeoff_alt_m":
                if value is not None and not (isinstance(value, int | float) and 1.0 <= value <= 500.0):
                    raise ValueError(f"agent.takeoff_alt_m: {value!r} is outside [1, 500]")
            elif item.name == "settle_tolerance_m":
                if value is not None and not (
                    isinstance(value, int | float) and not isinstance(value, bool) and 0.05 <= value <= 100.0
                ):
                    raise ValueError(f"agent.settle_tolerance_m: {value!r} is outside [0.05, 100] (or null)")
            elif item.name == "max_steps":
                if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                    raise ValueError(f"agent.max_steps: {value!r} is not a positive integer")
            elif item.name == "low_battery_percent":
                if not (isinstance(value, int | float) and 0.0 <= value <= 100.0):
                    raise ValueError(f"agent.low_battery_percent: {value!r} is outside [0, 100]")
            elif isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise ValueError(f"agent.{item.name}: {value!r} is not a non-negative number")
        for name in ("poll_s", "watchdog_s", "answer_timeout_s", "vehicle_lost_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"agent.{name}: must be positive")
        if self.watchdog_s <= 2 * self.poll_s:
            raise ValueError("agent.watchdog_s: must exceed twice poll_s, or the watchdog trips on its own")
        if self.vehicle_lost_s <= 2 * self.poll_s:
            raise ValueError("agent.vehicle_lost_s: must exceed twice poll_s")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> AgentConfig:
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise ValueError(f"agent: expected an object, got {type(data).__name__}")
        unknown = sorted(set(data) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"agent.{unknown[0]}: unknown setting")
        return cls(**dict(data))


@dataclass
class Target:
    """Where the target was found: the vehicle's own position at the find.

    `latitude_deg`/`longitude_deg` are the vehicle's global position when the
    detector saw the target (`source` "vehicle"); without one, the local position
    converted from the estimator's origin (`source` "origin"); else None. `ned` is
    the vehicle's local position then, on the ground (down 0).
    """

    cell: Cell
    ned: NedPoint
    latitude_deg: float | None
    longitude_deg: float | None
    source: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "cell": {"x": self.cell.x, "y": self.cell.y},
            **self.ned.to_dict(),
            "latitude_deg": self.latitude_deg,
            "longitude_deg": self.longitude_deg,
            "source": self.source,
        }


@dataclass
class StepRecord:
    seq: int
    observation: dict[str, Any]
    action: str | None
    cell: Cell
    refused: bool = False


@dataclass
class AgentResult:
    """How a flight ended. `outcome` is the mission's end (found, aborted, exhausted)
    or the failsafe that ended it (link_lost, low_battery, fence, watchdog, fault,
    taken_over, operator_return, operator_land) or not_started; `end_action` is what
    the vehicle was told ("release": nothing, the pilot has it). `takeovers` counts
    the times the agent yielded; `unsettled` the steps that hit the settle timeout."""

    outcome: str
    reason: str = ""
    end_action: str | None = None
    steps: list[StepRecord] = field(default_factory=list)
    refusals: list[str] = field(default_factory=list)
    target: Target | None = None
    final_state: str | None = None
    takeovers: int = 0
    unsettled: int = 0

    @property
    def ok(self) -> bool:
        return self.outcome in ("found", "exhausted")


def reserved_cells(decision: Mapping[str, Any], grid: GridMapping, drone: int | None) -> frozenset[Cell]:
    """The cells a decision says the other drones hold or have reserved: its `reserved`, checked.

    A decision that names its drone (`drone`) is a team decision: it must be this agent's
    drone's (`drone`, None being drone 0 on the single-drone routes) and carry `reserved`,
    a list of [x, y, z] cells of the field. A single-drone decision names neither and
    reserves nothing. Anything else is a fault of the service's answer: a ValueError that
    names the field, and the decision is not flown (a drone that cannot tell where the
    others are must not move blindly).
    """
    if "drone" in decision:
        named = decision["drone"]
        mine = 0 if drone is None else drone
        if isinstance(named, bool) or not isinstance(named, int) or named != mine:
            raise ValueError(f"drone: the decision is for drone {named!r}, this agent flies drone {mine}")
        if "reserved" not in decision:
            raise ValueError("reserved: missing from a team decision: the other drones' cells are unknown")
    raw = decision.get("reserved", [])
    if not isinstance(raw, list):
        raise ValueError(f"reserved: {raw!r:.80} is not a list of [x, y, z] cells")
    cells = set()
    for i, item in enumerate(raw):
        if not (isinstance(item, list) and len(item) == 3
                and all(isinstance(v, int) and not isinstance(v, bool) for v in item)):
            raise ValueError(f"reserved[{i}]: {item!r:.80} is not an [x, y, z] cell of three integers")
        cell = Cell(*item)
        if not grid.in_bounds(cell):
            raise ValueError(f"reserved[{i}]: {item} is outside the field "
                             f"(x, y in 0..{grid.n - 1}, z in 1..{grid.levels})")
        cells.add(cell)
    return frozenset(cells)


def _cell_list(cells: frozenset[Cell]) -> list[list[int]]:
    return [[cell.x, cell.y, cell.z] for cell in sorted(cells)]


class Failsafe(Exception):
    """A condition that ends the flight with `action` (`release`: touch nothing)."""

    def __init__(self, outcome: str, action: str, reason: str) -> None:
        super().__init__(f"{outcome}: {reason}")
        self.outcome = outcome
        self.action = action
        self.reason = reason


class Suspended(Exception):
    """The agent may not fly now: the pilot has the vehicle, it is lost, or the mission is paused."""


class MissionOver(Exception):
    """The service ended the mission (found, aborted, exhausted, failed)."""

    def __init__(self, state: str, frame: Mapping[str, Any] | None = None) -> None:
        super().__init__(state)
        self.state = state
        self.frame = dict(frame or {})


class NotStarted(Exception):
    """The flight could not start (no vehicle, unhealthy, link refused...): nothing was flown."""


class Watchdog:
    """A thread that calls `on_trip` once if not kicked for `timeout_s` while active.

    It is a thread, not a task, on purpose: what it guards against is the event
    loop itself not running.
    """

    def __init__(self, timeout_s: float, on_trip: Callable[[], None]) -> None:
        self.timeout_s = timeout_s
        self.on_trip = on_trip
        self.tripped = threading.Event()
        self._active = False
        self._last_kick = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="agent-watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None

    def kick(self) -> None:
        self._last_kick = time.monotonic()

    def activate(self, active: bool) -> None:
        self.kick()
        self._active = active

    def _run(self) -> None:
        while not self._stop.wait(min(0.1, self.timeout_s / 4)):
            if self._active and not self.tripped.is_set() and time.monotonic() - self._last_kick > self.timeout_s:
                stalled = time.monotonic() - self._last_kick
                logger.error("watchdog: the agent loop has not run for %.1f s: stopping setpoints, holding", stalled)
                self.tripped.set()
                try:
                    self.on_trip()
                except Exception:  # the watchdog must survive a failing vehicle to log it
                    logger.exception("watchdog: the emergency hold failed")


class StepJournal:
    """The agent's own log of decisions, one JSON line each, synced to disk before acting.

    With it a restarted agent takes over a mission in flight (`Agent._resume`). Lines
    that do not parse (a write cut by a power loss) are skipped.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def append(self, entry: Mapping[str, Any]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a", encoding="utf-8") as handle:
            handle.write(json.dumps(dict(entry)) + "\n")
            handle.flush()
            os.fsync(handle.fileno())

    def load(self) -> dict[int, dict[str, Any]]:
        entries: dict[int, dict[str, Any]] = {}
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return entries
        for line in text.splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(entry, dict) and isinstance(entry.get("seq"), int):
                # A seq is journaled when its observation is sent, and again with its decision.
                entries[entry["seq"]] = {**entries.get(entry["seq"], {}), **entry}
        return entries


class Agent:
    """Flies one mission (one drone of a team mission: the link's `drone`). `run()` returns an
    `AgentResult` and never raises for a flight fault."""

    def __init__(
        self,
        *,
        vehicle: Vehicle,
        detector: Detector,
        link: LinkClient,
        grid: GridMapping,
        start: Cell,
        config: AgentConfig | None = None,
        on_step: Callable[[StepRecord], None] | None = None,
        journal: StepJournal | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.journal = journal
        self.detector = detector
        self.link = link
        self.grid = grid
        self.start = grid.check_cell(start, "start")
        self.config = config or AgentConfig()
        self.on_step = on_step
        self.result = AgentResult(outcome="not_started")
        self.watchdog = Watchdog(self.config.watchdog_s, self._emergency_hold)
        self.cell: Cell | None = None
        self._airborne = False  # armed by the agent: every end must leave it safe
        # The mode the agent last commanded, the mode shown when it did, and whether the
        # vehicle has shown the commanded one since: what tells a takeover from our own change.
        self._commanded_mode: str | None = None
        self._modes_before: tuple[str, ...] = ("unknown",)
        self._mode_confirmed = False
        self._mode_commanded_at = 0.0
        self._last_setpoint: NedPoint | None = None
        self._taken_over: str | None = None  # why the agent yielded; None: the agent may command
        self._setpoints_released = True
        self._vehicle_lost_since: float | None = None
        self._fresh_since: float | None = None
        self._operator_hold: str | None = None  # who asked the mission to pause
        self._battery_reported = False
        self._found_fix: tuple[NedPoint | None, GeoPoint | None] | None = None
        self._events: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=100)
        self._authority_changed = asyncio.Event()  # set when the agent may fly again

    # -- who may command the vehicle ------------------------------------------------------------

    @property
    def taken_over(self) -> str | None:
        """Why the agent has yielded the vehicle (None while it may command it)."""
        return self._taken_over

    @property
    def vehicle_lost(self) -> bool:
        return self._vehicle_lost_since is not None

    @property
    def _offboard_owned(self) -> bool:
        return self._commanded_mode == "offboard" and self._taken_over is None

    def _may_command(self) -> bool:
        return self._taken_over is None and self._vehicle_lost_since is None

    def _require_flight(self) -> None:
        """Raise `Suspended` unless the agent may fly the mission now (in offboard, its own)."""
        if self.watchdog.tripped.is_set():
            raise Failsafe("watchdog", self.config.on_fault, "the agent loop stalled")
        if self._commanded_mode == "offboard" and self._mode_confirmed and self._taken_over is None:
            mode = self.vehicle.status().flight_mode
            if mode not in _MODE_FAMILY["offboard"] and self._vehicle_lost_since is None:
                self._yield_to(f"the vehicle left offboard for {mode} (RC, a PX4 failsafe or a ground station)", mode)
        if not self._may_command() or self._operator_hold is not None or self._commanded_mode != "offboard":
            raise Suspended()

    def _expect_mode(self, mode: str) -> None:
        # Until the vehicle shows the new mode it may still show the old one, or where the old
        # one leads by itself (PX4's takeoff ends in hold).
        shown = self.vehicle.status().flight_mode
        self._modes_before = (shown, *_MODE_FAMILY.get(self._commanded_mode or "", ()))
        self._commanded_mode = mode
        self._mode_confirmed = False
        self._mode_commanded_at = time.monotonic()

    async def _command_mode(self, mode: str, command: Callable[[], Awaitable[None]]) -> None:
        """Every mode change the agent makes: only while it may command, and expected first,
        so that the mode watch does not take the agent's own change for a takeover."""
        if not self._may_command():
            raise Suspended()
        previous = (self._commanded_mode, self._modes_before, self._mode_confirmed, self._mode_commanded_at)
        self._expect_mode(mode)
        try:
            await command()
        except BaseException:
            self._commanded_mode, self._modes_before, self._mode_confirmed, self._mode_commanded_at = previous
            raise

    def _yield_to(self, reason: str, mode: str) -> None:
        """A mode the agent did not command: from now on it commands nothing until released."""
        if self._taken_over is not None:
            return
        logger.warning("agent: takeover: %s; no more setpoints or mode commands until released", reason)
        self._taken_over = reason
        self._setpoints_released = False
        self._commanded_mode = None
        self.watchdog.activate(False)
        self.result.takeovers += 1
        self._event("takeover", f"{reason}: the agent commands nothing until an operator releases the vehicle",
                    mode=mode, by="pilot or autopilot")

    async def _wait_flyable(self) -> None:
        """Wait while the pilot has the vehicle, it is lost, or the operator holds."""
        while not self._may_command() or self._operator_hold is not None:
            self._authority_changed.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(1.0):  # a bounded wait: the flags are also read anew
                    await self._authority_changed.wait()

    def settle_tolerance_m(self) -> float:
        """How near the setpoint counts as there: configured, else from the cell and the accuracy."""
        if self.config.settle_tolerance_m is not None:
            return self.config.settle_tolerance_m
        accuracy = self.vehicle.status().horizontal_accuracy_m
        tolerance = max(1.0, 0.25 * self.grid.field.cell_m)
        if accuracy is not None and math.isfinite(accuracy):
            tolerance = max(tolerance, 2.0 * accuracy)
        # Never so wide that a neighbouring cell's centre would count as this one's.
        return min(tolerance, 0.45 * self.grid.field.cell_m)

    # -- the whole flight ---------------------------------------------------------------------

    async def run(self) -> AgentResult:
        self.watchdog.start()
        try:
            async with asyncio.TaskGroup() as services:
                link_task = services.create_task(self.link.run(), name="link")
                telemetry_task = services.create_task(self._telemetry_loop(), name="telemetry")
                try:
                    await self._supervised_flight()
                finally:
                    telemetry_task.cancel()
                    await self._flush_events()
                    link_task.cancel()
        finally:
            self.watchdog.stop()
            await self._make_safe()
        return self.result

    async def _supervised_flight(self) -> None:
        ending: BaseException | None = None
        try:
            async with asyncio.TaskGroup() as flight:
                flight.create_task(self._supervise(), name="supervisor")
                flight.create_task(self._fly(), name="flight")
        except* (Failsafe, MissionOver, NotStarted) as group:
            failsafes = [e for e in group.exceptions if isinstance(e, Failsafe)]
            ending = failsafes[0] if failsafes else group.exceptions[0]
        except* Exception as group:
            # A vehicle, detector or link fault, or a bug: the flight still ends safely.
            ending = group.exceptions[0]
            if not isinstance(ending, VehicleError | DetectorError | LinkRejected | ValueError | TimeoutError):
                logger.exception("agent: unexpected error in flight", exc_info=ending)
        await self._finish(ending)

    async def _finish(self, ending: BaseException | None) -> None:
        config = self.config
        result = self.result
        if isinstance(ending, NotStarted):
            result.outcome, result.reason = "not_started", str(ending)
            logger.error("agent: not started: %s", ending)
            if self._airborne:
                # Armed but not flying the mission (takeoff refused or failed): land, which
                # on the ground simply disarms; in the air it is the configured fault action.
                await self._end_with(config.on_fault if self.vehicle.status().in_air else "land")
            return
        if isinstance(ending, MissionOver):
            result.final_state = ending.state
            result.outcome = ending.state
            action = {
                "found": config.on_found,
                "aborted": config.on_abort,
                "exhausted": config.on_exhausted,
            }.get(ending.state, config.on_fault)
            result.reason = f"the service ended the mission: {ending.state}"
            # On a team mission another drone may have found it: the target is this drone's
            # only when its own last observation was the find.
            found_here = bool(result.steps) and bool(result.steps[-1].observation.get("found"))
            if ending.state == "found" and found_here and self.cell is not None:
                result.target = self._target(self.cell)
                logger.info("agent: target found at %s", result.target.to_dict())
                self._event("target", f"target found under cell ({self.cell.x}, {self.cell.y})",
                            target=result.target.to_dict())
        elif isinstance(ending, Failsafe):
            result.outcome, result.reason, action = ending.outcome, ending.reason, ending.action
            logger.warning("agent: failsafe %s: %s -> %s", ending.outcome, ending.reason, ending.action)
        else:
            result.outcome = "watchdog" if self.watchdog.tripped.is_set() else "fault"
            result.reason = f"{type(ending).__name__}: {ending}"
            action = config.on_fault
            logger.error("agent: flight fault: %s -> %s", result.reason, action)
        if action != "release" and not self._may_command():
            why = self._taken_over or "the vehicle is lost"
            logger.warning("agent: would %s, but %s: commanding nothing", action, why)
            result.reason += f"; not commanded ({action}): {why}"
            action = "release"
        self._event("end", f"{result.outcome}: {result.reason}", outcome=result.outcome, end_action=action)
        await self._end_with(action)

    async def _end_with(self, action: str) -> None:
        self.result.end_action = action
        self.watchdog.activate(False)
        if action == "release" or not self._may_command():
            # A pilot (or PX4's own failsafe) has the vehicle: stop setpoints, command nothing.
            self.result.end_action = "release"
            self._commanded_mode = None
            await self._quietly(self.vehicle.release_offboard())
            return
        if not self.vehicle.status().armed and not self._airborne:
            return
        attempts = {"hold": ("hold", "land"), "return": ("return", "land", "hold"), "land": ("land", "hold")}[action]
        for attempt in attempts:
            try:
                if attempt == "hold":
                    if self._offboard_owned:
                        await self._command_mode("hold", self.vehicle.stop_offboard)
                    else:
                        await self._command_mode("hold", self.vehicle.hold)
                elif attempt == "return":
                    await self._command_mode("return", self.vehicle.return_to_launch)
                else:
                    await self._command_mode("land", self.vehicle.land)
                self._airborne = attempt == "hold"
                if attempt != action:
                    self.result.end_action = attempt
                    logger.error("agent: %s was refused; the vehicle is told to %s instead", action, attempt)
                break
            except VehicleError as error:
                logger.error("agent: end action %s failed: %s", attempt, error)
        else:
            logger.critical("agent: the vehicle accepted none of %s: a pilot must take over", attempts)
            self.result.end_action = None
            self.result.reason += f"; the vehicle accepted none of {', '.join(attempts)}"
        if self.result.end_action in ("return", "land") and self.config.wait_landed_s > 0:
            await self._wait_landed()

    async def _wait_landed(self) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.wait_landed_s
        while loop.time() < deadline:
            status = self.vehicle.status()
            if not status.armed:
                logger.info("agent: landed and disarmed")
                return
            family = _MODE_FAMILY.get(self._commanded_mode or "", ())
            if family and status.flight_mode not in (*family, *self._modes_before):
                # The pilot took over the return or the landing: report it, command nothing.
                self._yield_to(f"the vehicle left {self._commanded_mode} for {status.flight_mode}",
                               status.flight_mode)
                return
            await asyncio.sleep(self.config.poll_s)
        logger.warning("agent: still armed %.0f s after %s", self.config.wait_landed_s, self.result.end_action)

    async def _make_safe(self) -> None:
        # The last line: an exception nobody expected, or a cancelled agent (Ctrl-C).
        if self._offboard_owned:
            logger.warning("agent: leaving with the vehicle in offboard: holding")
            self._commanded_mode = "hold"
            with contextlib.suppress(VehicleError):
                await asyncio.shield(self.vehicle.stop_offboard())

    async def _quietly(self, command: Any) -> None:
        try:
            await command
        except VehicleError as error:
            logger.error("agent: %s", error)

    # -- the flight itself -----------------------------------------------------------------------

    async def _fly(self) -> None:
        config = self.config
        vehicle = self.vehicle
        try:
            await vehicle.connect(config.connect_timeout_s)
            await self.link.wait_connected(config.link_connect_timeout_s)
        except (VehicleError, LinkRejected) as error:
            raise NotStarted(str(error)) from error
        except TimeoutError:
            raise NotStarted(f"no link to the service within {config.link_connect_timeout_s} s") from None
        owed = await self._owed_step()
        if owed is not None:
            await self._resume(*owed)
            return
        await self._wait_prepared()
        try:
            await vehicle.wait_healthy(config.health_timeout_s)
        except VehicleError as error:
            raise NotStarted(str(error)) from error
        status = vehicle.status()
        if status.position is None or not self.grid.fence.contains_horizontal(
            status.position.north_m, status.position.east_m
        ):
            raise NotStarted(
                f"the vehicle stands at {status.position} outside the field's geofence: launch from "
                "inside the field (or move field.origin_ned_m)"
            )
        if status.battery_percent is not None and status.battery_percent <= config.low_battery_percent:
            raise NotStarted(f"battery at {status.battery_percent:.0f}%, not above {config.low_battery_percent}%")
        takeoff_alt = config.takeoff_alt_m or self.grid.altitudes_m[0]
        try:
            await vehicle.arm()
            self._airborne = True
            await self._command_mode("takeoff", lambda: vehicle.takeoff(takeoff_alt))
        except VehicleError as error:
            raise NotStarted(f"arm/takeoff refused: {error}") from error
        cell = await self._climb_to_start(takeoff_alt)
        await self._step_loop(cell, 0, {**cell.to_dict(), "detection": None})

    async def _wait_prepared(self) -> None:
        """Stay on the ground while the service prepares the mission's planner."""
        if self.link.mission_state != "preparing":
            return
        timeout_s = self.config.prepare_timeout_s
        logger.info("the mission is preparing (its planner's offline vectors are being solved); "
                    "waiting on the ground, at most %.0f s", timeout_s)
        try:
            await self.link.wait_prepared(timeout_s)
        except TimeoutError:
            raise NotStarted(f"the mission was still preparing after {timeout_s:.0f} s") from None
        if self.link.ended.is_set():
            state = (self.link.end_frame or {}).get("state", "ended")
            raise NotStarted(f"the mission ended while preparing: {state}")

    async def _climb_to_start(self, takeoff_alt: float) -> Cell:
        """Wait for the takeoff, enter offboard where the vehicle is, fly to the start cell."""
        took_off = False
        while True:
            try:
                if self._commanded_mode != "offboard":
                    if not took_off:
                        # Offboard only once PX4's takeoff has lifted the vehicle clear of the ground.
                        await self._wait_airborne(takeoff_alt)
                    took_off = True
                    here = self.vehicle.status().position
                    assert here is not None
                    await self._start_offboard(here)
                    self._event("offboard", "offboard started; climbing to the start cell")
                await self._fly_to_cell(self.start)
                cell = self._read_cell(self.start)
                if cell != self.start:
                    raise Failsafe("fault", self.config.on_fault,
                                   f"could not reach the start cell {self.start.to_dict()}")
                return cell
            except Suspended:
                await self._wait_flyable()
                status = self.vehicle.status()
                if status.in_air and status.position is not None and -status.position.down_m >= 1.0:
                    took_off = True  # released or resumed in the air: no takeoff to wait for

    async def _resume(self, seq: int, entry: dict[str, Any]) -> None:
        """Take a mission over in flight (the agent restarted): owe observation `seq`.

        The journal says where decision seq-1 was made and what it was. If the drone
        is still in that cell, the decision was not carried out (or was a look, or a
        refused move): carry it out now. Otherwise the move was made: report the cell.
        Either way the service gets one observation per decision, as if nothing happened.
        A vehicle in a mode other than hold or offboard is the pilot's: wait for a release.
        """
        status = self.vehicle.status()
        if not (status.armed and status.in_air) or status.position is None:
            raise NotStarted(f"the mission is at step {seq}, but the vehicle is not flying: nothing to take over")
        if not self.grid.fence.contains(status.position):
            raise NotStarted(f"the mission is at step {seq}, but the vehicle is outside the geofence")
        self._airborne = True
        try:
            observed = entry["observation"]
            made_at = Cell(int(observed["x"]), int(observed["y"]), int(observed["z"]))
            action = action_index(entry["action"])
            reserved = reserved_cells({"reserved": entry.get("reserved", [])}, self.grid, None)
        except (KeyError, TypeError, ValueError) as error:
            raise NotStarted(f"the journal's step {seq - 1} is unusable: {error}") from None
        logger.warning("agent: taking over the mission at step %d (decision %d: %s at %s)",
                       seq, seq - 1, ACTION_NAMES[action], made_at.to_dict())
        self._event("resume", f"agent restarted: taking over at step {seq}")
        if status.flight_mode not in ("hold", "offboard"):
            self._yield_to(f"the restarted agent found the vehicle in {status.flight_mode}", status.flight_mode)
        cell, observation = await self._carry_out(made_at, action, reserved, regain_first=True)
        self.cell = cell
        await self._step_loop(cell, seq, observation)

    async def _owed_step(self) -> tuple[int, dict[str, Any]] | None:
        """None for a new mission; (seq, journal entry of seq-1) for one to take over."""
        # The service greets with where the mission stands; a greeting is not part of the
        # contract, so its absence is no error.
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(1.0):
                await self.link.greeted.wait()
        if self.link.ended.is_set():
            state = (self.link.end_frame or {}).get("state")
            raise NotStarted(f"the mission has already ended ({state})")
        hello = self.link.hello or {}
        next_seq = hello.get("next_seq", 0)
        if not isinstance(next_seq, int) or next_seq <= 0:
            return None
        entry = None if self.journal is None else (await asyncio.to_thread(self.journal.load)).get(next_seq - 1)
        last = hello.get("last_decision")
        if entry is not None and "action" not in entry and isinstance(last, dict) and last.get("seq") == next_seq - 1:
            # Decided, but the answer never arrived.
            entry = {**entry, "action": last.get("action"), "reserved": last.get("reserved", [])}
        if entry is None or entry.get("action") is None:
            raise NotStarted(
                f"the mission is already at step {next_seq} and this agent's journal does not have "
                "its last decision: it was flown by another agent (or without --journal)"
            )
        return next_seq, entry

    async def _wait_airborne(self, altitude_m: float) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.takeoff_timeout_s
        while True:
            if not self._may_command() or self._operator_hold is not None:
                raise Suspended()
            status = self.vehicle.status()
            if status.in_air and status.position is not None and -status.position.down_m >= 0.9 * altitude_m:
                return
            if loop.time() > deadline:
                raise Failsafe("fault", "land", f"takeoff did not reach {altitude_m:.1f} m in time")
            await asyncio.sleep(self.config.poll_s)

    async def _start_offboard(self, point: NedPoint) -> None:
        self._check_fence(point)
        self._last_setpoint = point
        await self._command_mode("offboard", lambda: self.vehicle.start_offboard(point))
        self._setpoints_released = False
        self.watchdog.activate(True)

    async def _step_loop(self, cell: Cell, seq: int, observation: dict[str, Any]) -> None:
        config = self.config
        self.cell = cell
        while True:
            if self.journal is not None:
                # The observation before it is sent: the service may decide on it and the
                # agent die before the answer arrives (the hello then names the decision).
                await asyncio.to_thread(self.journal.append, {"seq": seq, "observation": observation})
            answer = await self._exchange(seq, observation)
            kind = answer.get("type")
            if kind == "error":
                raise Failsafe("fault", config.on_fault, f"the service refused observation {seq}: {answer}")
            if kind == "done" or answer.get("action") is None:
                self._record(seq, observation, None, cell)
                raise MissionOver(str(answer.get("state", "ended")), answer)
            try:
                action = action_index(answer["action"])
            except (ValueError, KeyError) as error:
                raise Failsafe("fault", config.on_fault, f"unusable decision {answer!r}: {error}") from None
            try:
                reserved = reserved_cells(answer, self.grid, self.link.drone)
            except ValueError as error:
                raise Failsafe("fault", config.on_fault,
                               f"the service's decision {seq} is unusable, not flown: {error}") from None
            self._record(seq, observation, ACTION_NAMES[action], cell)
            if self.journal is not None:
                # Before acting on it: a restarted agent must know what it was doing.
                await asyncio.to_thread(
                    self.journal.append, {"seq": seq, "observation": observation, "action": ACTION_NAMES[action],
                                          "reserved": _cell_list(reserved)}
                )
            if seq + 1 >= config.max_steps:
                raise MissionOver("exhausted", {"reason": f"agent max_steps {config.max_steps}"})
            cell, observation = await self._carry_out(cell, action, reserved)
            self.cell = cell
            seq += 1

    async def _carry_out(self, made_at: Cell, action: int, reserved: frozenset[Cell] = frozenset(), *,
                         regain_first: bool = False) -> tuple[Cell, dict[str, Any]]:
        """Carry out the decision `action` made at `made_at`, with the cells the other drones
        hold or have reserved (`reserved`); its observation says what happened.

        A takeover, a lost vehicle or a pause interrupts it (`Suspended`): once the agent
        may fly again it re-centres on the nearest cell. Still at `made_at`, the decision
        is carried out (again); elsewhere, the move happened (by the vehicle or the pilot)
        and the cell is what is reported, with a look at level 1.
        """
        cell = await self._regain() if regain_first else made_at
        while True:
            try:
                if cell == made_at:
                    return await self._execute(made_at, action, reserved)
                return cell, await self._arrival(cell)
            except Suspended:
                cell = await self._regain()

    async def _regain(self) -> Cell:
        """Wait until the agent may fly, re-enter offboard if it is not in it, re-centre."""
        while True:
            await self._wait_flyable()
            try:
                if self._commanded_mode != "offboard":
                    status = self.vehicle.status()
                    if status.position is None:
                        raise Failsafe("fault", self.config.on_fault, "no position telemetry")
                    await self._start_offboard(status.position)
                    self._event("offboard", "offboard re-entered where the vehicle is")
                position = self.vehicle.status().position
                assert position is not None
                here = self.grid.nearest_cell(position)
                await self._fly_to_cell(here)
                self.cell = self._read_cell(here)
                return self.cell
            except Suspended:
                continue

    def _record(self, seq: int, observation: dict[str, Any], action: str | None, cell: Cell) -> None:
        record = StepRecord(seq=seq, observation=observation, action=action, cell=cell)
        self.result.steps.append(record)
        logger.info("step %d: at %s observed %s -> %s", seq, cell.to_dict(), observation, action)
        if self.on_step is not None:
            self.on_step(record)

    async def _execute(self, cell: Cell, action: int,
                       reserved: frozenset[Cell] = frozenset()) -> tuple[Cell, dict[str, Any]]:
        self._require_flight()
        if action == LOOK:
            detection = await self._detect(cell)
            self._require_flight()  # a look taken while someone else flew is no look at this cell
            return cell, {**cell.to_dict(), "detection": bool(detection)}
        commanded = self.grid.neighbour(cell, action)
        assert commanded is not None
        reason = None
        if not self.grid.in_bounds(commanded):
            reason = f"{ACTION_NAMES[action]} from {cell.to_dict()} would leave the field"
        elif not self.grid.fence.contains(self.grid.setpoint(commanded)):
            reason = f"{ACTION_NAMES[action]} from {cell.to_dict()}: the setpoint is outside the geofence"
        elif commanded in reserved:
            reason = (f"{ACTION_NAMES[action]} from {cell.to_dict()} would enter {commanded.to_dict()}, "
                      "which another drone holds or has reserved")
        if reason is not None:
            # Refused: the drone stays, which is also the model's outcome of an out-of-bounds move
            # (and, on a team, what the reservation rule allows: nobody reserves a held cell).
            logger.warning("agent: refused: %s", reason)
            self.result.refusals.append(reason)
            self._event("refused", reason, action=ACTION_NAMES[action], cell=cell.to_dict())
            return cell, {**cell.to_dict(), "detection": None}
        await self._fly_to_cell(commanded, moving_from=cell)
        reached = self._read_cell(commanded)
        if reached != commanded:
            logger.info("agent: commanded %s, reached %s", commanded.to_dict(), reached.to_dict())
        # Fly the centre of the cell actually reached, so that what PX4 flies and what we report agree.
        position = self.vehicle.status().position
        if position is not None and position.distance_to(self.grid.setpoint(reached)) > self.settle_tolerance_m():
            await self._fly_to_cell(reached)
        return reached, await self._arrival(reached)

    async def _arrival(self, cell: Cell) -> dict[str, Any]:
        """The observation on arriving at `cell`: where it is, and at level 1 whether the target is there."""
        observation: dict[str, Any] = {**cell.to_dict(), "detection": None}
        if cell.z == 1:
            # At level 1 the camera sees one cell and is never wrong (the model): this is
            # how reaching the target, the model's terminal state, is observed.
            status = self.vehicle.status()
            fix = (status.position, status.global_position)
            found = await self._detect(cell)
            self._require_flight()
            if found:
                self._found_fix = fix
                observation = {**cell.to_dict(), "found": True}
        return observation

    async def _detect(self, cell: Cell) -> bool:
        try:
            async with asyncio.timeout(self.config.detect_timeout_s):
                return bool(await self.detector.detect(cell))
        except TimeoutError:
            raise DetectorError(f"the detector did not answer within {self.config.detect_timeout_s} s") from None

    async def _fly_to_cell(self, cell: Cell, moving_from: Cell | None = None) -> None:
        setpoint = self.grid.setpoint(cell)
        await self._set_setpoint(setpoint)
        await self._settle(setpoint, moving_from)

    async def _set_setpoint(self, setpoint: NedPoint) -> None:
        """The one way to a setpoint: fenced, and only while the agent flies offboard itself."""
        self._check_fence(setpoint)
        self._require_flight()
        self._last_setpoint = setpoint
        await self.vehicle.set_setpoint(setpoint)

    def _check_fence(self, point: NedPoint) -> None:
        if not self.grid.fence.contains(point):
            raise Failsafe("fence", "hold", f"setpoint {point.to_dict()} is outside the geofence: refused")

    async def _settle(self, setpoint: NedPoint, moving_from: Cell | None) -> None:
        """Wait until at the setpoint, or still at a cell centre other than the start, or timeout."""
        config = self.config
        loop = asyncio.get_running_loop()
        deadline = loop.time() + config.settle_timeout_s
        still_since: float | None = None
        while True:
            self._require_flight()
            status = self.vehicle.status()
            position = status.position
            now = loop.time()
            tolerance = self.settle_tolerance_m()
            if position is not None:
                if position.distance_to(setpoint) <= tolerance:
                    return
                speed = status.speed_m_s
                nearest = self.grid.nearest_cell(position)
                at_centre = position.distance_to(self.grid.setpoint(nearest)) <= tolerance
                if speed is not None and speed <= config.still_speed_m_s and at_centre and nearest != moving_from:
                    still_since = now if still_since is None else still_since
                    if now - still_since >= config.settle_still_s:
                        return
                else:
                    still_since = None
            if now >= deadline:
                logger.warning("agent: not settled at %s after %.0f s", setpoint.to_dict(), config.settle_timeout_s)
                self.result.unsettled += 1
                return
            await asyncio.sleep(config.poll_s)

    def _read_cell(self, expected: Cell) -> Cell:
        position = self.vehicle.status().position
        if position is None:
            raise Failsafe("fault", self.config.on_fault, "no position telemetry")
        return self.grid.nearest_cell(position)

    async def _exchange(self, seq: int, observation: dict[str, Any]) -> dict[str, Any]:
        config = self.config
        loop = asyncio.get_running_loop()
        holding_since: float | None = None
        while True:
            try:
                async with asyncio.timeout(config.answer_timeout_s):
                    answer = await self.link.exchange(seq, observation)
            except TimeoutError:
                answer = None
            except LinkRejected as error:
                if holding_since is None:
                    await self._hold_for_link(seq)
                raise Failsafe("link_lost", config.link_lost_action, str(error)) from None
            if answer is not None:
                if holding_since is not None:
                    # Offboard is re-entered by the next step (`_carry_out`), if the agent still may.
                    logger.info("agent: link back after %.1f s of hold", loop.time() - holding_since)
                    self._event("link", f"link back after {loop.time() - holding_since:.1f} s")
                return answer
            if holding_since is None:
                holding_since = loop.time()
                await self._hold_for_link(seq)
            elif loop.time() - holding_since >= config.link_lost_s:
                raise Failsafe(
                    "link_lost", config.link_lost_action,
                    f"no answer to observation {seq} for {config.answer_timeout_s + config.link_lost_s:.0f} s",
                )

    async def _hold_for_link(self, seq: int) -> None:
        logger.warning("agent: no answer to observation %d in %.1f s: holding", seq, self.config.answer_timeout_s)
        self._event("link", f"no answer to observation {seq}: holding")
        if self._offboard_owned and self._may_command():
            self.watchdog.activate(False)
            await self._command_mode("hold", self.vehicle.stop_offboard)

    # -- the supervisor ------------------------------------------------------------------------------

    async def _supervise(self) -> None:
        config = self.config
        while True:
            self.watchdog.kick()
            if self.watchdog.tripped.is_set():
                raise Failsafe("watchdog", config.on_fault, "the agent loop stalled; the watchdog held the vehicle")
            if self._airborne and self.link.ended.is_set() and self.link.end_frame is not None:
                state = str(self.link.end_frame.get("state", "ended"))
                if state != "found":  # found is the answer to an observation: the flight loop ends it
                    raise MissionOver(state, self.link.end_frame)
            while not self.link.commands.empty():
                await self._on_command(self.link.commands.get_nowait())
            status = self.vehicle.status()
            if self._airborne:
                self._watch_vehicle_link(status)
            if self._taken_over is not None:
                if not self._setpoints_released:
                    self._setpoints_released = True
                    await self._quietly(self.vehicle.release_offboard())
                if self._airborne and not status.armed and status.connected:
                    raise Failsafe("taken_over", "release", f"{self._taken_over}; then landed and disarmed")
            elif self._vehicle_lost_since is None:
                if self._airborne and status.in_air:
                    self._check_battery_and_fence(status)
                self._watch_mode(status)
            elif status.connected:
                # No position, but heartbeats: the mode is fresh (PX4's position-loss failsafe lands).
                self._watch_mode(status)
            await asyncio.sleep(config.poll_s)

    def _check_battery_and_fence(self, status: VehicleStatus) -> None:
        config = self.config
        if status.battery_percent is not None and status.battery_percent < config.low_battery_percent:
            raise Failsafe(
                "low_battery", config.on_low_battery,
                f"battery at {status.battery_percent:.0f}% < {config.low_battery_percent}%",
            )
        if status.position is not None and not self.grid.fence.contains(status.position):
            raise Failsafe("fence", config.on_fault, f"the vehicle is outside the geofence at {status.position}")

    def _watch_mode(self, status: VehicleStatus) -> None:
        """A mode the agent did not command is a takeover; offboard not entered in time, a fault."""
        commanded = self._commanded_mode
        if commanded is None or not status.armed:
            return
        mode = status.flight_mode
        if mode in _MODE_FAMILY[commanded]:
            self._mode_confirmed = True
        elif self._mode_confirmed or mode not in (*self._modes_before, "unknown"):
            self._yield_to(f"the vehicle left {commanded} for {mode} (RC, a PX4 failsafe or a ground station)", mode)
        elif commanded == "offboard" and time.monotonic() - self._mode_commanded_at > self.config.offboard_confirm_s:
            raise Failsafe("fault", self.config.on_fault,
                           f"the vehicle did not enter offboard within {self.config.offboard_confirm_s} s")

    def _watch_vehicle_link(self, status: VehicleStatus) -> None:
        """No position for `vehicle_lost_s`, or disconnected: lost. Back: go on only as it was."""
        now = time.monotonic()
        stale = status.position_at is not None and now - status.position_at > self.config.vehicle_lost_s
        if not status.connected or stale:
            self._fresh_since = None
            if self._vehicle_lost_since is None:
                self._vehicle_lost_since = now
                age = "no position" if status.position_at is None else f"no position for {now - status.position_at:.1f} s"
                why = "disconnected" if not status.connected else age
                logger.error("agent: vehicle lost (%s): the mission stops", why)
                self._event("vehicle_lost", f"vehicle lost ({why}): the mission stops; nothing is reported")
            return
        if self._vehicle_lost_since is None:
            return
        # Positions come at several hertz, the mode only with the 1 Hz heartbeat: judge the
        # vehicle on its return only once a heartbeat has surely come too.
        self._fresh_since = self._fresh_since or now
        if now - self._fresh_since < VEHICLE_BACK_S:
            return
        lost_for = now - self._vehicle_lost_since
        self._vehicle_lost_since = None
        self._authority_changed.set()
        commanded = self._commanded_mode
        mode = status.flight_mode
        where = None if status.position is None else self.grid.nearest_cell(status.position)
        expected = None if self._last_setpoint is None else self.grid.nearest_cell(self._last_setpoint)
        if self._taken_over is not None or commanded is None:
            self._event("vehicle_back", f"vehicle back after {lost_for:.1f} s", mode=mode)
            return
        fine = mode in _MODE_FAMILY[commanded] and (commanded != "offboard" or (where is not None and where == expected))
        if fine:
            logger.warning("agent: vehicle back after %.1f s, in %s as commanded: going on", lost_for, mode)
            self._event("vehicle_back", f"vehicle back after {lost_for:.1f} s in {mode}: going on", mode=mode)
        else:
            shown = where.to_dict() if where is not None else None
            self._event("vehicle_back", f"vehicle back after {lost_for:.1f} s in {mode} at {shown}", mode=mode)
            self._yield_to(
                f"the vehicle came back in {mode} at cell {shown}, not in {commanded} at "
                f"{None if expected is None else expected.to_dict()}", mode,
            )

    async def _on_command(self, frame: dict[str, Any]) -> None:
        """An operator's command frame: done or refused, and answered with a `command` event."""
        name = frame.get("command")
        by = str(frame.get("by") or "operator")[:80]

        def answer(accepted: bool, message: str) -> None:
            log = logger.warning if accepted else logger.info
            log("agent: command %s from %s: %s", name, by, message)
            self._event("command", message, command=name, by=by, id=frame.get("id"), accepted=accepted)

        if name not in OPERATOR_COMMANDS:
            answer(False, f"unknown command {name!r}: expected one of {', '.join(OPERATOR_COMMANDS)}")
            return
        status = self.vehicle.status()
        if self._vehicle_lost_since is not None:
            answer(False, f"{name} refused: the vehicle is lost")
            return
        if name == "release":
            if self._taken_over is None:
                answer(False, "release refused: the agent has not yielded the vehicle")
            elif not (status.armed and status.in_air) or status.position is None:
                answer(False, "release refused: the vehicle is not flying")
            elif not self.grid.fence.contains(status.position):
                answer(False, "release refused: the vehicle is outside the geofence")
            else:
                self._taken_over = None
                self._authority_changed.set()
                answer(True, f"released to the agent by {by}: re-entering offboard where the vehicle is")
            return
        if self._taken_over is not None:
            answer(False, f"{name} refused: {self._taken_over}; release the vehicle to the agent first")
            return
        if not self._airborne:
            answer(False, f"{name} refused: the vehicle is not flying the mission yet")
            return
        if name == "hold":
            if self._operator_hold is not None:
                answer(False, f"hold refused: already holding (asked by {self._operator_hold})")
                return
            self._operator_hold = by
            self.watchdog.activate(False)
            try:
                if self._commanded_mode == "offboard":
                    await self._command_mode("hold", self.vehicle.stop_offboard)
                elif self._commanded_mode != "hold":
                    await self._command_mode("hold", self.vehicle.hold)
            except VehicleError as error:
                answer(False, f"hold: the vehicle refused: {error}; the mission stays paused")
                return
            answer(True, f"holding: the mission pauses (asked by {by})")
        elif name == "resume":
            if self._operator_hold is None:
                answer(False, "resume refused: the mission is not paused")
                return
            self._operator_hold = None
            self._authority_changed.set()
            answer(True, f"resuming the mission (asked by {by})")
        else:
            answer(True, f"{'returning to launch' if name == 'return' else 'landing now'} (asked by {by})")
            raise Failsafe(f"operator_{name}", name, f"{by} asked to {name}")

    def _emergency_hold(self) -> None:
        self.vehicle.emergency_hold()

    # -- reporting -------------------------------------------------------------------------------------

    def _target(self, cell: Cell) -> Target:
        """The target's position: the vehicle's own at the find (its global position, else the local
        one converted from the estimator's origin)."""
        status = self.vehicle.status()
        position, global_position = self._found_fix or (status.position, status.global_position)
        if position is None:
            position = self.grid.setpoint(cell)
        ground = NedPoint(position.north_m, position.east_m, 0.0)
        if global_position is not None and math.isfinite(global_position.latitude_deg):
            return Target(cell, ground, global_position.latitude_deg, global_position.longitude_deg, "vehicle")
        origin = status.origin
        if origin is not None and math.isfinite(origin.latitude_deg):
            lat, lon = self.grid.to_geodetic(ground, origin.latitude_deg, origin.longitude_deg)
            return Target(cell, ground, lat, lon, "origin")
        return Target(cell, ground, None, None, None)

    def _event(self, event: str, message: str, **extra: Any) -> None:
        frame = {"event": event, "message": message, **extra}
        with contextlib.suppress(asyncio.QueueFull):
            self._events.put_nowait(frame)

    def telemetry_frame(self) -> dict[str, Any]:
        status = self.vehicle.status()
        now = time.monotonic()
        frame: dict[str, Any] = {
            "flight_mode": status.flight_mode,
            "armed": status.armed,
            "in_air": status.in_air,
            "battery_percent": status.battery_percent,
            "connected": status.connected,
            "position_age_s": None if status.position_at is None else round(now - status.position_at, 2),
            "authority": self._authority(),
            "cell": None if self.cell is None else self.cell.to_dict(),
        }
        if status.position is not None:
            frame["position"] = status.position.to_dict()
            if status.global_position is not None:
                frame["position"]["latitude_deg"] = status.global_position.latitude_deg
                frame["position"]["longitude_deg"] = status.global_position.longitude_deg
        return frame

    def _authority(self) -> str:
        """Who has the vehicle, for the page: agent, paused (the operator's hold), pilot, lost."""
        if self._vehicle_lost_since is not None:
            return "lost"
        if self._taken_over is not None:
            return "pilot"
        if self._operator_hold is not None:
            return "paused"
        return "agent"

    async def _telemetry_loop(self) -> None:
        loop = asyncio.get_running_loop()
        next_at = loop.time()
        while True:
            try:
                async with asyncio.timeout(max(0.0, next_at - loop.time())):
                    event = await self._events.get()
                await self.link.send_telemetry({**self.telemetry_frame(), **event})
            except TimeoutError:
                await self.link.send_telemetry(self.telemetry_frame())
                next_at = loop.time() + self.config.telemetry_interval_s

    async def _flush_events(self) -> None:
        while not self._events.empty():
            await self.link.send_telemetry({**self.telemetry_frame(), **self._events.get_nowait()})
