"""A team mission: k drones over one belief (`docs/team-search.md`), flown by the service.

Each drone has its own token, its own steps (`seq` from 0, de-duplicated per drone), its
own link and its own state; the mission has one planner (`planner.team_policy.TeamPolicy`)
that every drone's report updates in the order the reports arrive, and that decides each
drone's next action from all of them. A drone's step goes through the single drone's
machinery (`service.decisions`: the mission's lock, the shielded critical section, the
writer thread, the rebuild): `TeamFlight` is what differs, the update and the decision.

The log keeps every drone's steps in arrival order (`steps.drone`, `steps.arrival`) and the
drones' ends that are not steps (`drone_ends`: stopped by the operator, landed); a rebuild
replays both in that order, so the belief, the cells and the reservations are the ones the
live planner had.

A drone's states: `flying`; `stopped` (the operator stopped it: its next decision is done,
no action); `exhausted` (its `max_steps` reached: done); `landed` (the agent reported it
landed or returning: its cell and reservation are freed). A stopped, exhausted or lost
drone keeps its last cell reserved until it reports a new one or lands. The mission is
`found` when any drone reports the target, `exhausted` when no drone flies any more.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Coroutine, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import anyio
import anyio.to_thread

from planner.config import LOOK, TEAM_ALGORITHMS, ModelConfig, Observation, default_start
from planner.search_effort import TeamSearchEffort
from planner.team import Cell, intended_cell
from service.errors import ApiError, from_value_error, invalid
from service.events import EventHub, Link, Subscriber
from service.mission import Mission, belief_grid, json_safe
from service.observations import check_observation
from service.planning import DecisionCancelled
from service.schemas import DEFAULT_TEAM_ALGORITHM, MissionCreate
from service.store import MissionStore, StoredDroneEnd, StoredStep

if TYPE_CHECKING:
    from service.config import Settings
    from service.planning import Planning
    from service.replay import Replayer

logger = logging.getLogger(__name__)

DRONE_STATES = ("flying", "stopped", "exhausted", "landed")
# What a drone does when the team planner faults: it looks where it is.
FALLBACK_LOOK = "look"
EVERY_DRONE_DONE = "every drone has reached max_steps, been stopped or landed"
# Agent events that take a drone off the grid (docs/agent.md): its cell is freed.
LANDING_END_ACTIONS = ("land", "return")


# ---------------------------------------------------------------------------- state


@dataclass(eq=False)
class DroneSlot:
    """One drone of a team mission: its steps by seq, its state and its link. A `Channel` of
    the event hub: its link frames go to the mission's watchers (`subscribers` is the
    mission's own set)."""

    id: str
    drone: int
    subscribers: set[Subscriber]
    steps: list[StoredStep] = field(default_factory=list)
    state: str = "flying"
    reason: str | None = None
    link: Link | None = None
    telemetry: dict[str, Any] | None = None

    def open_links(self) -> list[Link]:
        return [self.link] if self.link is not None else []

    @property
    def next_seq(self) -> int:
        return len(self.steps)

    @property
    def done(self) -> bool:
        """Its done decision given (or landed): no more steps from it."""
        return self.state == "landed" or bool(self.steps and self.steps[-1].action is None)


@dataclass
class TeamState:
    """A team mission's drones: their starts, token digests, slots and logged ends."""

    starts: list[Cell]
    token_sha256: list[str]
    slots: list[DroneSlot]
    ends: list[StoredDroneEnd] = field(default_factory=list)

    @property
    def drones(self) -> int:
        return len(self.slots)


def team_state(mission: Mission, ends: list[StoredDroneEnd] | None = None) -> TeamState:
    """The team of a mission from its config and its steps (as logged, or none yet); a
    malformed `team` block raises `KeyError`, `TypeError` or `ValueError`."""
    block = mission.config["team"]
    starts = [(int(c["x"]), int(c["y"]), int(c["z"])) for c in block["starts"]]
    digests = [str(d) for d in block["token_sha256"]]
    if len(starts) != int(block["drones"]) or len(digests) != len(starts):
        raise ValueError("team: one start and one token per drone")
    team = TeamState(starts=starts, token_sha256=digests, slots=[
        DroneSlot(id=mission.id, drone=i, subscribers=mission.subscribers)
        for i in range(len(starts))])
    for step in mission.steps:
        if step.drone is None or not 0 <= step.drone < team.drones:
            raise ValueError(f"team: a step of drone {step.drone!r}")
        slot = team.slots[step.drone]
        slot.steps.append(step)
        if "drone_state" in step.stats:
            slot.state, slot.reason = step.stats["drone_state"], step.stats.get("drone_reason")
    for end in ends or []:
        team.ends.append(end)
        slot = team.slots[end.drone]
        if end.state == "landed" or slot.state == "flying":
            slot.state, slot.reason = end.state, end.reason
    return team


