"""A fake of the service's drone link, on 127.0.0.1, with the websockets library.

It keeps the contract's rules (a decision per seq, a repeated seq gets the same
answer, a seq ahead is an error) and lets a test break things on purpose: drop
the connection before or after answering a seq, stop answering (a hung
planner), refuse the handshake, or push an abort.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import urllib.parse
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from drone_agent.agent import Agent, AgentConfig
from drone_agent.detectors import Detector, SimulatedDetector
from drone_agent.grid import Cell, FieldConfig, GridMapping
from drone_agent.link import LinkClient
from simulation.vehicle import SimulatedVehicle

# decide(seq, observation) -> action name, or None to end the mission as `state`.
Decide = Callable[[int, dict[str, Any]], str | None]


def scripted(actions: list[str], end_state: str = "exhausted") -> Decide:
    """Answer with `actions` in order; end (found when reported, else `end_state`) after them."""

    def decide(seq: int, observation: dict[str, Any]) -> str | None:
        return actions[seq] if seq < len(actions) else None

    decide.end_state = end_state  # type: ignore[attr-defined]
    return decide


def homing(target: tuple[int, int]) -> Decide:
    """An oracle that knows the target: fly over it, then down (moves may be noisy)."""

    def decide(seq: int, observation: dict[str, Any]) -> str | None:
        if observation.get("found"):
            return None
        x, y, z = observation["x"], observation["y"], observation["z"]
        if x < target[0]:
            return "east"
        if x > target[0]:
            return "west"
        if y < target[1]:
            return "north"
        if y > target[1]:
            return "south"
        return "down" if z > 1 else "look"

    return decide


@dataclass
class FakeLink:
    decide: Decide
    token: str = "mission-token"
    mission_id: str = "m1"
    drop_before_answer: set[int] = field(default_factory=set)  # close on receiving seq, once
    drop_after_answer: set[int] = field(default_factory=set)  # answer seq, then close, once
    silent_from_seq: int | None = None  # receive, never answer from this seq on (hung planner)
    refuse_status: int | None = None  # refuse every handshake with this HTTP status
    drone: int | None = None  # serve drone `drone`'s link of a team mission, not the single-drone one
    # extra(seq, observation) -> fields added to the action frame of seq (a team's `drone`, `reserved`)
    extra: Callable[[int, dict[str, Any]], dict[str, Any]] | None = None
    observations: list[tuple[int, dict[str, Any]]] = field(default_factory=list)  # every frame received
    decisions: dict[int, dict[str, Any]] = field(default_factory=dict)
    telemetry: list[dict[str, Any]] = field(default_factory=list)
    connections: int = 0
    state: str = "ready"
    _server: Server | None = None
    _current: ServerConnection | None = None

    @property
    def url(self) -> str:
        assert self._server is not None
        host, port = self._server.sockets[0].getsockname()[:2]
        return f"http://{host}:{port}"

    async def __aenter__(self) -> FakeLink:
        self._server = await serve(self._handle, "127.0.0.1", 0, process_request=self._check)
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        assert self._server is not None
        self._server.close()
        await self._server.wait_closed()

    def _check(self, connection: ServerConnection, request: Request) -> Response | None:
        if self.refuse_status is not None:
            return connection.respond(HTTPStatus(self.refuse_status), "refused\n")
        parts = urllib.parse.urlsplit(request.path)
        route = "link" if self.drone is None else f"drones/{self.drone}/link"
        if parts.path != f"/api/v1/missions/{self.mission_id}/{route}":
            return connection.respond(HTTPStatus.NOT_FOUND, "unknown mission\n")
        token = urllib.parse.parse_qs(parts.query).get("token", [None])[0]
        header = request.headers.get("Authorization", "")
        if token != self.token and header != f"Bearer {self.token}":
            return Response(401, "Unauthorized", Headers(), b"bad token\n")
        return None

    def _answer(self, seq: int, observation: dict[str, Any]) -> dict[str, Any]:
        if seq in self.decisions:
            return self.decisions[seq]
        action = self.decide(seq, observation)
        if action is None:
            self.state = "found" if observation.get("found") else getattr(self.decide, "end_state", "exhausted")
            frame = {"type": "action", "seq": seq, "action": None, "action_index": None, "state": self.state}
        else:
            self.state = "flying"
            frame = {"type": "action", "seq": seq, "action": action, "state": "flying", "stats": {}}
            if self.extra is not None:
                frame.update(self.extra(seq, observation))
        self.decisions[seq] = frame
        return frame

    async def _handle(self, ws: ServerConnection) -> None:
        with contextlib.suppress(ConnectionClosed):
            await self._serve(ws)

    async def _serve(self, ws: ServerConnection) -> None:
        self.connections += 1
        self._current = ws
        last = self.decisions.get(len(self.decisions) - 1)
        await ws.send(json.dumps({"type": "hello", "next_seq": len(self.decisions), "state": self.state,
                                  "last_decision": last}))
        async for message in ws:
            frame = json.loads(message)
            if frame["type"] == "telemetry":
                self.telemetry.append(frame)
                continue
            seq, observation = frame["seq"], frame["observation"]
            self.observations.append((seq, observation))
            if seq in self.drop_before_answer:
                self.drop_before_answer.discard(seq)
                await ws.close(1011, "test: dropped before answering")
                return
            if self.silent_from_seq is not None and seq >= self.silent_from_seq:
                continue
            if seq > len(self.decisions):
                await ws.send(json.dumps({"type": "error", "status": 409, "seq": seq,
                                          "expected": len(self.decisions)}))
                continue
            answer = self._answer(seq, observation)
            await ws.send(json.dumps(answer))
            if answer["action"] is None:
                await ws.send(json.dumps({"type": "done", "state": self.state}))
            if seq in self.drop_after_answer:
                self.drop_after_answer.discard(seq)
                await ws.close(1011, "test: dropped after answering")
                return

    async def abort(self) -> None:
        self.state = "aborted"
        assert self._current is not None
        await self._current.send(json.dumps({"type": "done", "state": "aborted"}))

    async def ready(self) -> None:
        """The mission's offline solve is done: the service says so on the link."""
        self.state = "ready"
        assert self._current is not None
        await self._current.send(json.dumps({"type": "status", "state": "ready"}))

    async def command(self, command: str, by: str = "alice", frame_id: int = 1) -> None:
        """An operator's command, as the service forwards it to the agent."""
        assert self._current is not None
        await self._current.send(json.dumps({"type": "command", "command": command, "by": by, "id": frame_id}))

    def answers(self, command: str) -> list[dict[str, Any]]:
        """The agent's `command` events answering `command`."""
        return [t for t in self.telemetry if t.get("event") == "command" and t.get("command") == command]

    def reported(self) -> list[dict[str, Any]]:
        """The observation of each seq, in seq order: resends (same seq, same frame) counted once."""
        first: dict[int, dict[str, Any]] = {}
        for seq, observation in self.observations:
            first.setdefault(seq, observation)
        return [first[seq] for seq in sorted(first)]

    def decided_seqs(self) -> list[int]:
        return sorted(self.decisions)

    def events(self, name: str) -> list[dict[str, Any]]:
        return [t for t in self.telemetry if t.get("event") == name]


