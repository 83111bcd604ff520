"""A mission's steps: the drone's observation in, the planner's decision out, logged.

A step takes the mission's lock, runs the belief update and the decision in a planning
thread and the log write in a writer thread, then commits the step in memory and pushes
it to the watchers. The critical section is shielded from cancellation: a drone that
hangs up mid-step still gets its decision logged, and finds it on reconnect by `seq`.

What is particular to one drone's decisions is its `Flight`: the single drone's
(`SoloFlight`, here), or one drone of a team mission (`service.team.TeamFlight`), each
with its own steps and `seq`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import anyio
import anyio.to_thread

from planner.config import Observation
from service.effort import effort_through
from service.errors import ApiError, from_value_error
from service.events import EventHub
from service.lifecycle import Lifecycle
from service.metrics import ServiceMetrics
from service.mission import Mission, belief_grid, json_safe, step_json
from service.observations import check_observation, effective_start
from service.planning import FALLBACK_ALGORITHM, DecisionCancelled, Planning
from service.policies import PolicyUnavailable
from service.replay import Replayer
from service.store import MissionStore, StoredStep
from service.team import TeamFlight, slot_of

if TYPE_CHECKING:
    from service.config import Settings

logger = logging.getLogger(__name__)


def _ended(mission: Mission, detail: str = "") -> ApiError:
    return ApiError(409, "mission_ended", f"mission {mission.id} has ended: {mission.state}"
                    f"{detail}", "seq", state=mission.state)


class Flight(Protocol):
    """One drone's decisions in a mission."""

    @property
    def steps(self) -> Sequence[StoredStep]:
        """This drone's steps, by seq."""
        ...

    def check(self, seq: int, data: Mapping[str, Any]) -> Observation:
        """Under the lock, before anything changes: the report for `seq`, or the error."""
        ...

    def decide(self, seq: int, observation: Observation, received_at: float
               ) -> tuple[StoredStep, list[list[float]]]:
        """In a planning thread: the update and the decision; nothing changes on a 422."""
        ...

    def commit(self, step: StoredStep) -> None:
        """In memory, once the step is logged (the mission's own record is done already)."""
        ...

    def announce(self, events: EventHub, step: StoredStep) -> None:
        """After the step is pushed to the watchers: what else must be told."""
        ...


class SoloFlight:
    """A single-drone mission's decisions: its steps are the mission's."""

    def __init__(self, decisions: Decisions, mission: Mission) -> None:
        self.decisions = decisions
        self.mission = mission

    @property
    def steps(self) -> Sequence[StoredStep]:
        return self.mission.steps

    def check(self, seq: int, data: Mapping[str, Any]) -> Observation:
        return check_observation(self.mission.model, seq, data)

    def decide(self, seq: int, observation: Observation, received_at: float
               ) -> tuple[StoredStep, list[list[float]]]:
        return self.decisions._decide(self.mission, seq, observation, received_at)

    def commit(self, step: StoredStep) -> None:
        pass

    def announce(self, events: EventHub, step: StoredStep) -> None:
        pass


