"""What a mission's drone and operator say besides steps: telemetry shown live, the agent's
events (takeover, vehicle_lost, a command's answer) and the operator's commands logged."""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Coroutine
from typing import TYPE_CHECKING, Any

import anyio
import anyio.to_thread

from service.errors import ApiError
from service.events import Channel, EventHub
from service.mission import Mission
from service.store import MissionStore, StoredEvent

if TYPE_CHECKING:
    from service.team import DroneSlot

logger = logging.getLogger(__name__)

# Agent events logged per mission: past it a drone flooding events fills no disk (they are
# still shown live).
MAX_AGENT_EVENTS_LOGGED = 5000


class EventLog:
    """Telemetry frames and operator commands of the missions."""

    def __init__(self, store: MissionStore, events: EventHub, writing: anyio.CapacityLimiter,
                 in_background: Callable[[Coroutine[Any, Any, Any]], None]) -> None:
        self.store = store
        self.events = events
        self.writing = writing
        self.in_background = in_background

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
            self.in_background(self._log_agent_event(mission, mission.telemetry["received_at"],
                                                     event, frame))

    async def _log_agent_event(self, mission: Mission, at: float, event: str,
                               data: dict[str, Any]) -> None:
        # One at a time per mission, in arrival order: written concurrently, two events of
        # one drone could be logged the other way round (the lock is FIFO; tasks start in
        # the order they were made).
        async with mission.events_lock:
            await self._log_event(mission, at, "agent", event, data)

    async def _log_event(self, mission: Mission, at: float, source: str, event: str,
                         data: dict[str, Any]) -> StoredEvent:
        event_id = await anyio.to_thread.run_sync(self.store.record_event, mission.id, at,
                                                  source, event, data, limiter=self.writing)
        stored = StoredEvent(id=event_id, at=at, source=source, event=event, data=data)
        mission.recent_events.append(stored.to_json())
        return stored

    async def command(self, mission: Mission, command: str, by: str,
                      drone: DroneSlot | None = None) -> StoredEvent:
        """An operator's command: logged, forwarded to the drone's link (`drone`: that team
        drone's), shown to the watchers. 409 for an ended mission, 503 `no_link` with no
        drone link to take it (nothing is queued for a drone that is not there)."""
        channel: Channel = mission if drone is None else drone
        if mission.ended:
            raise ApiError(409, "mission_ended", f"mission {mission.id} has ended: "
                           f"{mission.state}; there is nothing to command", state=mission.state)
        if channel.link is None:
            raise ApiError(503, "no_link", f"mission {mission.id}: the drone's link is not "
                           "connected; the command was not sent", "command")
        at = time.time()
        tag = {} if drone is None else {"drone": drone.drone}
        data: dict[str, Any] = {"command": command, "by": by, "forwarded": True, **tag}
        try:
            stored = await self._log_event(mission, at, "operator", "command", data)
        except Exception as error:
            logger.exception("mission %s: cannot log the command %s", mission.id, command)
            raise ApiError(503, "log_unavailable", "the mission log could not be written; "
                           "the command was not sent") from error
        link = channel.link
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
                                      "command": command, "by": by, **tag})
        return stored
