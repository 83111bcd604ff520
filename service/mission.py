"""A mission in memory, and the JSON shapes of its steps.

`steps` mirrors the log; `policy` (the planner's interface) exists while the mission is
active. Each mission has one asyncio lock: a step, a rebuild and an abort take it.
"""

from __future__ import annotations

import asyncio
import math
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from planner.config import ACTION_NAMES, ModelConfig, PlannerConfig
from service.events import Link, Subscriber
from service.store import StoredStep

if TYPE_CHECKING:
    import numpy as np

    from service.team import TeamState

# `preparing`: created, its offline vectors solving in the worker (service.solves); steps wait.
ACTIVE_STATES = ("preparing", "ready", "flying")
END_STATES = ("found", "aborted", "failed", "exhausted")
ALL_STATES = ACTIVE_STATES + END_STATES
# Events of a mission kept in memory for the page's snapshot (the log keeps them all).
RECENT_EVENTS = 50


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
    # planner.search_effort.SearchEffort of a field mission, through `belief_seq`.
    effort: Any = None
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
    # Agent events are written one at a time, in the order they came (service.event_log).
    events_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    # A team mission's drones (service.team): their steps, states and links. `steps` above
    # holds every drone's steps in arrival order, as the log does.
    team: TeamState | None = None

    def open_links(self) -> list[Link]:
        """The drone links open: the mission's, or each of its team's drones'."""
        links = [self.link] if self.link is not None else []
        if self.team is not None:
            links += [slot.link for slot in self.team.slots if slot.link is not None]
        return links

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

    def mark_ended(self, state: str, reason: str | None, at: float) -> None:
        """The mission's end in memory (its caller writes it to the log first)."""
        self.state, self.ended_at, self.end_reason, self.updated_at = state, at, reason, at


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


def decision_json(step: StoredStep) -> dict[str, Any]:
    """The contract's answer to a step: decision `seq`; a team drone's also names the drone
    and the cells it must not move into (the other drones' cells and reservations)."""
    head: dict[str, Any] = {"seq": step.seq}
    if step.drone is not None:
        head["drone"] = step.drone
    decision = {
        **head,
        "action": ACTION_NAMES[step.action] if step.action is not None else None,
        "action_index": step.action,
        "state": step.state,
        "stats": step.stats,
    }
    if step.drone is not None:
        decision["reserved"] = step.stats.get("reserved", [])
    return decision


def step_json(step: StoredStep) -> dict[str, Any]:
    return {**decision_json(step), "observation": step.observation,
            "received_at": step.received_at, "decided_at": step.decided_at}