class Decisions:
    """Takes the steps of every mission."""

    def __init__(self, store: MissionStore, settings: Settings, metrics: ServiceMetrics,
                 planning: Planning, replayer: Replayer, lifecycle: Lifecycle, events: EventHub,
                 writing: anyio.CapacityLimiter) -> None:
        self.store = store
        self.settings = settings
        self.metrics = metrics
        self.planning = planning
        self.replayer = replayer
        self.lifecycle = lifecycle
        self.events = events
        self.writing = writing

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

    def flight(self, mission: Mission, drone: int | None) -> Flight:
        """The decisions of drone `drone` (None: the mission's first, as the routes without a
        drone index say); 404 `no_drone` for a drone the mission does not have."""
        if mission.team is None:
            if drone not in (None, 0):
                slot_of(mission, drone)  # raises no_drone
            return SoloFlight(self, mission)
        return TeamFlight(mission, drone or 0, self.planning, self.settings)

    async def step(self, mission: Mission, seq: int, data: Mapping[str, Any],
                   hold_while_preparing: bool = False, drone: int | None = None) -> StoredStep:
        """Handle the observation for decision `seq` (of `drone`, in a team mission); return
        decision `seq` (logged).

        A mission still `preparing` is waited for first: `prepare_wait_s` seconds, then
        503 `preparing`; or, `hold_while_preparing` (the drone's link), until it is ready
        or ends."""
        flight = self.flight(mission, drone)
        if not mission.prepared.is_set():
            await self.wait_prepared(mission, None if hold_while_preparing
                                     else self.settings.prepare_wait_s)
        async with mission.lock:
            if seq < len(flight.steps):
                self.metrics.retries.inc()
                return flight.steps[seq]
            observation = await self._admit(mission, flight, seq, data)
            state_before = mission.state
            # Shielded: once the planner has the observation, the step is finished and
            # logged even if the caller goes away; the drone finds it again by seq.
            with anyio.CancelScope(shield=True):
                step, belief = await self._take(mission, flight, seq, observation)
        self.events.publish(mission, {"type": "step", **step_json(step), "belief": belief})
        if mission.state != state_before:
            self.events.publish(mission, {"type": "state", "state": mission.state,
                                          "reason": mission.end_reason})
        flight.announce(self.events, step)
        return step

    async def _admit(self, mission: Mission, flight: Flight, seq: int,
                     data: Mapping[str, Any]) -> Observation:
        """Under the lock: the observation for the next `seq`, once the planner matches the
        log; else the error to answer (an ended mission, a gap, not ready, bad input)."""
        if mission.ended:
            self.metrics.rejected.inc("ended")
            raise _ended(mission)
        next_seq = len(flight.steps)
        if seq > next_seq:
            self.metrics.rejected.inc("seq_gap")
            raise ApiError(409, "seq_gap", f"seq {seq} is ahead: the next expected seq is "
                           f"{next_seq}", "seq", expected_seq=next_seq)
        self.lifecycle.require_ready()
        try:
            observation = flight.check(seq, data)
        except ApiError as error:
            self.metrics.rejected.inc("ended" if error.status == 409 else "invalid")
            raise
        if not mission.rebuilt.is_set():
            with anyio.move_on_after(self.settings.rebuild_wait_s):
                await mission.rebuilt.wait()
            if not mission.rebuilt.is_set():
                raise ApiError(503, "rebuilding", f"mission {mission.id} is being rebuilt "
                               "from the log after a restart; retry this seq shortly")
            if mission.ended:  # the rebuild failed
                raise _ended(mission)
        return observation

    async def _take(self, mission: Mission, flight: Flight, seq: int, observation: Observation
                    ) -> tuple[StoredStep, list[list[float]]]:
        """Decide, log, and commit the step in memory (shielded, under the lock)."""
        received_at, started = time.time(), time.perf_counter()
        if mission.policy is None or mission.policy_stale:
            try:
                await self.planning.run(self.replayer.rebuild, mission)
            except PolicyUnavailable as error:
                # Its policy file changed or went: end it rather than fly another.
                await self.lifecycle.fail_rebuild(mission, error)
                raise _ended(mission, f": {mission.end_reason}") from None
        self.planning.decisions_in_progress += 1
        try:
            step, belief = await self.planning.run(flight.decide, seq, observation, received_at)
        except ApiError:
            self.metrics.rejected.inc("invalid")
            raise
        except DecisionCancelled:
            if self.planning.stopping.is_set():
                raise ApiError(503, "shutting_down", "the service is shutting down; "
                               "this seq was not decided, send it again after the "
                               "restart", "seq", headers={"Retry-After": "5"}) from None
            raise ApiError(409, "mission_ended", f"mission {mission.id} was aborted "
                           "during this decision", "seq", state="aborted") from None
        finally:
            self.planning.decisions_in_progress -= 1
        # The write holds no planning thread: another mission plans meanwhile.
        await anyio.to_thread.run_sync(self._log_step, mission, step, belief,
                                       limiter=self.writing)
        mission.steps.append(step)
        flight.commit(step)
        mission.belief, mission.belief_seq = belief, step.seq
        mission.state, mission.updated_at = step.state, step.decided_at
        if mission.ended:
            mission.ended_at = step.decided_at
            mission.end_reason = step.stats.get("end_reason")
            mission.policy = None
        self._count(mission, step, time.perf_counter() - started)
        return step, belief

    def _decide(self, mission: Mission, seq: int, observation: Observation, received_at: float
                ) -> tuple[StoredStep, list[list[float]]]:
        """In a planning thread: update the belief and decide. Nothing changes on a ValueError."""
        policy = mission.policy
        try:
            if seq == 0:
                policy.reset(start=effective_start(mission.model, mission.start, observation))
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
            policy, action, stats, reason = self._act(mission, seq, policy)
            if reason is not None:
                state = "failed"
            if stats.get("interrupted"):
                if mission.cancel.is_set() or self.planning.stopping.is_set():
                    # Not a decision: the planner is ahead of the log, rebuild it if needed.
                    mission.policy_stale = True
                    raise DecisionCancelled
                stats["truncated"] = f"stopped at max_decision_s ({self.settings.max_decision_s} s)"
                logger.warning("mission %s: seq %d stopped at max_decision_s after %s "
                               "simulations", mission.id, seq, stats.get("simulations"))
        if reason is not None:
            stats = {**stats, "end_reason": reason}
        effort = effort_through(mission.model, mission.start, mission.effort, mission.steps,
                                seq, observation.to_dict())
        if effort is not None:
            stats = {**stats, **effort.summary()}
        mission.effort = effort
        belief = belief_grid(policy.belief())
        step = StoredStep(seq=seq, observation=observation.to_dict(), action=action, state=state,
                          stats=stats, received_at=received_at, decided_at=time.time())
        return step, belief

    def _act(self, mission: Mission, seq: int, policy: Any
             ) -> tuple[Any, int | None, dict[str, Any], str | None]:
        """The planner's decision: (policy, action, stats, None); on a fault the named
        fallback's, with the fault in the stats; if that fails too, no action and the reason
        the mission fails."""
        try:
            policy.should_stop = self.planning.stop_check(mission)
            decision = policy.act()
            return policy, int(decision.action), json_safe(decision.stats), None
        except Exception as error:
            # A fault must not ground a flight: the named fallback decides from here on.
            logger.exception("mission %s: the planner failed at seq %d; flying the %s "
                             "from here", mission.id, seq, FALLBACK_ALGORITHM)
            fault = f"{type(error).__name__}: {error}"
        try:
            policy = mission.policy = self.planning.fallback_policy(mission, policy)
            decision = policy.act()
            stats = {**json_safe(decision.stats), "fallback": FALLBACK_ALGORITHM,
                     "planner_error": fault}
            return policy, int(decision.action), stats, None
        except Exception as second:
            logger.exception("mission %s: the fallback failed too", mission.id)
            return policy, None, {}, (f"planner error: {fault}; fallback error: "
                                      f"{type(second).__name__}: {second}")

    def _log_step(self, mission: Mission, step: StoredStep, belief: list[list[float]]) -> None:
        """In a writer thread: commit the step (and the end, if it is one) to the log."""
        ended = step.state != "flying"
        try:
            self.store.record_step(mission.id, step, end_reason=step.stats.get("end_reason"),
                                   final_belief=belief if ended else None, belief=belief)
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