def slot_of(mission: Mission, drone: int) -> DroneSlot:
    """The team drone, or 404 `no_drone`."""
    team = mission.team
    count = 1 if team is None else team.drones
    if not 0 <= drone < count:
        raise ApiError(404, "no_drone", f"mission {mission.id} has no drone {drone} (its "
                       f"drones are 0 to {count - 1})", "drone", drones=count)
    assert team is not None
    return team.slots[drone]


def token_drone(mission: Mission, digest_matches: Callable[[str], bool]) -> int | None:
    """The team drone whose token digest matches, or None."""
    if mission.team is None:
        return None
    for i, digest in enumerate(mission.team.token_sha256):
        if digest_matches(digest):
            return i
    return None


# ---------------------------------------------------------------------------- create


def check_algorithm(planner_data: dict[str, Any], team: bool) -> None:
    """A team's default algorithm, and 422 `planner.algorithm` for a team's algorithm
    without a team or a single drone's with one."""
    if team:
        algorithm = planner_data.setdefault("algorithm", DEFAULT_TEAM_ALGORITHM)
        if algorithm not in TEAM_ALGORITHMS:
            raise invalid(f"planner.algorithm: a team flies {' or '.join(TEAM_ALGORITHMS)}, "
                          f"not {algorithm!r}", "planner.algorithm")
    elif planner_data.get("algorithm") in TEAM_ALGORITHMS:
        raise invalid(f"planner.algorithm: {planner_data['algorithm']} flies a team of "
                      "drones: give `team`", "planner.algorithm")


def team_block(body: MissionCreate, model: ModelConfig) -> dict[str, Any]:
    """The `team` record of a mission's config (its starts resolved), or 422 naming the field."""
    team = body.team
    assert team is not None
    if model.variant != "field":
        raise invalid("team: a team flies the field variant only", "team")
    k = team.drones
    if team.starts is None:
        centre = default_start(model)
        start = {"x": centre.x, "y": centre.y, "z": centre.z,
                 **(body.start.model_dump(exclude_none=True) if body.start is not None else {})}
        if start["z"] - (k - 1) < 1:
            raise invalid(f"team.starts: {k} drones stacked over the start cell from level "
                          f"{start['z']} need {k} levels; give each drone's start", "team.starts")
        starts = [(start["x"], start["y"], start["z"] - i) for i in range(k)]
    else:
        if body.start is not None:
            raise invalid("start: give either start or team.starts, not both", "start")
        if len(team.starts) != k:
            raise invalid(f"team.starts: {len(team.starts)} starts for {k} drones",
                          "team.starts")
        starts = []
        bounds = {"x": (0, model.n - 1), "y": (0, model.n - 1), "z": (1, model.n_levels)}
        for i, given in enumerate(team.starts):
            cell = (given.x, given.y, given.z)
            for name, value in zip("xyz", cell, strict=True):
                low, high = bounds[name]
                if not low <= value <= high:
                    raise invalid(f"team.starts[{i}]: {name} = {value} is outside [{low}, "
                                  f"{high}]", f"team.starts[{i}]")
            if cell in starts:
                raise invalid(f"team.starts[{i}]: drone {i} starts in the cell of drone "
                              f"{starts.index(cell)}, {list(cell)}: two drones never share a "
                              "cell and level", f"team.starts[{i}]")
            starts.append(cell)
    return {"drones": k, "starts": [{"x": x, "y": y, "z": z} for x, y, z in starts]}


def public_block(block: Mapping[str, Any]) -> dict[str, Any]:
    """The `team` record as the API shows it (the token digests stay in the log)."""
    return {k: v for k, v in block.items() if k != "token_sha256"}


# ---------------------------------------------------------------------------- steps