def assert_steps_exact(link: FakeLink) -> None:
    """No step lost or doubled: seqs contiguous, a resent seq carries the same observation."""
    by_seq = defaultdict(list)
    for seq, observation in link.observations:
        by_seq[seq].append(observation)
    assert sorted(by_seq) == list(range(len(by_seq)))
    for seq, observations in by_seq.items():
        assert all(o == observations[0] for o in observations), f"seq {seq} resent with another observation"
    assert link.decided_seqs() == sorted(by_seq)


async def wait_for(predicate: Callable[[], bool], timeout_s: float = 10.0) -> None:
    async with asyncio.timeout(timeout_s):
        while True:
            if predicate():
                return
            await asyncio.sleep(0.01)


async def bounded(awaitable: Any, timeout_s: float = 20.0) -> Any:
    """Await with a deadline: a failsafe that never fires fails the test fast, not as a hang."""
    async with asyncio.timeout(timeout_s):
        return await awaitable


START = Cell(2, 2, 3)

# Fast but not instant: every wait of the agent is a short real wait.
FAST = dict(
    connect_timeout_s=5.0,
    health_timeout_s=5.0,
    link_connect_timeout_s=5.0,
    takeoff_timeout_s=5.0,
    settle_still_s=0.05,
    settle_timeout_s=5.0,
    answer_timeout_s=1.0,
    link_lost_s=1.0,
    offboard_confirm_s=2.0,
    watchdog_s=1.5,  # well above any pause of a loaded test machine
    poll_s=0.02,
    telemetry_interval_s=0.2,
)


def fast_config(**changes: Any) -> AgentConfig:
    return AgentConfig(**{**FAST, **changes})


def small_grid() -> GridMapping:
    return GridMapping(FieldConfig(cell_m=10.0, camera_hfov_deg=70.0, min_alt_m=5.0), n=5)


def make_vehicle(grid: GridMapping, p_move: float = 1.0, seed: int = 1, **kwargs: Any) -> SimulatedVehicle:
    options = {"speed_m_s": 2000.0, "tick_s": 0.01, **kwargs}
    return SimulatedVehicle(grid, p_move, seed=seed, **options)


def make_agent(
    grid: GridMapping,
    link_url: str,
    *,
    vehicle: SimulatedVehicle | None = None,
    detector: Detector | None = None,
    start: Cell = START,
    target: tuple[int, int] = (0, 0),
    token: str = "mission-token",
    mission_id: str = "m1",
    journal: Any = None,
    drone: int | None = None,
    **config: Any,
) -> Agent:
    link = LinkClient(link_url, mission_id, token, drone=drone, backoff_initial_s=0.05, backoff_max_s=0.2,
                      open_timeout_s=2.0, resend_interval_s=0.3)
    return Agent(
        vehicle=vehicle or make_vehicle(grid),
        detector=detector or SimulatedDetector(target, obs_accuracy=1.0, seed=1),
        link=link,
        grid=grid,
        start=start,
        config=fast_config(**config),
        journal=journal,
    )


def spy_on(vehicle: SimulatedVehicle, command: str,
           note: Callable[[Any], Any] = lambda argument: argument) -> list[Any]:
    """Wrap one of the vehicle's one-argument commands (`set_setpoint`, `start_offboard`):
    each call is noted, `note(argument)` as the vehicle is then, before the vehicle obeys.
    The list of notes, growing as the flight goes."""
    notes: list[Any] = []
    original = getattr(vehicle, command)

    async def spying(argument: Any) -> None:
        notes.append(note(argument))
        await original(argument)

    setattr(vehicle, command, spying)
    return notes


async def fly_refusing(grid: GridMapping, command: str) -> tuple[Any, SimulatedVehicle]:
    """A mission whose vehicle refuses `command` (arm, takeoff, ...), flown until the agent
    gives up: its result, and the vehicle."""
    async with FakeLink(homing((0, 0))) as link:
        vehicle = make_vehicle(grid)
        vehicle.refuse(command)
        agent = make_agent(grid, link.url, vehicle=vehicle)
        async with vehicle:
            return await bounded(agent.run()), vehicle
