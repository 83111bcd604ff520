"""`uav-search demo`: a whole search, end to end, on this machine.

Starts the service (`uav-search serve`, a child process, on a free loopback
port, with a throw-away SQLite log), creates a `field` mission through its HTTP
API, and flies it with an agent over the real websocket: a `SimulatedVehicle`
whose moves go astray with the model's `p_move` and a simulated detector with
the model's accuracy (or, with `mavlink=True`, `MavsdkVehicle` through the real
MAVSDK core against the PX4-like fake on a loopback UDP port, whose setpoints go
astray with the same noise). The operator
page at the printed address shows the flight live.

A flight is repeatable with `target` and `seed`: the planner runs on a
simulation budget (not a time budget), and the vehicle's and detector's noise
are seeded from `seed`.

With `drones` (1 to 4) the mission is a team search (`team: {"drones": k}`, its
default planner, drone i starting over the start column at level top - i), and k
agents fly it at once, each with its own vehicle (in process, or with `mavlink` its
own PX4-like fake on its own UDP port), detector, token and drone link; the vehicles
share an `Airspace`, their collision avoidance (a move that noise would carry into a
cell another vehicle is in or flying to is held, as in the team model). Each drone's
noise is seeded (drone i from `seed + 101 i`), but the order in which the drones'
steps reach the service is the event loop's and the machine's: a team flight is not
repeatable step for step.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import random
import secrets
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drone_agent.agent import Agent, AgentConfig, AgentResult, StepRecord
from drone_agent.detectors import SimulatedDetector
from drone_agent.grid import GridMapping, NedPoint
from drone_agent.link import LinkClient
from drone_agent.runner import MissionSpec
from drone_agent.team import MAX_DRONES
from simulation.airspace import Airspace
from simulation.vehicle import MoveNoise, SimulatedVehicle

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoOptions:
    n: int = 7
    p_move: float = 0.88
    obs_accuracy: float = 0.88
    target: tuple[int, int] | None = None
    seed: int = 1
    simulations: int = 3000
    max_steps: int = 300
    speed_m_s: float | None = None  # None: PX4's speeds (minutes a flight), or fast ones with `fast`
    fast: bool = False
    mavlink: bool = False
    port: int | None = None
    keep_serving: bool = False
    ready_timeout_s: float = 600.0  # a cold numba cache compiles the planner first
    drones: int | None = None  # None: a single-drone mission; k: a team mission of k drones

    def __post_init__(self) -> None:
        if self.drones is not None and (isinstance(self.drones, bool) or not isinstance(self.drones, int)
                                        or not 1 <= self.drones <= MAX_DRONES):
            raise ValueError(f"drones: {self.drones!r}: expected 1..{MAX_DRONES} drones")


# How far apart the drones' seeds are: drone i's vehicle and detector from seed + 101 i.
DRONE_SEED_STRIDE = 101


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class ServiceProcess:
    """`uav-search serve` as a child process on loopback, stopped on exit."""

    def __init__(self, port: int, token: str, db: Path) -> None:
        self.port = port
        self.token = token
        self.url = f"http://127.0.0.1:{port}"
        env = {**os.environ, "UAV_SEARCH_TOKEN": token}
        command = [sys.executable, "-m", "uav_search", "serve", "--host", "127.0.0.1", "--port", str(port),
                   "--db", str(db), "--log-level", "warning"]
        self.process = subprocess.Popen(command, env=env, stdin=subprocess.DEVNULL)

    def request(self, method: str, path: str, body: Any = None, timeout_s: float = 10.0) -> tuple[int, Any]:
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(
            self.url + path, data=data, method=method,
            headers={"Authorization": f"Bearer {self.token}", "Content-Type": "application/json"},
        )
        try:
            with urllib.request.urlopen(request, timeout=timeout_s) as response:
                return response.status, json.loads(response.read() or b"null")
        except urllib.error.HTTPError as error:
            payload = error.read()
            try:
                return error.code, json.loads(payload)
            except json.JSONDecodeError:
                return error.code, payload.decode(errors="replace")

    def wait_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"the service exited with code {self.process.returncode} while starting")
            with contextlib.suppress(urllib.error.URLError, ConnectionError, TimeoutError, OSError):
                status, _ = self.request("GET", "/readyz", timeout_s=2.0)
                if status == 200:
                    return
            time.sleep(0.2)  # plain blocking code: no event loop runs here yet
        raise RuntimeError(f"the service was not ready within {timeout_s:.0f} s")

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)


def mission_body(options: DemoOptions) -> dict[str, Any]:
    n = options.n
    body: dict[str, Any] = {
        "model": {"variant": "field", "n": n, "p_move": options.p_move, "obs_accuracy": options.obs_accuracy,
                  "max_steps": options.max_steps},
        "planner": {"algorithm": "pomcp", "time_ms": None, "simulations": options.simulations,
                    "seed": options.seed},
        "start": {"x": n // 2, "y": n // 2, "z": n},
        "field": {"origin_ned_m": [0, 0], "heading_deg": 0, "cell_m": 10, "altitudes_m": None,
                  "camera_hfov_deg": 70, "min_alt_m": 5},
    }
    if options.drones is not None:
        # A team flies a team planner: the service's default for a team mission (team-search).
        del body["planner"]["algorithm"]
        body["team"] = {"drones": options.drones}
    return body


def describe(record: StepRecord) -> str:
    observation = record.observation
    if observation.get("found"):
        seen = "FOUND the target"
    elif observation.get("detection") is True:
        seen = "looked: seen"
    elif observation.get("detection") is False:
        seen = "looked: not seen"
    else:
        seen = "-"
    cell = record.cell
    action = record.action or "(end)"
    return f"step {record.seq:3d}  at x={cell.x} y={cell.y} z={cell.z}  {seen:<18} -> {action}"


@contextlib.contextmanager
def _px4_like_vehicle(options: DemoOptions, grid: GridMapping, seed: int | None = None,
                      airspace: Airspace | None = None, drone: int = 0) -> Iterator[str | None]:
    if not options.mavlink:
        yield None
        return
    try:
        from simulation.px4_like import FakePx4
    except ModuleNotFoundError as error:
        raise RuntimeError(f"--mavlink needs pymavlink and mavsdk: pip install pymavlink 'mavsdk==4.1.0' ({error})") from None
    seed = options.seed if seed is None else seed
    fakes: list[Any] = []  # the fake, once started: the airspace reads its position

    def position() -> NedPoint | None:
        return NedPoint(*fakes[0].position_now()) if fakes else None

    avoidance = None if airspace is None else airspace.member(drone, position)
    noise = MoveNoise(grid, options.p_move, random.Random(seed), avoidance)

    def disturb(position: tuple[float, float, float], setpoint: tuple[float, float, float]) -> tuple[float, float, float]:
        flown = noise.apply(NedPoint(*position), NedPoint(*setpoint))
        return flown.north_m, flown.east_m, flown.down_m

    port = free_port(socket.SOCK_DGRAM)
    # A companion-only vehicle holds on offboard loss (docs/px4-setup.md); a steady breeze
    # and GPS noise as outdoors; the battery drains as in flight (1% a minute).
    with FakePx4(port, speed_m_s=options.speed_m_s, speed_scale=20.0 if options.fast else 1.0, rtl_alt_m=30.0,
                 offboard_loss_mode="hold", setpoint_filter=disturb, wind_m=(0.8, -0.5),
                 position_noise_m=0.2, seed=seed, battery_drain_per_s=1.0 / 60.0) as fake:
        fakes.append(fake)
        yield f"udpin://127.0.0.1:{port}"


@contextlib.contextmanager
def _demo_service(options: DemoOptions, out: Callable[[str], None]
                  ) -> Iterator[tuple[ServiceProcess, dict[str, Any], contextlib.ExitStack]]:
    """The service started, the demo's mission created: (the service, the create answer, the
    stack the vehicles' fakes go on). On leaving, after `keep_serving`'s wait, the fakes and
    then the service are stopped."""
    with contextlib.ExitStack() as stack:
        workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="uav-search-demo-")))
        port = options.port or free_port()
        token = secrets.token_urlsafe(24)
        service = ServiceProcess(port, token, workdir / "demo.sqlite3")
        stack.callback(service.stop)
        out(f"starting the service on {service.url} (the first run compiles the planner: a minute or two) ...")
        service.wait_ready(options.ready_timeout_s)
        status, created = service.request("POST", "/api/v1/missions", mission_body(options))
        if status != 201:
            raise RuntimeError(f"creating the mission failed: HTTP {status}: {created}")
        out(f"operator page: {service.url}/?token={token}#mission={created['id']}")
        yield service, created, stack
        if options.keep_serving:
            out(f"the service keeps running at {service.url}/?token={token}#mission={created['id']}; "
                "Ctrl-C stops it")
            with contextlib.suppress(KeyboardInterrupt):
                service.process.wait()


def _target(options: DemoOptions) -> tuple[int, int]:
    rng = random.Random(options.seed)
    return options.target or (rng.randrange(options.n), rng.randrange(options.n))


def run_demo(options: DemoOptions, out: Callable[[str], None]) -> AgentResult:
    """Fly one demo search; `out` gets the lines to show the user."""
    if options.drones is not None:
        raise ValueError("demo: a team demo (drones) is flown by run_team_demo")
    with _demo_service(options, out) as (service, created, stack):
        mission_id, mission_token = created["id"], created["token"]
        spec = MissionSpec.from_config(mission_body(options))
        target = _target(options)
        out(f"mission {mission_id}: {options.n}x{options.n} field of 10 m cells, start {spec.start.to_dict()}, "
            f"hidden target at x={target[0]} y={target[1]} (seed {options.seed})")
        vehicle_address = stack.enter_context(_px4_like_vehicle(options, spec.grid))
        started = time.monotonic()
        result = asyncio.run(_fly(options, spec, service.url, mission_id, mission_token, target,
                                  vehicle_address, out))
        elapsed = time.monotonic() - started
        moves = sum(1 for s in result.steps if s.action not in (None, "look"))
        looks = sum(1 for s in result.steps if s.action == "look")
        if result.outcome == "found" and result.target is not None:
            t = result.target
            out(f"found the target under cell x={t.cell.x} y={t.cell.y} after {len(result.steps) - 1} steps "
                f"({moves} moves, {looks} looks) in {elapsed:.0f} s: latitude {t.latitude_deg:.6f}, "
                f"longitude {t.longitude_deg:.6f}, NED north {t.ned.north_m:.1f} m east {t.ned.east_m:.1f} m; "
                f"the drone holds over it")
        else:
            out(f"the flight ended without finding the target: {result.outcome} ({result.reason}); "
                f"end action {result.end_action}")
        return result


def run_team_demo(options: DemoOptions, out: Callable[[str], None]) -> list[AgentResult]:
    """Fly one demo team search, `options.drones` agents at once; each drone's result."""
    if options.drones is None:
        raise ValueError("demo: run_team_demo flies a team: give drones")
    k = options.drones
    with _demo_service(options, out) as (service, created, stack):
        mission_id, tokens = created["id"], created.get("tokens")
        if not isinstance(tokens, list) or len(tokens) != k:
            raise RuntimeError(f"the service created no team of {k} (its answer has no {k} drone tokens: "
                               f"{sorted(created)}): does it fly team missions?")
        specs = [MissionSpec.from_config(mission_body(options), drone=i) for i in range(k)]
        target = _target(options)
        starts = ", ".join(f"drone {i} at {spec.start.to_dict()}" for i, spec in enumerate(specs))
        out(f"mission {mission_id}: {options.n}x{options.n} field of 10 m cells, {k} drones ({starts}), "
            f"hidden target at x={target[0]} y={target[1]} (seed {options.seed})")
        # The vehicles' collision avoidance: a move that noise would carry into another's cell is held.
        airspace = Airspace(specs[0].grid)
        addresses = [stack.enter_context(_px4_like_vehicle(options, spec.grid, options.seed + DRONE_SEED_STRIDE * i,
                                                           airspace, i))
                     for i, spec in enumerate(specs)]
        started = time.monotonic()
        results = asyncio.run(_fly_team(options, specs, service.url, mission_id, tokens, target, addresses,
                                        airspace, out))
        elapsed = time.monotonic() - started
        finder = next((i for i, r in enumerate(results) if r.outcome == "found" and r.target is not None), None)
        flown = "; ".join(
            f"drone {i}: {len(r.steps)} steps ({sum(1 for s in r.steps if s.action not in (None, 'look'))} moves, "
            f"{sum(1 for s in r.steps if s.action == 'look')} looks, {len(r.refusals)} refused), {r.outcome}, "
            f"end action {r.end_action}" for i, r in enumerate(results))
        if finder is not None:
            t = results[finder].target
            assert t is not None
            out(f"found the target under cell x={t.cell.x} y={t.cell.y} by drone {finder} in {elapsed:.0f} s: "
                f"latitude {t.latitude_deg:.6f}, longitude {t.longitude_deg:.6f}, NED north {t.ned.north_m:.1f} m "
                f"east {t.ned.east_m:.1f} m; drone {finder} holds over it")
        else:
            out("the team's flight ended without finding the target")
        out(flown)
        out(f"moves held by the vehicles' collision avoidance: {airspace.held}")
        return results