def check_team_start(drone: int, start: Cell, observation: Observation) -> None:
    """Drone `drone`'s report at seq 0: its start cell, or 422."""
    if observation.detection is not None:
        raise invalid("observation.detection: there is no detection at the start (seq 0)",
                      "observation.detection")
    for name, expected in zip("xyz", start, strict=True):
        value = getattr(observation, name)
        if value is not None and value != expected and not observation.found:
            raise invalid(f"observation.{name}: drone {drone} reports {value} at the start, "
                          f"the mission was created with team.starts[{drone}].{name} = "
                          f"{expected}", f"observation.{name}")


def team_effort(mission: Mission, drone: int, seq: int, observation: Mapping[str, Any],
                action: int | None) -> TeamSearchEffort:
    """The team's search effort after this report and the action decided after it
    (`planner.search_effort.TeamSearchEffort`, as the search summary counts it): the
    mission's own if it is at this arrival, else rebuilt from the logged steps."""
    team = mission.team
    assert team is not None
    effort = mission.effort
    if not isinstance(effort, TeamSearchEffort) or effort.reports != len(mission.steps):
        effort = TeamSearchEffort(mission.model, team.starts)
        for step in mission.steps:
            assert step.drone is not None
            effort.report(step.drone, step.seq, step.observation, step.action)
    effort.report(drone, seq, observation, action)
    return effort


class TeamFlight:
    """One drone's decisions in a team mission, for `service.decisions.Decisions`: its steps,
    the checks of its report, and the update and decision (in a planning thread)."""

    def __init__(self, mission: Mission, drone: int, planning: Planning,
                 settings: Settings) -> None:
        self.mission = mission
        self.drone = drone
        self.slot = slot_of(mission, drone)
        self.planning = planning
        self.settings = settings

    @property
    def steps(self) -> list[StoredStep]:
        return self.slot.steps

    def check(self, seq: int, data: Mapping[str, Any]) -> Observation:
        slot = self.slot
        if slot.done:
            raise ApiError(409, "drone_ended", f"drone {self.drone} of mission "
                           f"{self.mission.id} is done: {slot.state}"
                           + (f" ({slot.reason})" if slot.reason else ""), "drone",
                           drone=self.drone, drone_state=slot.state)
        return check_observation(self.mission.model, seq, data)

    def decide(self, seq: int, observation: Observation, received_at: float
               ) -> tuple[StoredStep, list[list[float]]]:
        """In a planning thread: fold the report in and decide. Nothing changes on a 422."""
        mission, drone, slot = self.mission, self.drone, self.slot
        team = mission.team
        assert team is not None
        policy = mission.policy
        try:
            if seq == 0:
                check_team_start(drone, team.starts[drone], observation)
                if observation.found:
                    policy.update(drone, "look", observation)
            else:
                previous = slot.steps[seq - 1]
                assert previous.action is not None
                policy.update(drone, previous.action, observation)
        except ValueError as error:
            raise from_value_error(error, "observation") from None
        except ApiError:
            raise
        except Exception:
            mission.policy_stale = True  # its state is unknown: rebuild from the log
            raise
        state, action, stats, reason = "flying", None, {}, None
        if observation.found or policy.done:
            state, reason = "found", f"drone {drone} reported the target found"
        elif slot.state == "stopped":
            stats = {"drone_state": "stopped", "drone_reason": slot.reason}
        elif seq >= mission.model.max_steps:
            stats = {"drone_state": "exhausted",
                     "drone_reason": f"max_steps ({mission.model.max_steps}) reached"}
            if all(s.state != "flying" for s in team.slots if s is not slot):
                state, reason = "exhausted", EVERY_DRONE_DONE
        else:
            try:
                policy.should_stop = self.planning.stop_check(mission)
                decision = policy.act(drone)
                action, stats = int(decision.action), json_safe(decision.stats)
            except Exception as error:
                # A fault must not ground a flight: the drone looks where it is (always
                # legal, its own cell is nobody's reservation), and the next step rebuilds
                # the planner from the log, which skips this decision's search.
                logger.exception("mission %s: the team planner failed for drone %d at seq %d;"
                                 " it looks where it is", mission.id, drone, seq)
                mission.policy_stale = True
                action = LOOK
                stats = {"fallback": FALLBACK_LOOK,
                         "planner_error": f"{type(error).__name__}: {error}"}
            if mission.cancel.is_set() or self.planning.stopping.is_set():
                mission.policy_stale = True  # not a decision: the planner is ahead of the log
                raise DecisionCancelled
        if "reserved" not in stats:  # a decision without an action: what it would avoid
            stats = {**stats, "reserved": policy.others(drone)}
        if reason is not None:
            stats = {**stats, "end_reason": reason}
        mission.effort = team_effort(mission, drone, seq, observation.to_dict(), action)
        stats = {**stats, **mission.effort.summary()}
        belief = belief_grid(policy.belief())
        step = StoredStep(seq=seq, observation=observation.to_dict(), action=action, state=state,
                          stats=stats, received_at=received_at, decided_at=time.time(),
                          drone=drone)
        return step, belief

    def commit(self, step: StoredStep) -> None:
        """In memory, once logged: the drone's own record."""
        self.slot.steps.append(step)
        if "drone_state" in step.stats:
            self.slot.state = step.stats["drone_state"]
            self.slot.reason = step.stats.get("drone_reason")

    def announce(self, events: EventHub, step: StoredStep) -> None:
        """After the step: a mission it ended is `done` for the other drones' links too."""
        if self.mission.ended:
            for slot in self.mission.team.slots if self.mission.team else []:
                if slot is not self.slot:
                    events.tell_link(slot, {"type": "done", "state": self.mission.state,
                                            "reason": self.mission.end_reason,
                                            "drone": slot.drone})


