"""A mission's life: created (`ready`, or `preparing` while its offline vectors solve),
rebuilt from the log after a restart, failed or aborted; and the service's own start-up
(warm-up, then the rebuilds) and shutdown."""

from __future__ import annotations

import asyncio
import logging
import secrets
import time
from collections.abc import Callable, Coroutine
from typing import TYPE_CHECKING, Any

import anyio
import anyio.to_thread

from planner.config import ModelConfig, PlannerConfig
from service.auth import new_token, token_digest
from service.errors import ApiError, from_value_error
from service.events import EventHub
from service.geo_missions import area_mission_config
from service.mission import Mission, belief_grid
from service.mission_config import mission_config
from service.planning import Planning
from service.policies import PolicyUnavailable
from service.registry import MissionRegistry
from service.replay import Replayer, end_in_log, load_missions
from service.schemas import MissionCreate
from service.solves import SolveFailed, SolveService, needs_vectors
from service.store import MissionStore, StoredMission
from service.team import team_state

if TYPE_CHECKING:
    from service.config import Settings

logger = logging.getLogger(__name__)


class Lifecycle:
    """Creates, prepares, rebuilds, fails and aborts missions; starts and stops the service."""

    def __init__(self, store: MissionStore, settings: Settings, registry: MissionRegistry,
                 planning: Planning, replayer: Replayer, events: EventHub, solves: SolveService,
                 writing: anyio.CapacityLimiter, on_ready: Callable[[], None] | None = None
                 ) -> None:
        self.store = store
        self.settings = settings
        self.registry = registry
        self.planning = planning
        self.replayer = replayer
        self.events = events
        self.solves = solves
        self.writing = writing
        self.on_ready = on_ready
        self.ready = False
        self.startup_error: str | None = None
        self.shutting_down = False
        self.loop: asyncio.AbstractEventLoop | None = None
        self.background: set[asyncio.Task[Any]] = set()

    # ------------------------------------------------------------------ start-up

    def load(self) -> None:
        """Read every mission from the log (fast; planners are rebuilt by `start`)."""
        for mission in load_missions(self.store):
            self.registry.add(mission)

    async def start(self) -> None:
        """Warm the planner up and say ready; then rebuild the active missions of the log.

        Each rebuilt mission takes steps again as soon as its own replay is done (a long
        mission replaying does not hold up the others, nor new missions)."""
        self.loop = asyncio.get_running_loop()
        try:
            if self.settings.warmup:
                await self.planning.run(self.planning.warm_up)
            else:
                self.planning.assume_available()
        except Exception as error:
            self.startup_error = f"{type(error).__name__}: {error}"
            logger.exception("service start-up failed")
            return
        self.ready = True
        active = [m for m in self.registry if not m.rebuilt.is_set()]
        logger.info("ready: %d missions loaded (%d to rebuild), algorithms %s",
                    len(self.registry), len(active), sorted(self.planning.available_algorithms))
        if self.on_ready is not None:
            self.on_ready()
        # Flying missions first: their drones are waiting.
        active.sort(key=lambda m: (m.state != "flying", m.updated_at))
        for mission in self.registry:
            if mission.state == "preparing":
                self.in_background(self._prepare(mission))
        async with anyio.create_task_group() as group:
            for mission in active:
                group.start_soon(self.rebuild_from_log, mission)

    def in_background(self, coroutine: Coroutine[Any, Any, Any]) -> None:
        task = asyncio.create_task(coroutine)
        self.background.add(task)  # a reference, so that it is not collected while it runs
        task.add_done_callback(self.background.discard)

    def require_ready(self) -> None:
        if self.shutting_down:
            raise ApiError(503, "shutting_down", "the service is shutting down",
                           headers={"Retry-After": "5"})
        if not self.ready:
            detail = self.startup_error or "warming up the planner"
            raise ApiError(503, "not_ready", f"the service is not ready: {detail}")

    # ------------------------------------------------------------------ offline vectors

    def _vectors_at_hand(self, model: ModelConfig) -> tuple[str, bool]:
        """In a thread: the solve key of this model and whether its vectors are at hand."""
        key = self.solves.key_of(model)
        return key, self.solves.available(key, model)

    async def _ensure_vectors(self, mission: Mission) -> None:
        """Solve the mission's offline vectors in the worker unless they are at hand, so that
        building its planner never solves in a planning thread. `SolveFailed` on failure."""
        if not needs_vectors(mission.model, mission.planner):
            return
        key, ready = await anyio.to_thread.run_sync(self._vectors_at_hand, mission.model)
        if not ready:
            logger.info("mission %s: solving offline vectors %s in the worker", mission.id, key)
            await self.solves.prepare(key, mission.model)

    async def _prepare(self, mission: Mission) -> None:
        """A `preparing` mission: wait for its solve, build its planner, make it `ready`;
        a failed solve fails the mission with the reason."""
        try:
            await self._ensure_vectors(mission)
            async with mission.lock:
                if mission.ended:
                    return
                await self.planning.run(self.replayer.rebuild, mission)
                now = time.time()
                await anyio.to_thread.run_sync(self.store.set_state, mission.id, "ready", now)
                mission.state, mission.updated_at = "ready", now
        except asyncio.CancelledError:
            raise
        except Exception as error:
            if mission.ended:
                return
            reason = (f"offline solve failed: {error}" if isinstance(error, SolveFailed)
                      else f"preparing failed: {type(error).__name__}: {error}")
            logger.error("mission %s: %s; marked failed", mission.id, reason)
            async with mission.lock:
                if not mission.ended:
                    await self.fail(mission, reason)
            return
        finally:
            mission.prepared.set()
        logger.info("mission %s: ready (offline vectors solved)", mission.id)
        self.events.publish(mission, {"type": "state", "state": "ready"})
        self.events.tell_link(mission, {"type": "status", "state": "ready"})

    # ------------------------------------------------------------------ rebuild, failure

    async def rebuild_from_log(self, mission: Mission) -> None:
        """Rebuild a loaded mission's planner from its log; a failure fails the mission."""
        try:
            await self._ensure_vectors(mission)
            await self.planning.run(self.replayer.rebuild, mission)
        except Exception as error:
            await self.fail_rebuild(mission, error)
        finally:
            mission.rebuilt.set()

    async def fail_rebuild(self, mission: Mission, error: Exception) -> None:
        """End a mission whose planner cannot be rebuilt from its log `failed`."""
        if isinstance(error, PolicyUnavailable):
            logger.error("mission %s: cannot rebuild from the log (%s); marked failed",
                         mission.id, error)
        else:
            logger.exception("mission %s: cannot rebuild from the log; marked failed", mission.id)
        await self.fail(mission, f"rebuild failed: {type(error).__name__}: {error}")

    async def fail(self, mission: Mission, reason: str) -> None:
        """End a mission `failed` with this reason, in the log and in memory, and say so."""
        try:
            await anyio.to_thread.run_sync(end_in_log, self.store, mission, "failed", reason)
        except Exception:
            # The log refuses the write too: fail it in memory; the next start retries.
            logger.exception("mission %s: cannot log the failure either", mission.id)
            mission.state, mission.end_reason, mission.ended_at = "failed", reason, time.time()
        mission.policy = None
        self.events.publish(mission, {"type": "state", "state": "failed",
                                      "reason": mission.end_reason})
        self.events.tell_link(mission, {"type": "done", "state": "failed",
                                        "reason": mission.end_reason})

    # ------------------------------------------------------------------ create, abort

    def mission_config(self, body: MissionCreate
                       ) -> tuple[dict[str, Any], ModelConfig, PlannerConfig]:
        """The config of a mission of this body, checked against this service; or 422."""
        return mission_config(body, self.settings, self.planning.available_algorithms,
                              self.planning.policies)

    async def create(self, body: MissionCreate) -> tuple[Mission, list[str]]:
        """A new mission, `ready`, and its drones' tokens (one; a team's, one per drone); or
        `preparing` when its offline vectors must be solved first (answered at once: the
        solve runs in the worker, the first step waits for it)."""
        self.require_ready()
        if body.area is None:
            config, model, planner = self.mission_config(body)
        else:
            # Laying out an area projects and clips every cell: off the event loop.
            config, model, planner = await anyio.to_thread.run_sync(
                area_mission_config, self.mission_config, body)
        with self.registry.reserve_active(self.settings.max_active_missions):
            return await self._create(config, model, planner)

    async def _create(self, config: dict[str, Any], model: ModelConfig, planner: PlannerConfig
                      ) -> tuple[Mission, list[str]]:
        team = config.get("team")
        tokens = [new_token() for _ in range(team["drones"] if team is not None else 1)]
        if team is not None:
            team["token_sha256"] = [token_digest(token) for token in tokens]
        now = time.time()
        mission = Mission(id=secrets.token_hex(8), created_at=now, updated_at=now, config=config,
                          model=model, planner=planner, token_sha256=token_digest(tokens[0]),
                          state="ready")
        if team is not None:
            mission.team = team_state(mission)

        def build() -> None:
            try:
                mission.policy, record = self.planning.make_policy(model, planner, config["start"],
                                                                   team=team)
            except ValueError as error:
                raise from_value_error(error) from None
            if record is not None:
                config["policy"] = record  # logged with the mission: a restart checks it
            mission.belief = belief_grid(mission.policy.belief())
            self.store.create_mission(StoredMission(
                id=mission.id, created_at=now, updated_at=now, config=config,
                token_sha256=mission.token_sha256, state="ready"))

        ready = True
        if needs_vectors(model, planner):
            _key, ready = await anyio.to_thread.run_sync(self._vectors_at_hand, model)
        if ready:
            await self.planning.run(build)
            mission.prepared.set()
        else:
            mission.state = "preparing"
            await anyio.to_thread.run_sync(self.store.create_mission, StoredMission(
                id=mission.id, created_at=now, updated_at=now, config=config,
                token_sha256=mission.token_sha256, state="preparing"), limiter=self.writing)
        mission.rebuilt.set()
        self.registry.add(mission)
        if not ready:
            self.in_background(self._prepare(mission))
        self.events.publish(mission, {"type": "state", "state": mission.state})
        logger.info("mission %s created (%s, %s%s)%s", mission.id, model.variant,
                    planner.algorithm, f", {len(tokens)} drones" if team is not None else "",
                    "; preparing" if not ready else "")
        return mission, tokens

    async def abort(self, mission: Mission, reason: str = "aborted by the operator") -> Mission:
        """End the mission `aborted`; aborting an aborted mission is harmless, another end 409."""
        if not mission.ended:
            mission.cancel.set()  # a search under way stops now, and frees the lock
        async with mission.lock:
            if mission.state == "aborted":
                return mission
            if mission.ended:
                raise ApiError(409, "mission_ended", f"mission {mission.id} has already ended: "
                               f"{mission.state}", state=mission.state)
            final = mission.belief
            now = time.time()
            await anyio.to_thread.run_sync(
                lambda: self.store.end_mission(mission.id, "aborted", now, reason, final))
            mission.mark_ended("aborted", reason, now)
            mission.policy = None  # frees the planner's arrays
            mission.prepared.set()
        self.events.publish(mission, {"type": "state", "state": "aborted", "reason": reason})
        self.events.tell_link(mission, {"type": "done", "state": "aborted", "reason": reason})
        logger.info("mission %s aborted", mission.id)
        return mission

    # ------------------------------------------------------------------ shutdown

    def shutdown_from_signal(self) -> None:
        """`begin_shutdown` from a signal handler (run on the loop, not in the handler)."""
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self.begin_shutdown)

    def begin_shutdown(self) -> None:
        """On SIGTERM: decisions in flight get `drain_s`, then every search stops."""
        self.shutting_down = True
        asyncio.get_running_loop().call_later(self.settings.drain_s, self.planning.stopping.set)

    async def close(self) -> None:
        self.solves.close()
        for task in list(self.background):
            task.cancel()
        if self.planning.decisions_in_progress:
            with anyio.move_on_after(self.settings.drain_s):
                while self.planning.decisions_in_progress:  # noqa: ASYNC110 - a counter, polled briefly
                    await asyncio.sleep(0.02)
        self.planning.stopping.set()
        # Searches stop at their next batch; nothing new starts.
        await anyio.to_thread.run_sync(self.planning.shutdown)
        self.events.close(self.registry)
