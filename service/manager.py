"""The mission manager: the one object the routes and websockets talk to.

It wires the parts, each with one job, and answers for them:
- `registry` (service.registry): the missions in memory, by id, token and state;
- `lifecycle` (service.lifecycle): create, prepare, rebuild, fail, abort; start-up, shutdown;
- `replayer` (service.replay): the log read back, a planner rebuilt from its steps;
- `decisions` (service.decisions): a step's observation in, its decision out, logged;
- `event_log` (service.event_log): telemetry, the agent's events, the operator's commands;
- `planning` (service.planning): the planning threads, the algorithms, the fallback;
- `events` (service.events): the watchers' and the drone link's frames.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import anyio
import anyio.to_thread

from planner.config import ModelConfig, PlannerConfig
from service.decisions import Decisions
from service.event_log import EventLog
from service.events import EventHub
from service.lifecycle import Lifecycle
from service.metrics import Gauge, ServiceMetrics
from service.mission import Mission
from service.planning import Planning
from service.policies import PolicyLibrary
from service.registry import MissionRegistry
from service.replay import Replayer
from service.schemas import MissionCreate
from service.solves import SolveService
from service.store import MissionStore, StoredEvent, StoredStep
from service.team import TeamDrones, slot_of

if TYPE_CHECKING:
    from service.config import Settings

class MissionManager:
    """Owns the missions; every route and websocket goes through it."""

    def __init__(self, store: MissionStore, settings: Settings, metrics: ServiceMetrics,
                 on_ready: Callable[[], None] | None = None) -> None:
        self.store = store
        self.settings = settings
        self.metrics = metrics
        self.policies = PolicyLibrary(settings.policy_dir)
        self.events = EventHub(settings.event_queue_size)
        self.solves = SolveService(settings.vector_folder, settings.vector_max_bytes,
                                   settings.solve_workers)
        self.registry = MissionRegistry()
        self.planning = Planning(settings.planning_threads, self.policies,
                                 settings.max_decision_s)
        writing = anyio.CapacityLimiter(4)  # log writes queue on the store's lock anyway
        # One export or report renders at a time (a PDF takes seconds): a burst of them
        # queues as coroutines instead of taking the threads the other routes share.
        self.rendering = anyio.CapacityLimiter(1)
        self.replayer = Replayer(self.planning, metrics)
        self.lifecycle = Lifecycle(store, settings, self.registry, self.planning, self.replayer,
                                   self.events, self.solves, writing, on_ready)
        self.decisions = Decisions(store, settings, metrics, self.planning, self.replayer,
                                   self.lifecycle, self.events, writing)
        self.event_log = EventLog(store, self.events, writing, self.lifecycle.in_background)
        self.team = TeamDrones(store, self.events, self.planning, writing,
                               self.lifecycle.in_background)
        missions = self.registry
        metrics.bind_gauges([
            Gauge("uav_search_missions", "Missions by state.",
                  lambda: {(s,): float(c) for s, c in missions.count_by_state().items()},
                  ("state",)),
            Gauge("uav_search_links_open", "Drone links connected.",
                  lambda: {(): float(sum(len(m.open_links()) for m in missions))}),
            Gauge("uav_search_watchers", "Event websockets open.",
                  lambda: {(): float(sum(len(m.subscribers) for m in missions))}),
            Gauge("uav_search_missions_rebuilding", "Active missions still replaying their log.",
                  lambda: {(): float(sum(not m.rebuilt.is_set() for m in missions))}),
            Gauge("uav_search_decisions_in_progress", "Observations being planned on or queued.",
                  lambda: {(): float(self.planning.decisions_in_progress)}),
            Gauge("uav_search_ready", "1 once the planner is warm.",
                  lambda: {(): 1.0 if self.lifecycle.ready else 0.0}),
        ])

    # ------------------------------------------------------------------ state

    @property
    def ready(self) -> bool:
        return self.lifecycle.ready

    @property
    def startup_error(self) -> str | None:
        return self.lifecycle.startup_error

    @property
    def available_algorithms(self) -> set[str]:
        return self.planning.available_algorithms

    @property
    def decisions_in_progress(self) -> int:
        return self.planning.decisions_in_progress

    @property
    def missions(self) -> Mapping[str, Mission]:
        """The missions by id, read-only."""
        return MappingProxyType({m.id: m for m in self.registry})

    def require_ready(self) -> None:
        """503 `shutting_down` or `not_ready` unless the service takes missions and steps."""
        self.lifecycle.require_ready()

    # ------------------------------------------------------------------ lookup

    def get(self, mission_id: str) -> Mission:
        """The mission, or 404 `not_found`."""
        return self.registry.get(mission_id)

    def find(self, mission_id: str) -> Mission | None:
        return self.registry.find(mission_id)

    def listing(self, state: str | None = None) -> list[Mission]:
        """The missions, oldest first; with `state`, only those in it."""
        return self.registry.listing(state)

    def mission_ids(self, where: Callable[[Mission], bool] | None = None) -> list[str]:
        return self.registry.ids(where)

    def token_matches(self, mission: Mission, token: str) -> bool:
        return self.registry.token_matches(mission, token)

    def token_drone(self, mission: Mission, token: str) -> int | None:
        """The drone of `mission` whose token this is, or None."""
        return self.registry.token_drone(mission, token)

    def any_token_matches(self, token: str) -> bool:
        """Whether `token` is the drone token of some mission."""
        return self.registry.any_token_matches(token)

    async def logged(self, mission: Mission) -> tuple[list[StoredStep], list[StoredEvent]]:
        """The mission's steps and events as the log has them."""
        steps = await anyio.to_thread.run_sync(self.store.steps, mission.id)
        events = await anyio.to_thread.run_sync(self.store.events, mission.id)
        return steps, events

    async def step_belief(self, mission: Mission, seq: int, drone: int | None = None
                          ) -> list[list[float]] | None:
        """The belief decision `seq` (of `drone`, in a team mission) was planned from, as the
        log has it (None: not logged)."""
        return await anyio.to_thread.run_sync(self.store.step_belief, mission.id, seq, drone)

    # ------------------------------------------------------------------ life

    def load(self) -> None:
        """Read every mission from the log (fast; planners are rebuilt by `start`)."""
        self.lifecycle.load()

    async def start(self) -> None:
        """Warm the planner up and say ready; then rebuild the active missions of the log."""
        await self.lifecycle.start()

    def mission_config(self, body: MissionCreate
                       ) -> tuple[dict[str, Any], ModelConfig, PlannerConfig]:
        """The config a mission of this body would have, or 422; nothing is created."""
        return self.lifecycle.mission_config(body)

    async def create(self, body: MissionCreate) -> tuple[Mission, list[str]]:
        """A new mission and its drones' tokens (one, or one per drone of a team)."""
        return await self.lifecycle.create(body)

    async def abort(self, mission: Mission, reason: str = "aborted by the operator") -> Mission:
        return await self.lifecycle.abort(mission, reason)

    def shutdown_from_signal(self) -> None:
        self.lifecycle.shutdown_from_signal()

    def begin_shutdown(self) -> None:
        self.lifecycle.begin_shutdown()

    async def close(self) -> None:
        await self.lifecycle.close()

    @property
    def background(self) -> frozenset[Any]:
        """The background tasks under way (solves waited for, events being logged)."""
        return frozenset(self.lifecycle.background)

    # ------------------------------------------------------------------ flight

    async def wait_prepared(self, mission: Mission, timeout_s: float | None) -> None:
        await self.decisions.wait_prepared(mission, timeout_s)

    async def step(self, mission: Mission, seq: int, data: Mapping[str, Any],
                   hold_while_preparing: bool = False, drone: int | None = None) -> StoredStep:
        """Handle the observation for decision `seq` (of `drone`, in a team mission); return
        decision `seq` (logged)."""
        return await self.decisions.step(mission, seq, data, hold_while_preparing, drone)

    def telemetry(self, mission: Mission, frame: dict[str, Any], drone: int | None = None) -> None:
        """A telemetry frame from the mission's drone (`drone`: that team drone's link)."""
        if drone is None or mission.team is None:
            self.event_log.telemetry(mission, frame)
            return
        tagged = {**frame, "drone": drone}
        self.event_log.telemetry(mission, tagged)
        mission.team.slots[drone].telemetry = mission.telemetry
        self.team.observe(mission, drone, frame)

    async def stop_drone(self, mission: Mission, drone: int) -> Mission:
        """Stop one drone: the whole mission's abort for a single drone, else that drone's
        next decision is done while the others fly on."""
        if mission.team is None:
            self.decisions.flight(mission, drone)  # 404 no_drone past drone 0
            return await self.abort(mission)
        await self.team.stop(mission, drone)
        return mission

    async def command(self, mission: Mission, command: str, by: str,
                      drone: int | None = None) -> StoredEvent:
        """An operator's command for the mission's drone (`drone`: that one of a team; the
        routes without a drone index are drone 0's)."""
        self.decisions.flight(mission, drone)  # no_drone
        slot = slot_of(mission, drone or 0) if mission.team is not None else None
        return await self.event_log.command(mission, command, by, slot)
