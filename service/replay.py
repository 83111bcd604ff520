"""The log, read back: the missions at start-up, and a mission's planner rebuilt from its steps.

The log is the truth. At start every mission is loaded from it, and a mission that was
ready or flying gets its planner rebuilt by replaying its steps (the planner is
deterministic for a `simulations` budget and seed, so the rebuilt planner is the one that
never died).
"""

from __future__ import annotations

import logging
import time

from planner.config import ModelConfig, Observation, PlannerConfig
from service.metrics import ServiceMetrics
from service.mission import RECENT_EVENTS, Mission, belief_grid
from service.observations import effective_start
from service.planning import FALLBACK_ALGORITHM, DecisionCancelled, Planning
from service.store import MissionStore, StoredMission, StoredStep
from service.team import rebuild_team, team_state

logger = logging.getLogger(__name__)


def load_missions(store: MissionStore) -> list[Mission]:
    """Every mission of the log (fast; planners are rebuilt later, by `Replayer.rebuild`).

    A mission whose row is unreadable, or whose config this planner refuses, is ended
    `failed` in the log with the reason."""
    missions = []
    for stored in store.load_missions():
        if stored.unreadable is not None:
            logger.error("mission %s: a row of the log is unreadable (%s); marked failed",
                         stored.id, stored.unreadable)
            mission = _from_stored(stored, trust_config=False)
            if not mission.ended:
                end_in_log(store, mission, "failed", f"log unreadable: {stored.unreadable}")
            mission.rebuilt.set()
            mission.prepared.set()
            missions.append(mission)
            continue
        try:
            mission = _from_stored(stored)
        except (ValueError, KeyError, TypeError) as error:
            # A log written by an older planner whose config this one refuses.
            logger.error("mission %s: config no longer valid (%s); marked failed", stored.id, error)
            mission = _from_stored(stored, trust_config=False)
            if not mission.ended:
                end_in_log(store, mission, "failed", f"config no longer valid: {error}")
        _load_events(store, mission)
        if mission.ended or mission.state == "preparing":
            mission.rebuilt.set()  # nothing to replay: a preparing mission has no steps
        if mission.state != "preparing":
            mission.prepared.set()
        missions.append(mission)
    return missions


def _load_events(store: MissionStore, mission: Mission) -> None:
    try:
        mission.recent_events.extend(e.to_json() for e in store.events(mission.id, RECENT_EVENTS))
        mission.agent_events_logged = store.count_events(mission.id, "agent")
    except Exception:
        # The events are a record for the operator: a mission flies without them.
        logger.exception("mission %s: cannot read its events from the log", mission.id)


def _from_stored(stored: StoredMission, trust_config: bool = True) -> Mission:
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
    if trust_config and config.get("team") is not None:
        mission.team = team_state(mission, stored.drone_ends)
    return mission


def end_in_log(store: MissionStore, mission: Mission, state: str, reason: str) -> None:
    """End the mission with this state and reason, in the log, then in memory."""
    now = time.time()
    store.end_mission(mission.id, state, now, reason)
    mission.mark_ended(state, reason, now)


class Replayer:
    """Rebuilds a mission's planner by replaying its log through a new one."""

    def __init__(self, planning: Planning, metrics: ServiceMetrics) -> None:
        self.planning = planning
        self.metrics = metrics

    def rebuild(self, mission: Mission) -> None:
        """In a planning thread: the calls of the live service, in order, through a new
        planner. `PolicyUnavailable` when the mission's policy file changed or went."""
        if mission.team is not None:
            rebuild_team(self, mission)
            return
        planning = self.planning
        started = time.perf_counter()
        recorded = mission.config.get("policy") or {}
        policy, _record = planning.make_policy(mission.model, mission.planner, mission.start,
                                               recorded=recorded)
        mismatches = 0
        previous: StoredStep | None = None
        for step in mission.steps:
            observation = Observation.from_dict(step.observation)
            if step.seq == 0:
                policy.reset(start=effective_start(mission.model, mission.start, observation))
            else:
                assert previous is not None and previous.action is not None
                policy.update(previous.action, observation)
            if step.action is None:
                break
            if step.stats.get("fallback") and policy.algorithm != FALLBACK_ALGORITHM:
                policy = planning.fallback_policy(mission, policy)  # as the live service did
            policy.should_stop = planning.stop_check(mission)
            decision = policy.act()
            if planning.stopping.is_set():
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
