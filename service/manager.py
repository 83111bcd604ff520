"""The mission manager: missions in memory, their planners, their log, their watchers.

Each mission has one policy (the planner's interface) and one asyncio lock; a
step takes the lock, runs the belief update, the decision and the log write in a
worker thread (bounded by a capacity limiter: the numba kernels release the GIL,
so decisions of different missions run in parallel while the event loop stays
free), then commits the step in memory and pushes it to the watchers. The
critical section is shielded from cancellation: a drone that hangs up mid-step
still gets its decision logged, and finds it on reconnect by `seq`.

The log is the truth. At start every mission is loaded from it, and a mission
that was ready or flying gets its planner rebuilt by replaying its steps (the
planner is deterministic for a `simulations` budget and seed, so the rebuilt
planner is the one that never died).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import anyio
import anyio.to_thread

from planner.config import (
    ACTION_NAMES,
    FIELD_ONLY_ALGORITHMS,
    ModelConfig,
    Observation,
    PlannerConfig,
)
from service.admission import refusal
from service.auth import digest_matches, new_token, token_digest
from service.errors import ApiError, from_value_error, invalid
from service.events import EventHub, Link, Subscriber
from service.geo_missions import area_mission_config
from service.metrics import Gauge, ServiceMetrics
from service.policies import PolicyLibrary, PolicyUnavailable
from service.schemas import MissionCreate
from service.solves import SolveFailed, SolveService, needs_vectors
from service.store import MissionStore, StoredEvent, StoredMission, StoredStep

if TYPE_CHECKING:
    import numpy as np

    from service.config import Settings


logger = logging.getLogger(__name__)

# `preparing`: created, its offline vectors solving in the worker (service.solves); steps wait.
ACTIVE_STATES = ("preparing", "ready", "flying")
END_STATES = ("found", "aborted", "failed", "exhausted")
ALL_STATES = ACTIVE_STATES + END_STATES
# Events of a mission kept in memory for the page's snapshot (the log keeps them all).
RECENT_EVENTS = 50
# Agent events logged per mission: past it a drone flooding events fills no disk (they are
# still shown live).
MAX_AGENT_EVENTS_LOGGED = 5000
# What decides when the mission's planner faults mid-flight: it needs no search and no
# offline vectors, and flies the article's sweep from wherever the drone is.
FALLBACK_ALGORITHM = "heuristic"


def json_safe(value: Any) -> Any:
    """Planner stats as plain JSON: numpy scalars and arrays unwrapped, NaN/inf as null."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist"):
        return json_safe(value.tolist())
    if isinstance(value, bool) or value is None or isinstance(value, int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return str(value)


def belief_grid(belief: np.ndarray) -> list[list[float]]:
    return [[float(p) for p in row] for row in belief]


def _fly_warm_up(policy: Any, world: Any, steps: int = 3) -> None:
    """A few decisions against a simulated world, so that kernels compile before a mission."""
    for _ in range(steps):
        decision = policy.act()
        observation, _reward, done = world.step(decision.action)
        policy.update(decision.action, observation)
        policy.belief()
        if done:
            break


@dataclass
class Mission:
    """A mission in memory. `steps` mirrors the log; `policy` exists while it is active."""

    id: str
    created_at: float
    updated_at: float
    config: dict[str, Any]
    model: ModelConfig
    planner: PlannerConfig
    token_sha256: str
    state: str
    ended_at: float | None = None
    end_reason: str | None = None
    steps: list[StoredStep] = field(default_factory=list)
    policy: Any = None
    belief: list[list[float]] | None = None
    belief_seq: int | None = None
    telemetry: dict[str, Any] | None = None
    # True when the policy may be ahead of the log (a failed write): rebuild before the next step.
    policy_stale: bool = False
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    # Set once the planner matches the log: at creation, or when the replay after a restart ends.
    rebuilt: asyncio.Event = field(default_factory=asyncio.Event)
    # Set unless `preparing`: set when the vectors are solved and the planner built (or it failed).
    prepared: asyncio.Event = field(default_factory=asyncio.Event)
    subscribers: set[Subscriber] = field(default_factory=set)
    link: Link | None = None
    # Set by an abort: the search under way stops at its next batch (planning threads read it).
    cancel: threading.Event = field(default_factory=threading.Event)
    # The latest events of the log (operator commands, agent events), as `StoredEvent.to_json`.
    recent_events: deque[dict[str, Any]] = field(
        default_factory=lambda: deque(maxlen=RECENT_EVENTS))
    agent_events_logged: int = 0

    @property
    def start(self) -> dict[str, Any] | None:
        return self.config.get("start")

    @property
    def next_seq(self) -> int:
        return len(self.steps)

    @property
    def ended(self) -> bool:
        return self.state in END_STATES

    @property
    def last_step(self) -> StoredStep | None:
        return self.steps[-1] if self.steps else None


class DecisionCancelled(Exception):
    """A search stopped by an abort or a shutdown: no decision, nothing logged."""


def decision_json(step: StoredStep) -> dict[str, Any]:
    """The contract's answer to a step: decision `seq`."""
    return {
        "seq": step.seq,
        "action": ACTION_NAMES[step.action] if step.action is not None else None,
        "action_index": step.action,
        "state": step.state,
        "stats": step.stats,
    }


def step_json(step: StoredStep) -> dict[str, Any]:
    return {**decision_json(step), "observation": step.observation,
            "received_at": step.received_at, "decided_at": step.decided_at}


class MissionManager:
    """Owns the missions; every route and websocket goes through it."""

    def __init__(self, store: MissionStore, settings: Settings, metrics: ServiceMetrics,
                 on_ready: Callable[[], None] | None = None) -> None:
        self.store = store
        self.on_ready = on_ready
        self.settings = settings
        self.metrics = metrics
        self.missions: dict[str, Mission] = {}
        # A bounded pool fed in order: a thread that finishes one decision takes the next
        # waiting one at once, with no trip through the (busy) event loop in between.
        self.planning = ThreadPoolExecutor(max_workers=settings.planning_threads,
                                           thread_name_prefix="planner")
        self.writing = anyio.CapacityLimiter(4)  # log writes queue on the store's lock anyway
        self.ready = False
        self.decisions_in_progress = 0
        self.startup_error: str | None = None
        self.available_algorithms: set[str] = set()
        self.policies = PolicyLibrary(settings.policy_dir)
        self.events = EventHub(settings.event_queue_size)
        self.solves = SolveService(settings.vector_folder, settings.vector_max_bytes,
                                   settings.solve_workers)
        # Creations past the cap check whose mission is not in `missions` yet: counted as
        # active, so that concurrent creations cannot pass the cap.
        self.creating = 0
        self._background: set[asyncio.Task[Any]] = set()
        # Set on shutdown once in-flight decisions had their time: every search stops.
        self.stopping = threading.Event()
        self.shutting_down = False
        self.loop: asyncio.AbstractEventLoop | None = None
        metrics.bind_gauges([
            Gauge("uav_search_missions", "Missions by state.", self._missions_by_state, ("state",)),
            Gauge("uav_search_links_open", "Drone links connected.",
                  lambda: {(): float(sum(m.link is not None for m in self.missions.values()))}),
            Gauge("uav_search_watchers", "Event websockets open.",
                  lambda: {(): float(sum(len(m.subscribers) for m in self.missions.values()))}),
            Gauge("uav_search_missions_rebuilding", "Active missions still replaying their log.",
                  lambda: {(): float(sum(not m.rebuilt.is_set() for m in self.missions.values()))}),
            Gauge("uav_search_decisions_in_progress", "Observations being planned on or queued.",
                  lambda: {(): float(self.decisions_in_progress)}),
            Gauge("uav_search_ready", "1 once the planner is warm.",
                  lambda: {(): 1.0 if self.ready else 0.0}),
        ])

    async def _plan(self, function: Callable[..., Any], *args: Any) -> Any:
        """Run planner work in the planning pool and wait for it."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.planning, functools.partial(function, *args))

    def _missions_by_state(self) -> dict[tuple[str, ...], float]:
        counts = {(state,): 0.0 for state in ALL_STATES}
        for mission in self.missions.values():
            counts[(mission.state,)] += 1
        return counts

    # ------------------------------------------------------------------ start-up

    def load(self) -> None:
        """Read every mission from the log (fast; planners are rebuilt by `start`)."""
        for stored in self.store.load_missions():
            if stored.unreadable is not None:
                logger.error("mission %s: a row of the log is unreadable (%s); marked failed",
                             stored.id, stored.unreadable)
                mission = self._from_stored(stored, trust_config=False)
                if not mission.ended:
                    self._end_in_log(mission, "failed", f"log unreadable: {stored.unreadable}")
                mission.rebuilt.set()
                mission.prepared.set()
                self.missions[mission.id] = mission
                continue
            try:
                mission = self._from_stored(stored)
            except (ValueError, KeyError, TypeError) as error:
                # A log written by an older planner whose config this one refuses.
                logger.error("mission %s: config no longer valid (%s); marked failed", stored.id, error)
                mission = self._from_stored(stored, trust_config=False)
                if not mission.ended:
                    self._end_in_log(mission, "failed", f"config no longer valid: {error}")
            self._load_events(mission)
            if mission.ended or mission.state == "preparing":
                mission.rebuilt.set()  # nothing to replay: a preparing mission has no steps
            if mission.state != "preparing":
                mission.prepared.set()
            self.missions[mission.id] = mission

    def _load_events(self, mission: Mission) -> None:
        try:
            mission.recent_events.extend(
                e.to_json() for e in self.store.events(mission.id, RECENT_EVENTS))
            mission.agent_events_logged = self.store.count_events(mission.id, "agent")
        except Exception:
            # The events are a record for the operator: a mission flies without them.
            logger.exception("mission %s: cannot read its events from the log", mission.id)

    def _from_stored(self, stored: StoredMission, trust_config: bool = True) -> Mission:
        config = stored.config
        if trust_config:
            model = ModelConfig.from_dict(config["model"])
            planner = PlannerConfig.from_dict(config["planner"])
        else:
            model, planner = ModelConfig(), PlannerConfig()
        mission = Mission(
            id=stored.id, created_at=stored.created_at, updated_at=stored.updated_at,
            config=config, model=model, planner=planner, token_sha256=stored.token_sha256,
            state=stored.state, ended_at=stored.ended_at, end_reason=stored.end_reason,
            steps=stored.steps, belief=stored.final_belief,
        )
        if stored.final_belief is not None and stored.steps:
            mission.belief_seq = stored.steps[-1].seq
        return mission

    def _end_in_log(self, mission: Mission, state: str, reason: str) -> None:
        now = time.time()
        self.store.end_mission(mission.id, state, now, reason)
        mission.state, mission.ended_at, mission.end_reason, mission.updated_at = state, now, reason, now

    async def start(self) -> None:
        """Warm the planner up and say ready; then rebuild the active missions of the log.

        Each rebuilt mission takes steps again as soon as its own replay is done (a long
        mission replaying does not hold up the others, nor new missions)."""
        self.loop = asyncio.get_running_loop()
        try:
            if self.settings.warmup:
                await self._plan(self._warm_up)
            else:
                self.available_algorithms = {"pomcp", "heuristic", "random", *FIELD_ONLY_ALGORITHMS}
                if self.policies.configured:
                    self.available_algorithms.add("alpha-vectors")
        except Exception as error:
            self.startup_error = f"{type(error).__name__}: {error}"
            logger.exception("service start-up failed")
            return
        self.ready = True
        active = [m for m in self.missions.values() if not m.rebuilt.is_set()]
        logger.info("ready: %d missions loaded (%d to rebuild), algorithms %s",
                    len(self.missions), len(active), sorted(self.available_algorithms))
        if self.on_ready is not None:
            self.on_ready()
        # Flying missions first: their drones are waiting.
        active.sort(key=lambda m: (m.state != "flying", m.updated_at))
        for mission in self.missions.values():
            if mission.state == "preparing":
                self._in_background(self._prepare(mission))
        async with anyio.create_task_group() as group:
            for mission in active:
                group.start_soon(self._rebuild_guarded, mission)

    def _in_background(self, coroutine: Any) -> None:
        task = asyncio.create_task(coroutine)
        self._background.add(task)  # a reference, so that it is not collected while it runs
        task.add_done_callback(self._background.discard)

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
                await self._plan(self._rebuild, mission)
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
                    await self._fail(mission, reason)
            return
        finally:
            mission.prepared.set()
        logger.info("mission %s: ready (offline vectors solved)", mission.id)
        self.events.publish(mission, {"type": "state", "state": "ready"})
        self.events.tell_link(mission, {"type": "status", "state": "ready"})

    def _warm_up(self) -> None:
        """Compile the planner's kernels (both variants) before the first mission needs them."""
        from planner import make_policy
        from planner.world import SearchWorld

        # n = 3 for the paper variant: its default leaf solves offline vectors when the
        # planner is made, and the kernels compile the same for any size.
        cases = [
            (ModelConfig(variant="paper", n=3), {"z": 2}),
            (ModelConfig(variant="field", n=5, levels=3), {"x": 2, "y": 2, "z": 3}),
        ]
        for algorithm in ("pomcp", "heuristic", "random", *FIELD_ONLY_ALGORITHMS):
            try:
                for model, start in cases:
                    if algorithm in FIELD_ONLY_ALGORITHMS and model.variant != "field":
                        continue  # they fly the field variant only
                    planner = PlannerConfig(algorithm=algorithm, time_ms=None, simulations=200, seed=0)
                    started = time.perf_counter()
                    policy = make_policy(model, planner, start=start)
                    world = SearchWorld(model, seed=0, start=start)
                    policy.reset(start=start)
                    _fly_warm_up(policy, world)
                    logger.info("warm-up %s/%s: %.1f s", algorithm, model.variant,
                                time.perf_counter() - started)
            except (NotImplementedError, ValueError, ImportError) as error:
                logger.warning("planner algorithm %s is unavailable: %s", algorithm, error)
                continue
            self.available_algorithms.add(algorithm)
        if self.policies.configured:
            self._warm_up_alpha_vectors()
        if not self.available_algorithms:
            raise RuntimeError("no planner algorithm is available")

    def _warm_up_alpha_vectors(self) -> None:
        """A few decisions of the alpha-vectors policy on made-up vectors (no file needed)."""
        import numpy as np

        from planner.alpha_vectors import AlphaVectorPolicy, AlphaVectors
        from planner.world import SearchWorld

        model, start = ModelConfig(variant="paper", n=3), {"z": 2}
        vectors = AlphaVectors(np.eye(7, model.n ** 3 + 1), np.arange(7))
        try:
            planner = PlannerConfig(algorithm="alpha-vectors", policy_file="warm-up")
            policy = AlphaVectorPolicy(model, planner, start=start, vectors=vectors)
            _fly_warm_up(policy, SearchWorld(model, seed=0, start=start))
        except (NotImplementedError, ValueError, ImportError) as error:
            logger.warning("planner algorithm alpha-vectors is unavailable: %s", error)
            return
        self.available_algorithms.add("alpha-vectors")

    def _make_policy(self, model: ModelConfig, planner: PlannerConfig,
                     start: dict[str, Any] | None, recorded: dict[str, Any] | None = None
                     ) -> tuple[Any, dict[str, Any] | None]:
        """A new planner, and for alpha-vectors the record of its file (`config.policy`).

        `recorded` given (a rebuild): the policy must be the very file the mission was
        created with, else `PolicyUnavailable`. Otherwise a file that does not fit is 422."""
        if planner.algorithm != "alpha-vectors":
            from planner import make_policy

            return make_policy(model, planner, start=start), None
        from planner.alpha_vectors import AlphaVectorPolicy

        assert planner.policy_file is not None
        if recorded is not None:
            loaded = self.policies.for_rebuild(model, recorded)
        else:
            loaded = self.policies.for_mission(model, planner.policy_file)
        policy = AlphaVectorPolicy(model, planner, start=start, vectors=loaded.vectors)
        return policy, {"file": loaded.name, "sha256": loaded.sha256}

    async def _rebuild_guarded(self, mission: Mission) -> None:
        try:
            await self._ensure_vectors(mission)
            await self._plan(self._rebuild, mission)
        except Exception as error:
            await self._fail_rebuild(mission, error)
        finally:
            mission.rebuilt.set()

    async def _fail_rebuild(self, mission: Mission, error: Exception) -> None:
        if isinstance(error, PolicyUnavailable):
            logger.error("mission %s: cannot rebuild from the log (%s); marked failed",
                         mission.id, error)
        else:
            logger.exception("mission %s: cannot rebuild from the log; marked failed", mission.id)
        await self._fail(mission, f"rebuild failed: {type(error).__name__}: {error}")

    async def _fail(self, mission: Mission, reason: str) -> None:
        """End a mission `failed` with this reason, in the log and in memory, and say so."""
        try:
            await anyio.to_thread.run_sync(self._end_in_log, mission, "failed", reason)
        except Exception:
            # The log refuses the write too: fail it in memory; the next start retries.
            logger.exception("mission %s: cannot log the failure either", mission.id)
            mission.state, mission.end_reason, mission.ended_at = "failed", reason, time.time()
        mission.policy = None
        self.events.publish(mission, {"type": "state", "state": "failed",
                               "reason": mission.end_reason})
        self.events.tell_link(mission, {"type": "done", "state": "failed",
                                       "reason": mission.end_reason})

    def _rebuild(self, mission: Mission) -> None:
        """Replay the log through a new planner: the calls of the live service, in order."""
        started = time.perf_counter()
        recorded = mission.config.get("policy") or {}
        policy, _record = self._make_policy(mission.model, mission.planner, mission.start,
                                            recorded=recorded)
        mismatches = 0
        previous: StoredStep | None = None
        for step in mission.steps:
            observation = Observation.from_dict(step.observation)
            if step.seq == 0:
                policy.reset(start=self._effective_start(mission, observation))
            else:
                assert previous is not None and previous.action is not None
                policy.update(previous.action, observation)
            if step.action is None:
                break
            if step.stats.get("fallback") and policy.algorithm != FALLBACK_ALGORITHM:
                policy = self._fallback_policy(mission, policy)  # as the live service did
            policy.should_stop = self._stop_check(mission)
            decision = policy.act()
            if self.stopping.is_set():
                raise DecisionCancelled
            if decision.action != step.action:
                mismatches += 1
                self.metrics.replay_mismatches.inc()
            previous = step
        mission.policy = policy
        mission.belief = belief_grid(policy.belief())
        mission.belief_seq = mission.last_step.seq if mission.steps else None
        mission.policy_stale = False
        level = logging.WARNING if mismatches and mission.planner.time_ms is None else logging.INFO
        logger.log(level, "mission %s: rebuilt from %d steps in %.2f s (%d decisions differ%s)",
                   mission.id, len(mission.steps), time.perf_counter() - started, mismatches,
                   "; time budget" if mission.planner.time_ms is not None else "")

    # ------------------------------------------------------------------ missions

    def get(self, mission_id: str) -> Mission:
        mission = self.missions.get(mission_id)
        if mission is None:
            raise ApiError(404, "not_found", f"mission {mission_id!r} not found", "mission_id")
        return mission

    def token_matches(self, mission: Mission, token: str) -> bool:
        return digest_matches(token, mission.token_sha256)

    def require_ready(self) -> None:
        if self.shutting_down:
            raise ApiError(503, "shutting_down", "the service is shutting down",
                           headers={"Retry-After": "5"})
        if not self.ready:
            detail = self.startup_error or "warming up the planner"
            raise ApiError(503, "not_ready", f"the service is not ready: {detail}")

    def _mission_config(self, body: MissionCreate) -> tuple[dict[str, Any], ModelConfig, PlannerConfig]:
        settings = self.settings
        model_data = body.model.model_dump(exclude_none=True)
        try:
            model = ModelConfig.from_dict(model_data)
        except ValueError as error:
            raise from_value_error(error, "model") from None
        planner_data = body.planner.model_dump(exclude_unset=True)
        nullable = ("time_ms", "simulations", "exploration")
        planner_data = {k: v for k, v in planner_data.items() if v is not None or k in nullable}
        if "simulations" in planner_data and "time_ms" not in planner_data:
            planner_data["time_ms"] = None  # a simulations budget alone is deterministic
        try:
            planner = PlannerConfig.from_dict(planner_data)
        except ValueError as error:
            raise from_value_error(error, "planner") from None
        if planner.algorithm == "pomcp":
            from planner.policy import search_leaf_and_guard

            try:
                search_leaf_and_guard(model, planner)
            except ValueError as error:
                raise from_value_error(error, "planner") from None
        caps = (("time_ms", planner.time_ms, settings.max_time_ms),
                ("simulations", planner.simulations, settings.max_simulations),
                ("max_nodes", planner.max_nodes, settings.max_nodes),
                ("particles", planner.particles, settings.max_particles))
        for name, value, cap in caps:
            if value is not None and value > cap:
                raise invalid(f"planner.{name}: {value} is over this service's limit of {cap}",
                              f"planner.{name}")
        refused = refusal(model, planner, settings.max_decision_s, settings.cost_scale)
        if refused is not None:
            raise invalid(refused[1], refused[0])
        if planner.algorithm == "alpha-vectors":
            assert planner.policy_file is not None
            if model.variant != "paper":
                raise invalid("planner.algorithm: alpha-vectors flies the paper variant only "
                              "(SARSOP policies are solved for `uav-search export-pomdp`'s paper "
                              "model)", "planner.algorithm")
            self.policies.path_of(planner.policy_file)  # a folder, and a bare name: else 422
        if planner.algorithm not in self.available_algorithms:
            raise invalid(f"planner.algorithm: {planner.algorithm!r} is not available in this "
                          f"build (available: {sorted(self.available_algorithms)})",
                          "planner.algorithm")
        start = body.start.model_dump(exclude_none=True) if body.start is not None else None
        if start is not None:
            self._check_start(model, start)
        field_block = body.field.model_dump() if body.field is not None else None
        if field_block is not None:
            self._check_field_block(model, field_block)
        config = {"model": model.to_dict(), "planner": planner.to_dict(), "start": start or None,
                  "field": field_block}
        return config, model, planner

    @staticmethod
    def _check_start(model: ModelConfig, start: dict[str, Any]) -> None:
        if model.variant == "paper":
            extra = sorted(set(start) - {"z"})
            if extra:
                raise invalid(f"start.{extra[0]}: the paper variant starts from a level z only",
                              f"start.{extra[0]}")
        bounds = {"x": (0, model.n - 1), "y": (0, model.n - 1), "z": (1, model.n_levels)}
        for name, value in start.items():
            low, high = bounds[name]
            if not low <= value <= high:
                raise invalid(f"start.{name}: {value} is outside [{low}, {high}]", f"start.{name}")

    @staticmethod
    def _check_field_block(model: ModelConfig, block: dict[str, Any]) -> None:
        def finite(name: str, value: float) -> None:
            if not math.isfinite(value):
                raise invalid(f"field.{name}: {value!r} is not a finite number", f"field.{name}")

        for i, value in enumerate(block["origin_ned_m"]):
            finite(f"origin_ned_m[{i}]", value)
        finite("heading_deg", block["heading_deg"])
        if not -360.0 <= block["heading_deg"] <= 360.0:
            raise invalid("field.heading_deg: expected degrees in [-360, 360]", "field.heading_deg")
        finite("cell_m", block["cell_m"])
        if not 0.0 < block["cell_m"] <= 10_000.0:
            raise invalid("field.cell_m: expected metres in (0, 10000]", "field.cell_m")
        finite("camera_hfov_deg", block["camera_hfov_deg"])
        if not 0.0 < block["camera_hfov_deg"] < 180.0:
            raise invalid("field.camera_hfov_deg: expected degrees in (0, 180)",
                          "field.camera_hfov_deg")
        finite("min_alt_m", block["min_alt_m"])
        if not 0.0 <= block["min_alt_m"] <= 10_000.0:
            raise invalid("field.min_alt_m: expected metres in [0, 10000]", "field.min_alt_m")
        altitudes = block["altitudes_m"]
        if altitudes is not None:
            if len(altitudes) != model.n_levels:
                raise invalid(f"field.altitudes_m: expected {model.n_levels} altitudes (one per "
                              f"level), got {len(altitudes)}", "field.altitudes_m")
            for i, value in enumerate(altitudes):
                finite(f"altitudes_m[{i}]", value)
                if not 0.0 < value <= 10_000.0:
                    raise invalid(f"field.altitudes_m[{i}]: {value} is outside (0, 10000]",
                                  f"field.altitudes_m[{i}]")
            if any(b <= a for a, b in zip(altitudes, altitudes[1:], strict=False)):
                raise invalid("field.altitudes_m: altitudes must increase with the level",
                              "field.altitudes_m")

    async def create(self, body: MissionCreate) -> tuple[Mission, str]:
        """A new mission, `ready`; or `preparing` when its offline vectors must be solved
        first (answered at once: the solve runs in the worker, the first step waits for it)."""
        self.require_ready()
        config, model, planner = (self._mission_config(body) if body.area is None else
                                  await anyio.to_thread.run_sync(area_mission_config, self, body))
        # Checked and reserved with no await in between: concurrent creations see each other.
        active = sum(not m.ended for m in self.missions.values()) + self.creating
        if active >= self.settings.max_active_missions:
            raise ApiError(409, "too_many_missions",
                           f"{active} missions are active, the limit is "
                           f"{self.settings.max_active_missions}; end one first")
        self.creating += 1
        try:
            return await self._create(config, model, planner)
        finally:
            self.creating -= 1

    async def _create(self, config: dict[str, Any], model: ModelConfig, planner: PlannerConfig
                      ) -> tuple[Mission, str]:
        token = new_token()
        now = time.time()
        mission = Mission(id=secrets.token_hex(8), created_at=now, updated_at=now, config=config,
                          model=model, planner=planner, token_sha256=token_digest(token),
                          state="ready")

        def build() -> None:
            try:
                mission.policy, record = self._make_policy(model, planner, config["start"])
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
            await self._plan(build)
            mission.prepared.set()
        else:
            mission.state = "preparing"
            await anyio.to_thread.run_sync(self.store.create_mission, StoredMission(
                id=mission.id, created_at=now, updated_at=now, config=config,
                token_sha256=mission.token_sha256, state="preparing"), limiter=self.writing)
        mission.rebuilt.set()
        self.missions[mission.id] = mission
        if not ready:
            self._in_background(self._prepare(mission))
        self.events.publish(mission, {"type": "state", "state": mission.state})
        logger.info("mission %s created (%s, %s)%s", mission.id, model.variant,
                    planner.algorithm, "; preparing" if not ready else "")
        return mission, token

    async def abort(self, mission: Mission, reason: str = "aborted by the operator") -> Mission:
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
            mission.state, mission.ended_at, mission.end_reason = "aborted", now, reason
            mission.updated_at = now
            mission.policy = None  # frees the planner's arrays
            mission.prepared.set()
        self.events.publish(mission, {"type": "state", "state": "aborted", "reason": reason})
        self.events.tell_link(mission, {"type": "done", "state": "aborted", "reason": reason})
        logger.info("mission %s aborted", mission.id)
        return mission

    # ------------------------------------------------------------------ steps

    def _effective_start(self, mission: Mission, observation: Observation) -> dict[str, Any] | None:
        """The start the planner is reset to at seq 0: the mission's, checked against what the
        drone reports there (which may also supply it)."""
        start = dict(mission.start or {})
        if observation.detection is not None:
            raise invalid("observation.detection: there is no detection at the start (seq 0)",
                          "observation.detection")
        reported = {k: v for k in ("x", "y", "z") if (v := getattr(observation, k)) is not None}
        for name, value in reported.items():
            if name in start and start[name] != value:
                raise invalid(f"observation.{name}: the drone reports {value} at the start, the "
                              f"mission was created with start.{name} = {start[name]}",
                              f"observation.{name}")
        start.update(reported)
        if start:
            self._check_start(mission.model, start)
        return start or None

    def _check_observation(self, mission: Mission, seq: int, data: Mapping[str, Any]) -> Observation:
        try:
            observation = Observation.from_dict(dict(data))
        except ValueError as error:
            raise from_value_error(error, "observation") from None
        model = mission.model
        if model.variant == "paper":
            for name in ("x", "y"):
                if getattr(observation, name) is not None:
                    raise invalid(f"observation.{name}: the paper variant reports the level z only",
                                  f"observation.{name}")
        if seq == 0 or observation.found:
            return observation
        needed = ("z",) if model.variant == "paper" else ("x", "y", "z")
        for name in needed:
            if getattr(observation, name) is None:
                raise invalid(f"observation.{name}: required after a step in the {model.variant} "
                              "variant", f"observation.{name}")
        bounds = {"x": (0, model.n - 1), "y": (0, model.n - 1), "z": (1, model.n_levels)}
        for name in needed:
            low, high = bounds[name]
            value = getattr(observation, name)
            if not low <= value <= high:
                raise invalid(f"observation.{name}: {value} is outside [{low}, {high}]",
                              f"observation.{name}")
        return observation

    async def wait_prepared(self, mission: Mission, timeout_s: float | None) -> None:
        """Wait (outside the mission's lock: an abort must get through) while the mission is
        `preparing`; past `timeout_s` (None: no bound), 503 `preparing` with Retry-After."""
        if mission.prepared.is_set():
            return
        with anyio.move_on_after(timeout_s):
            await mission.prepared.wait()
        if not mission.prepared.is_set():
            self.metrics.rejected.inc("preparing")
            raise ApiError(503, "preparing", f"mission {mission.id} is preparing: its offline "
                           "vectors are being solved; retry this seq shortly",
                           headers={"Retry-After": str(self.settings.prepare_retry_after_s)},
                           state="preparing")

    async def step(self, mission: Mission, seq: int, data: Mapping[str, Any],
                   hold_while_preparing: bool = False) -> StoredStep:
        """Handle the observation for decision `seq`; return decision `seq` (logged).

        A mission still `preparing` is waited for first: `prepare_wait_s` seconds, then
        503 `preparing`; or, `hold_while_preparing` (the drone's link), until it is ready
        or ends."""
        if not mission.prepared.is_set():
            await self.wait_prepared(mission, None if hold_while_preparing
                                     else self.settings.prepare_wait_s)
        async with mission.lock:
            if seq < mission.next_seq:
                self.metrics.retries.inc()
                return mission.steps[seq]
            if mission.ended:
                self.metrics.rejected.inc("ended")
                raise ApiError(409, "mission_ended", f"mission {mission.id} has ended: "
                               f"{mission.state}", "seq", state=mission.state)
            if seq > mission.next_seq:
                self.metrics.rejected.inc("seq_gap")
                raise ApiError(409, "seq_gap", f"seq {seq} is ahead: the next expected seq is "
                               f"{mission.next_seq}", "seq", expected_seq=mission.next_seq)
            self.require_ready()
            try:
                observation = self._check_observation(mission, seq, data)
            except ApiError:
                self.metrics.rejected.inc("invalid")
                raise
            if not mission.rebuilt.is_set():
                with anyio.move_on_after(self.settings.rebuild_wait_s):
                    await mission.rebuilt.wait()
                if not mission.rebuilt.is_set():
                    raise ApiError(503, "rebuilding", f"mission {mission.id} is being rebuilt "
                                   "from the log after a restart; retry this seq shortly")
                if mission.ended:  # the rebuild failed
                    raise ApiError(409, "mission_ended", f"mission {mission.id} has ended: "
                                   f"{mission.state}", "seq", state=mission.state)
            state_before = mission.state
            # Shielded: once the planner has the observation, the step is finished and
            # logged even if the caller goes away; the drone finds it again by seq.
            with anyio.CancelScope(shield=True):
                received_at, started = time.time(), time.perf_counter()
                if mission.policy is None or mission.policy_stale:
                    try:
                        await self._plan(self._rebuild, mission)
                    except PolicyUnavailable as error:
                        # Its policy file changed or went: end it rather than fly another.
                        await self._fail_rebuild(mission, error)
                        raise ApiError(409, "mission_ended", f"mission {mission.id} has ended: "
                                       f"{mission.state}: {mission.end_reason}", "seq",
                                       state=mission.state) from None
                self.decisions_in_progress += 1
                try:
                    step, belief = await self._plan(self._decide, mission, seq, observation,
                                                    received_at)
                except ApiError:
                    self.metrics.rejected.inc("invalid")
                    raise
                except DecisionCancelled:
                    if self.stopping.is_set():
                        raise ApiError(503, "shutting_down", "the service is shutting down; "
                                       "this seq was not decided, send it again after the "
                                       "restart", "seq", headers={"Retry-After": "5"}) from None
                    raise ApiError(409, "mission_ended", f"mission {mission.id} was aborted "
                                   "during this decision", "seq", state="aborted") from None
                finally:
                    self.decisions_in_progress -= 1
                # The write holds no planning thread: another mission plans meanwhile.
                await anyio.to_thread.run_sync(self._log_step, mission, step, belief,
                                               limiter=self.writing)
                mission.steps.append(step)
                mission.belief, mission.belief_seq = belief, step.seq
                mission.state, mission.updated_at = step.state, step.decided_at
                if mission.ended:
                    mission.ended_at = step.decided_at
                    mission.end_reason = step.stats.get("end_reason")
                    mission.policy = None
                self._count(mission, step, time.perf_counter() - started)
        self.events.publish(mission, {"type": "step", **step_json(step), "belief": belief})
        if mission.state != state_before:
            self.events.publish(mission, {"type": "state", "state": mission.state,
                                   "reason": mission.end_reason})
        return step

    def _decide(self, mission: Mission, seq: int, observation: Observation, received_at: float
                ) -> tuple[StoredStep, list[list[float]]]:
        """In a planning thread: update the belief and decide. Nothing changes on a ValueError."""
        policy = mission.policy
        try:
            if seq == 0:
                policy.reset(start=self._effective_start(mission, observation))
            else:
                previous = mission.steps[seq - 1]
                assert previous.action is not None
                policy.update(previous.action, observation)
        except ValueError as error:
            raise from_value_error(error, "observation") from None
        except Exception:
            # Not the client's input but our planner: its state is unknown now, so the
            # next try rebuilds it from the log first.
            mission.policy_stale = True
            raise
        state, action, stats, reason = "flying", None, {}, None
        if observation.found or policy.done:
            state, reason = "found", "the drone reported the target found"
        elif seq >= mission.model.max_steps:
            state, reason = "exhausted", f"max_steps ({mission.model.max_steps}) reached"
        else:
            try:
                policy.should_stop = self._stop_check(mission)
                decision = policy.act()
                action, stats = int(decision.action), json_safe(decision.stats)
            except Exception as error:
                # A fault must not ground a flight: the named fallback decides from here on.
                logger.exception("mission %s: the planner failed at seq %d; flying the %s "
                                 "from here", mission.id, seq, FALLBACK_ALGORITHM)
                fault = f"{type(error).__name__}: {error}"
                try:
                    policy = mission.policy = self._fallback_policy(mission, policy)
                    decision = policy.act()
                    action = int(decision.action)
                    stats = {**json_safe(decision.stats), "fallback": FALLBACK_ALGORITHM,
                             "planner_error": fault}
                except Exception as second:
                    logger.exception("mission %s: the fallback failed too", mission.id)
                    state, reason = "failed", (f"planner error: {fault}; fallback error: "
                                               f"{type(second).__name__}: {second}")
            if stats.get("interrupted"):
                if mission.cancel.is_set() or self.stopping.is_set():
                    # Not a decision: the planner is ahead of the log, rebuild it if needed.
                    mission.policy_stale = True
                    raise DecisionCancelled
                stats["truncated"] = f"stopped at max_decision_s ({self.settings.max_decision_s} s)"
                logger.warning("mission %s: seq %d stopped at max_decision_s after %s "
                               "simulations", mission.id, seq, stats.get("simulations"))
        if reason is not None:
            stats = {**stats, "end_reason": reason}
        belief = belief_grid(policy.belief())
        step = StoredStep(seq=seq, observation=observation.to_dict(), action=action, state=state,
                          stats=stats, received_at=received_at, decided_at=time.time())
        return step, belief

    @staticmethod
    def _fallback_policy(mission: Mission, failed: Any) -> Any:
        """The fallback planner (FALLBACK_ALGORITHM) from where the failed one left the drone:
        a fresh episode from its cell, so its belief starts again from the prior there."""
        from planner import make_policy

        x, y, z = failed.position
        start = {k: v for k, v in (("x", x), ("y", y), ("z", z)) if v is not None}
        return make_policy(mission.model, PlannerConfig(algorithm=FALLBACK_ALGORITHM,
                                                        seed=mission.planner.seed), start=start)

    def _stop_check(self, mission: Mission) -> Callable[[], bool]:
        """What a search asks between batches: stop for an abort, a shutdown, or the
        decision-time ceiling (`max_decision_s`)."""
        deadline = time.perf_counter() + self.settings.max_decision_s
        cancel, stopping = mission.cancel, self.stopping

        def should_stop() -> bool:
            return cancel.is_set() or stopping.is_set() or time.perf_counter() > deadline

        return should_stop

    def _log_step(self, mission: Mission, step: StoredStep, belief: list[list[float]]) -> None:
        """In a writer thread: commit the step (and the end, if it is one) to the log."""
        ended = step.state != "flying"
        try:
            self.store.record_step(mission.id, step, end_reason=step.stats.get("end_reason"),
                                   final_belief=belief if ended else None)
        except Exception as error:
            # The planner has moved on but the log has not: rebuild it from the log next time.
            mission.policy_stale = True
            logger.exception("mission %s: cannot write seq %d to the log", mission.id, step.seq)
            raise ApiError(503, "log_unavailable", "the mission log could not be written; "
                           "the step was not taken, retry it") from error

    def _count(self, mission: Mission, step: StoredStep, elapsed_s: float) -> None:
        algorithm = mission.planner.algorithm
        self.metrics.decision_seconds.observe(elapsed_s, algorithm)
        if step.action is not None:
            self.metrics.decisions.inc(algorithm)
            simulations = step.stats.get("simulations")
            if isinstance(simulations, int | float):
                self.metrics.simulations.observe(float(simulations), algorithm)

    # ------------------------------------------------------------------ telemetry

    def telemetry(self, mission: Mission, frame: dict[str, Any]) -> None:
        """A telemetry frame, shown as it is; one carrying an agent's `event` (takeover,
        vehicle_lost, a command's answer, ...) is kept in the log too."""
        mission.telemetry = {**frame, "received_at": time.time()}
        self.events.publish(mission, {"type": "telemetry", **mission.telemetry})
        event = frame.get("event")
        if isinstance(event, str) and 0 < len(event) <= 40:
            if mission.agent_events_logged >= MAX_AGENT_EVENTS_LOGGED:
                return
            mission.agent_events_logged += 1
            self._in_background(self._log_event(mission, mission.telemetry["received_at"],
                                                "agent", event, frame))

    async def _log_event(self, mission: Mission, at: float, source: str, event: str,
                         data: dict[str, Any]) -> StoredEvent:
        event_id = await anyio.to_thread.run_sync(self.store.record_event, mission.id, at,
                                                  source, event, data, limiter=self.writing)
        stored = StoredEvent(id=event_id, at=at, source=source, event=event, data=data)
        mission.recent_events.append(stored.to_json())
        return stored

    async def command(self, mission: Mission, command: str, by: str) -> StoredEvent:
        """An operator's command: logged, forwarded to the drone's link, shown to the
        watchers. 409 for an ended mission, 503 `no_link` with no drone link to take it
        (nothing is queued for a drone that is not there)."""
        if mission.ended:
            raise ApiError(409, "mission_ended", f"mission {mission.id} has ended: "
                           f"{mission.state}; there is nothing to command", state=mission.state)
        if mission.link is None:
            raise ApiError(503, "no_link", f"mission {mission.id}: the drone's link is not "
                           "connected; the command was not sent", "command")
        at = time.time()
        data: dict[str, Any] = {"command": command, "by": by, "forwarded": True}
        try:
            stored = await self._log_event(mission, at, "operator", "command", data)
        except Exception as error:
            logger.exception("mission %s: cannot log the command %s", mission.id, command)
            raise ApiError(503, "log_unavailable", "the mission log could not be written; "
                           "the command was not sent") from error
        link = mission.link
        frame = {"type": "command", "command": command, "by": by, "id": stored.id}
        if link is None or not self.events.send(link, frame):
            # The link went (or is jammed) while the command was logged: the log says so.
            data["forwarded"] = False
            with contextlib.suppress(Exception):
                await anyio.to_thread.run_sync(self.store.update_event, stored.id, data,
                                               limiter=self.writing)
            raise ApiError(503, "no_link", f"mission {mission.id}: the drone's link "
                           f"{'went' if link is None else 'is not taking frames'}; the command "
                           "was not sent", "command", command_id=stored.id)
        logger.warning("mission %s: operator command %s by %s (id %d) forwarded to the drone",
                       mission.id, command, by, stored.id)
        self.events.publish(mission, {"type": "command", "id": stored.id, "at": at,
                                      "command": command, "by": by})
        return stored

    def mission_ids(self, where: Callable[[Mission], bool] | None = None) -> list[str]:
        return [m.id for m in self.missions.values() if where is None or where(m)]

    def shutdown_from_signal(self) -> None:
        """`begin_shutdown` from a signal handler (run on the loop, not in the handler)."""
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self.begin_shutdown)

    def begin_shutdown(self) -> None:
        """On SIGTERM: decisions in flight get `drain_s`, then every search stops."""
        self.shutting_down = True
        asyncio.get_running_loop().call_later(self.settings.drain_s, self.stopping.set)

    async def close(self) -> None:
        self.solves.close()
        for task in list(self._background):
            task.cancel()
        if self.decisions_in_progress:
            with anyio.move_on_after(self.settings.drain_s):
                while self.decisions_in_progress:  # noqa: ASYNC110 - a counter, polled briefly
                    await asyncio.sleep(0.02)
        self.stopping.set()
        # Searches stop at their next batch; nothing new starts.
        await anyio.to_thread.run_sync(
            functools.partial(self.planning.shutdown, wait=True, cancel_futures=True))
        self.events.close(self.missions.values())
