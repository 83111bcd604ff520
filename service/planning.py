"""The planners of the missions: the pool their decisions run in, which algorithms this
build can fly (found by a warm-up), how a mission's planner is made, and its fallback."""

from __future__ import annotations

import asyncio
import functools
import logging
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

from planner.config import (
    FIELD_ONLY_ALGORITHMS,
    LOOK,
    TEAM_ALGORITHMS,
    ModelConfig,
    PlannerConfig,
)
from service.policies import PolicyLibrary

if TYPE_CHECKING:
    from service.mission import Mission

logger = logging.getLogger(__name__)

# What decides when the mission's planner faults mid-flight: it needs no search and no
# offline vectors, and flies the article's sweep from wherever the drone is.
FALLBACK_ALGORITHM = "heuristic"


class DecisionCancelled(Exception):
    """A search stopped by an abort or a shutdown: no decision, nothing logged."""


def _fly_warm_up(policy: Any, world: Any, steps: int = 3) -> None:
    """A few decisions against a simulated world, so that kernels compile before a mission."""
    for _ in range(steps):
        decision = policy.act()
        observation, _reward, done = world.step(decision.action)
        policy.update(decision.action, observation)
        policy.belief()
        if done:
            break


class Planning:
    """Runs planner work in a bounded pool of threads (the numba kernels release the GIL, so
    decisions of different missions run in parallel while the event loop stays free)."""

    def __init__(self, threads: int, policies: PolicyLibrary, max_decision_s: float) -> None:
        # A bounded pool fed in order: a thread that finishes one decision takes the next
        # waiting one at once, with no trip through the (busy) event loop in between.
        self.pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="planner")
        self.policies = policies
        self.max_decision_s = max_decision_s
        self.available_algorithms: set[str] = set()
        # Observations being planned on or queued (a shutdown gives them `drain_s`).
        self.decisions_in_progress = 0
        # Set on shutdown once in-flight decisions had their time: every search stops.
        self.stopping = threading.Event()

    async def run(self, function: Callable[..., Any], *args: Any) -> Any:
        """Run planner work in the planning pool and wait for it."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.pool, functools.partial(function, *args))

    def assume_available(self) -> None:
        """Without a warm-up: every algorithm of this build, untried."""
        self.available_algorithms = {"pomcp", "heuristic", "random", *FIELD_ONLY_ALGORITHMS,
                                     *TEAM_ALGORITHMS}
        if self.policies.configured:
            self.available_algorithms.add("alpha-vectors")

    def warm_up(self) -> None:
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
        self._warm_up_team()
        if not self.available_algorithms:
            raise RuntimeError("no planner algorithm is available")

    def _warm_up_team(self) -> None:
        """A few decisions of each team planner, two drones stepping in turn."""
        from planner.team_policy import TeamPolicy

        model = ModelConfig(variant="field", n=5, levels=3)
        starts = [(2, 2, 3), (2, 2, 2)]
        for algorithm in TEAM_ALGORITHMS:
            try:
                started = time.perf_counter()
                planner = PlannerConfig(algorithm=algorithm, time_ms=None, simulations=200, seed=0)
                policy = TeamPolicy(model, planner, 2, starts)
                for drone in (0, 1, 0, 1):
                    action = policy.act(drone).action
                    x, y, z = policy.reservations[drone]
                    policy.update(drone, action, {"x": x, "y": y, "z": z,
                                                  "detection": False if action == LOOK else None})
                policy.belief()
                logger.info("warm-up %s: %.1f s", algorithm, time.perf_counter() - started)
            except (NotImplementedError, ValueError, ImportError) as error:
                logger.warning("team algorithm %s is unavailable: %s", algorithm, error)
                continue
            self.available_algorithms.add(algorithm)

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

    def make_policy(self, model: ModelConfig, planner: PlannerConfig,
                    start: dict[str, Any] | None, recorded: dict[str, Any] | None = None,
                    team: Mapping[str, Any] | None = None) -> tuple[Any, dict[str, Any] | None]:
        """A new planner, and for alpha-vectors the record of its file (`config.policy`).

        `team` (a team mission's config block): the team's planner from its starts.
        `recorded` given (a rebuild): the policy must be the very file the mission was
        created with, else `PolicyUnavailable`. Otherwise a file that does not fit is 422."""
        if team is not None:
            from planner.team_policy import TeamPolicy

            starts = [(c["x"], c["y"], c["z"]) for c in team["starts"]]
            return TeamPolicy(model, planner, team["drones"], starts), None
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

    def fallback_policy(self, mission: Mission, failed: Any) -> Any:
        """The fallback planner (FALLBACK_ALGORITHM) from where the failed one left the drone:
        a fresh episode from its cell, so its belief starts again from the prior there."""
        from planner import make_policy

        x, y, z = failed.position
        start = {k: v for k, v in (("x", x), ("y", y), ("z", z)) if v is not None}
        return make_policy(mission.model, PlannerConfig(algorithm=FALLBACK_ALGORITHM,
                                                        seed=mission.planner.seed), start=start)

    def stop_check(self, mission: Mission) -> Callable[[], bool]:
        """What a search asks between batches: stop for an abort, a shutdown, or the
        decision-time ceiling (`max_decision_s`)."""
        deadline = time.perf_counter() + self.max_decision_s
        cancel, stopping = mission.cancel, self.stopping

        def should_stop() -> bool:
            return cancel.is_set() or stopping.is_set() or time.perf_counter() > deadline

        return should_stop

    def shutdown(self) -> None:
        """Wait for the searches under way (they stop at their next batch); nothing new starts."""
        self.pool.shutdown(wait=True, cancel_futures=True)