def _demo_config(options: DemoOptions) -> AgentConfig:
    # A move the vehicles' avoidance holds leaves the drone where it was, which the agent
    # takes as a move not yet settled until `settle_timeout_s`: at --fast speeds every
    # motion takes a second at most, so the wait is cut short.
    return AgentConfig(settle_still_s=0.3, answer_timeout_s=15.0, link_lost_s=30.0,
                       telemetry_interval_s=0.5, poll_s=0.05,
                       settle_timeout_s=10.0 if options.fast and options.drones else 60.0)


def _demo_vehicle(options: DemoOptions, spec: MissionSpec, seed: int, vehicle_address: str | None,
                  out: Callable[[str], None], who: str = "") -> Any:
    if vehicle_address is None:
        speed = options.speed_m_s or (200.0 if options.fast else 5.0)  # PX4's cruise, MPC_XY_CRUISE
        return SimulatedVehicle(spec.grid, spec.p_move, seed=seed, speed_m_s=speed, tick_s=0.05,
                                takeoff_speed_m_s=speed if options.fast else 1.5,
                                battery_drain_per_s=1.0 / 60.0)
    from drone_agent.mavsdk_vehicle import MavsdkVehicle

    out(f"{who}flying through MAVSDK against the PX4-like fake at {vehicle_address}")
    return MavsdkVehicle(vehicle_address, yaw_deg=spec.grid.field.heading_deg)