# ---------------------------------------------------------------------------- replay


def rebuild_team(replayer: Replayer, mission: Mission) -> None:
    """In a planning thread: the live service's calls, in arrival order, through a new team
    planner: every drone's steps and every landing where it happened."""
    planning = replayer.planning
    team = mission.team
    assert team is not None
    started = time.perf_counter()
    policy, _record = planning.make_policy(mission.model, mission.planner, mission.start,
                                           team=mission.config["team"])
    landings = sorted((end.after, end.drone) for end in team.ends if end.state == "landed")
    previous: dict[int, StoredStep] = {}
    mismatches = 0
    landed = 0

    def land_until(arrival: int) -> None:
        nonlocal landed
        while landed < len(landings) and landings[landed][0] <= arrival:
            policy.release(landings[landed][1])
            landed += 1

    for arrival, step in enumerate(mission.steps):
        land_until(arrival)
        drone = step.drone
        assert drone is not None
        observation = Observation.from_dict(step.observation)
        if step.seq > 0:
            before = previous[drone]
            assert before.action is not None
            policy.update(drone, before.action, observation)
        elif observation.found:
            policy.update(drone, "look", observation)
        previous[drone] = step
        if step.action is None or step.stats.get("fallback") == FALLBACK_LOOK:
            continue  # no search decided it
        policy.should_stop = planning.stop_check(mission)
        decision = policy.act(drone)
        if planning.stopping.is_set():
            raise DecisionCancelled
        if decision.action != step.action:
            mismatches += 1
            replayer.metrics.replay_mismatches.inc()
    land_until(len(mission.steps))
    mission.policy = policy
    mission.belief = belief_grid(policy.belief())
    mission.belief_seq = mission.last_step.seq if mission.steps else None
    mission.policy_stale = False
    level = logging.WARNING if mismatches and mission.planner.time_ms is None else logging.INFO
    logger.log(level, "mission %s: team of %d rebuilt from %d steps in %.2f s (%d decisions "
               "differ%s)", mission.id, team.drones, len(mission.steps),
               time.perf_counter() - started, mismatches,
               "; time budget" if mission.planner.time_ms is not None else "")


# ---------------------------------------------------------------------------- views


def drone_summaries(mission: Mission) -> list[dict[str, Any]]:
    """Each drone's state, cell and reservation: the planner's, or (no planner: ended or
    not rebuilt yet) what its last report and decision say."""
    team = mission.team
    assert team is not None
    policy = mission.policy if not mission.policy_stale else None
    out = []
    for slot in team.slots:
        i = slot.drone
        if policy is not None:
            cell, reserved = policy.cells[i], policy.reservations[i]
        else:
            cell, reserved = team.starts[i], None
            last = slot.steps[-1] if slot.steps else None
            if last is not None:
                reported = tuple(last.observation.get(k) for k in ("x", "y", "z"))
                if all(isinstance(v, int) for v in reported):
                    cell = reported  # type: ignore[assignment]
                if last.action is not None and slot.state != "landed":
                    reserved = intended_cell(mission.model.n, mission.model.n_levels, cell,
                                             last.action)
            if slot.state == "landed":
                cell = None
        if cell is None:  # landed: where it was last
            last_cell = next((tuple(s.observation[k] for k in ("x", "y", "z"))
                              for s in reversed(slot.steps)
                              if all(k in s.observation for k in ("x", "y", "z"))), None)
            cell = last_cell or team.starts[i]
        out.append({"drone": i, "state": slot.state, "next_seq": slot.next_seq,
                    "cell": list(cell), "reserved": list(reserved) if reserved else None,
                    "link": slot.link is not None})
    return out


