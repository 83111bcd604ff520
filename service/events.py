"""The event hub: a mission's watchers (the page's event websockets) and its drone link.

Every change of a mission (a step, a state, telemetry, the link coming and going) is
published to its watchers' bounded queues; a watcher that cannot keep up is cut off
rather than let memory grow. Frames for the drone go through its link's outbox (one
writer, the link's websocket task); a newer link replaces an older one, which is told to
close. The hub keeps nothing itself: the watchers and the link are the mission's own
(`subscribers`, `link`), so they go with the mission.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Protocol

logger = logging.getLogger(__name__)

LINK_OUTBOX_SIZE = 64


@dataclass(eq=False)
class Subscriber:
    """One watcher of a mission's events (the page's websocket)."""

    queue: asyncio.Queue[dict[str, Any] | None]
    dropped: bool = False


@dataclass(eq=False)
class Link:
    """The drone's websocket: frames to send go through `outbox` (one writer)."""

    outbox: asyncio.Queue[dict[str, Any] | None]
    connected_at: float = field(default_factory=time.time)
    replaced: bool = False


class Channel(Protocol):
    """What the hub needs of a mission (or of one drone of a team mission)."""

    id: str
    subscribers: set[Subscriber]
    link: Link | None

    def open_links(self) -> list[Link]: ...


class EventHub:
    """Publishes missions' events to their watchers and frames to their drone links."""

    def __init__(self, queue_size: int) -> None:
        self.queue_size = queue_size

    def publish(self, mission: Channel, event: dict[str, Any]) -> None:
        event = {**event, "mission_id": mission.id}
        for subscriber in list(mission.subscribers):
            try:
                subscriber.queue.put_nowait(event)
            except asyncio.QueueFull:
                subscriber.dropped = True
                mission.subscribers.discard(subscriber)
                self._end(subscriber)

    @contextmanager
    def subscribe(self, mission: Channel) -> Iterator[Subscriber]:
        subscriber = Subscriber(asyncio.Queue(maxsize=self.queue_size))
        mission.subscribers.add(subscriber)
        try:
            yield subscriber
        finally:
            mission.subscribers.discard(subscriber)

    @contextmanager
    def attach_link(self, mission: Channel, drone: int | None = None) -> Iterator[Link]:
        """Make this the mission's drone link (`drone`: that team drone's); an older one
        still open is told to close."""
        link = Link(asyncio.Queue(maxsize=LINK_OUTBOX_SIZE))
        old = mission.link
        if old is not None:
            old.replaced = True
            self.send(old, None)
        mission.link = link
        tag = {} if drone is None else {"drone": drone}
        self.publish(mission, {"type": "link", "connected": True, **tag})
        try:
            yield link
        finally:
            if mission.link is link:
                mission.link = None
                self.publish(mission, {"type": "link", "connected": False, **tag})

    def tell_link(self, mission: Channel, frame: dict[str, Any]) -> None:
        """A frame for the mission's drone (every drone of a team), if one is connected."""
        for link in mission.open_links():
            self.send(link, frame)

    @staticmethod
    def send(link: Link, frame: dict[str, Any] | None) -> bool:
        """A frame for this link (None: close it); False when its outbox is full (dropped)."""
        try:
            link.outbox.put_nowait(frame)
        except asyncio.QueueFull:
            logger.warning("drone link outbox full; frame dropped")
            return False
        return True

    def close(self, missions: Iterable[Channel]) -> None:
        """End every watcher and link (the service is stopping)."""
        for mission in missions:
            for subscriber in list(mission.subscribers):
                self._end(subscriber)
            for link in mission.open_links():
                self.send(link, None)

    @staticmethod
    def _end(subscriber: Subscriber) -> None:
        """Make `None` (the end) the next thing the watcher reads, even on a full queue."""
        try:
            subscriber.queue.put_nowait(None)
        except asyncio.QueueFull:
            subscriber.queue.get_nowait()
            subscriber.queue.put_nowait(None)