async def _fly(options: DemoOptions, spec: MissionSpec, service_url: str, mission_id: str, token: str,
               target: tuple[int, int], vehicle_address: str | None, out: Callable[[str], None]) -> AgentResult:
    seed = options.seed
    vehicle = _demo_vehicle(options, spec, seed, vehicle_address, out)
    agent = Agent(
        vehicle=vehicle,
        detector=SimulatedDetector(target, spec.obs_accuracy, seed=seed + 1),
        link=LinkClient(service_url, mission_id, token),
        grid=spec.grid,
        start=spec.start,
        config=_demo_config(options),
        on_step=lambda record: out(describe(record)),
    )
    async with vehicle:
        return await agent.run()


async def _fly_team(options: DemoOptions, specs: list[MissionSpec], service_url: str, mission_id: str,
                    tokens: list[str], target: tuple[int, int], vehicle_addresses: list[str | None],
                    airspace: Airspace, out: Callable[[str], None]) -> list[AgentResult]:
    """Every drone's agent at once, each on its own vehicle, detector, token and link."""

    async def fly(drone: int) -> AgentResult:
        spec = specs[drone]
        seed = options.seed + DRONE_SEED_STRIDE * drone
        vehicle = _demo_vehicle(options, spec, seed, vehicle_addresses[drone], out, f"drone {drone}: ")
        if isinstance(vehicle, SimulatedVehicle):
            vehicle.noise.avoidance = airspace.member(drone, lambda: vehicle.position)
        agent = Agent(
            vehicle=vehicle,
            detector=SimulatedDetector(target, spec.obs_accuracy, seed=seed + 1),
            link=LinkClient(service_url, mission_id, tokens[drone], drone=drone),
            grid=spec.grid,
            start=spec.start,
            config=_demo_config(options),
            on_step=lambda record: out(f"drone {drone} {describe(record)}"),
        )
        async with vehicle:
            return await agent.run()

    async with asyncio.TaskGroup() as group:
        flights = [group.create_task(fly(i), name=f"drone {i}") for i in range(len(specs))]
    return [flight.result() for flight in flights]