# ---------------------------------------------------------------------------- drone ends


def is_landing(frame: Mapping[str, Any]) -> bool:
    """A telemetry frame saying the drone has left the grid: an agent event `landed`, or its
    `end` with `end_action` land or return."""
    event = frame.get("event")
    return event == "landed" or (event == "end"
                                 and frame.get("end_action") in LANDING_END_ACTIONS)


class TeamDrones:
    """The operator's stop of one drone, and a drone's landing: logged, then applied."""

    def __init__(self, store: MissionStore, events: EventHub, planning: Planning,
                 writing: anyio.CapacityLimiter,
                 in_background: Callable[[Coroutine[Any, Any, Any]], None]) -> None:
        self.store = store
        self.events = events
        self.planning = planning
        self.writing = writing
        self.in_background = in_background

    async def stop(self, mission: Mission, drone: int,
                   reason: str = "stopped by the operator") -> None:
        """Stop drone `drone`: its next decision is done; the others fly on. Its cell stays
        reserved until it reports a new one or lands. Stopping it twice is harmless."""
        slot = slot_of(mission, drone)
        async with mission.lock:
            if mission.ended:
                raise ApiError(409, "mission_ended", f"mission {mission.id} has already ended: "
                               f"{mission.state}", state=mission.state)
            if slot.state == "stopped":
                return
            if slot.state != "flying":
                raise ApiError(409, "drone_ended", f"drone {drone} of mission {mission.id} is "
                               f"{slot.state}", "drone", drone=drone, drone_state=slot.state)
            await self._end(mission, slot, "stopped", reason)
        self._announce(mission, slot)

    def observe(self, mission: Mission, drone: int, frame: Mapping[str, Any]) -> None:
        """A telemetry frame from a team drone's link: a landing frees its cell."""
        if is_landing(frame):
            reason = f"the agent reported {frame.get('event')}" + (
                f" ({frame['end_action']})" if frame.get("end_action") else "")
            self.in_background(self.land(mission, drone, reason))

    async def land(self, mission: Mission, drone: int, reason: str) -> None:
        """Drone `drone` has landed: its cell and reservation are freed, in the log first."""
        slot = slot_of(mission, drone)
        async with mission.lock:
            if mission.ended or slot.state == "landed":
                return
            await self._end(mission, slot, "landed", reason)
            policy = mission.policy
            if policy is not None and not mission.policy_stale:
                try:
                    policy.release(drone)
                except Exception:
                    logger.exception("mission %s: cannot release drone %d; rebuilding",
                                     mission.id, drone)
                    mission.policy_stale = True
        logger.info("mission %s: drone %d landed (%s)", mission.id, drone, reason)
        self._announce(mission, slot)

    async def _end(self, mission: Mission, slot: DroneSlot, state: str, reason: str) -> None:
        """Under the lock: log the drone's end (and the mission's, when no drone flies
        any more), then apply it in memory."""
        team = mission.team
        assert team is not None
        last = all(s.state != "flying" for s in team.slots if s is not slot)
        mission_end = ("exhausted", EVERY_DRONE_DONE) if last else None
        now = time.time()
        stored = await anyio.to_thread.run_sync(
            lambda: self.store.record_drone_end(mission.id, slot.drone, state, now, reason,
                                                mission_end, mission.belief),
            limiter=self.writing)
        team.ends.append(stored)
        slot.state, slot.reason = state, reason
        if mission_end is not None:
            mission.mark_ended(*mission_end, now)
            mission.policy = None
            mission.prepared.set()

    def _announce(self, mission: Mission, slot: DroneSlot) -> None:
        self.events.publish(mission, {"type": "drone", "drone": slot.drone,
                                      "state": slot.state, "reason": slot.reason})
        if mission.ended:
            self.events.publish(mission, {"type": "state", "state": mission.state,
                                          "reason": mission.end_reason})
            self.events.tell_link(mission, {"type": "done", "state": mission.state,
                                            "reason": mission.end_reason})
