"""The drone's link to the service: `GET /api/v1/missions/{id}/link`, a websocket.

A drone of a team mission (`drone` given) has its own link,
`/api/v1/missions/{id}/drones/{drone}/link`; without `drone` the single-drone
path is used, which is drone 0's on a team mission and the only one an older
service knows.

The agent sends `{"type": "observation", "seq": k, "observation": {...}}` and
waits for the decision with the same `seq`: `{"type": "action", "seq": k,
"action": "down", ...}`; the service ends a mission with `{"type": "done",
"state": ...}` (or an action of `null`), at any time when the operator aborts.

What this client guarantees, so that no step is lost or doubled:
- it reconnects by itself, with exponential backoff (`backoff_initial_s`
  doubling up to `backoff_max_s`), for as long as it runs;
- the observation still unanswered is sent again, with its `seq`, on every
  reconnect (the service answers a repeated `seq` with the same decision and
  changes nothing);
- an answer whose `seq` is not the one awaited (a late duplicate) is dropped;
- while unanswered it is also resent every `resend_interval_s` on a live link;
- a handshake refused with 401, 403 or 404 (or a close with a policy code) is
  final: `rejected` says why, and waiting stops.

The service may also send the operator's commands, `{"type": "command",
"command": "hold" | "resume" | "return" | "land" | "release", "by": WHO, "id": ...}`:
they are queued on `commands` (the agent answers each with a `command` event in a
telemetry frame, `docs/agent.md`); when the queue is full a command is dropped
with a warning, never blocking the reader.

Telemetry frames are best effort: dropped while disconnected, never queued.
The token goes in the query (`token=...`, what the contract lets browsers do)
or, with `token_in="header"`, as `Authorization: Bearer ...`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import urllib.parse
from typing import Any

from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus, InvalidURI

from drone_agent.team import check_drone

logger = logging.getLogger(__name__)

# Close codes after which retrying cannot help: policy violation, and the 4xxx
# codes services use for HTTP-like refusals (4401, 4403, 4404), and 4409: another
# link for this mission has replaced this one.
_FINAL_CLOSE_CODES = {1008, 4001, 4003, 4004, 4401, 4403, 4404, 4409}


class LinkRejected(RuntimeError):
    """The service refused this agent for good (bad token, unknown mission)."""


def link_url(service_url: str, mission_id: str, token: str | None = None, drone: int | None = None) -> str:
    """The websocket address of a mission's drone link, from the service's http(s) address:
    drone `drone`'s link of a team mission, or the single-drone link when `drone` is None."""
    parts = urllib.parse.urlsplit(service_url.rstrip("/"))
    if parts.scheme not in ("http", "https", "ws", "wss") or not parts.netloc:
        raise ValueError(f"service: {service_url!r} is not an http(s):// or ws(s):// address")
    scheme = {"http": "ws", "https": "wss"}.get(parts.scheme, parts.scheme)
    path = f"{parts.path}/api/v1/missions/{urllib.parse.quote(str(mission_id), safe='')}"
    drone = check_drone(drone)
    path += "/link" if drone is None else f"/drones/{drone}/link"
    query = urllib.parse.urlencode({"token": token}) if token else ""
    return urllib.parse.urlunsplit((scheme, parts.netloc, path, query, ""))


class LinkClient:
    """One mission's link (one drone's, with `drone`). Run `run()` as a task; use
    `exchange()` for each step."""

    def __init__(
        self,
        service_url: str,
        mission_id: str,
        token: str,
        *,
        token_in: str = "query",
        drone: int | None = None,
        backoff_initial_s: float = 0.2,
        backoff_max_s: float = 5.0,
        open_timeout_s: float = 5.0,
        ping_interval_s: float | None = 5.0,
        ping_timeout_s: float | None = 5.0,
        resend_interval_s: float = 2.0,
    ) -> None:
        if token_in not in ("query", "header"):
            raise ValueError(f"token_in: {token_in!r} is not 'query' or 'header'")
        self.drone = check_drone(drone)
        self.url = link_url(service_url, mission_id, token if token_in == "query" else None, self.drone)
        self.headers = {"Authorization": f"Bearer {token}"} if token_in == "header" else {}
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.open_timeout_s = open_timeout_s
        self.ping_interval_s = ping_interval_s
        self.ping_timeout_s = ping_timeout_s
        self.resend_interval_s = resend_interval_s
        self.hello: dict[str, Any] | None = None  # the service's greeting on the last connect
        # The mission's state as the service last said it (hello, status frames): a mission
        # `preparing` (its offline vectors solving) answers no step yet.
        self.mission_state: str | None = None
        self.state_changed = asyncio.Event()
        self.greeted = asyncio.Event()
        self.connected = asyncio.Event()
        self.ended = asyncio.Event()  # a `done` frame arrived (found, aborted, ...)
        self.end_frame: dict[str, Any] | None = None
        self.rejected: LinkRejected | None = None
        self.connects = 0
        self.observations_sent = 0  # frames written, resends included
        self.duplicates_dropped = 0
        self.errors: list[dict[str, Any]] = []
        self.commands: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=20)
        self._ws: ClientConnection | None = None
        self._pending: tuple[int, str, asyncio.Future[dict[str, Any]]] | None = None

    # -- the connection loop -------------------------------------------------------------

    async def run(self) -> None:
        """Connect, read frames, reconnect on loss; returns only when rejected for good."""
        backoff = self.backoff_initial_s
        while True:
            try:
                async with connect(
                    self.url,
                    additional_headers=self.headers,
                    open_timeout=self.open_timeout_s,
                    ping_interval=self.ping_interval_s,
                    ping_timeout=self.ping_timeout_s,
                    max_size=2**22,
                ) as ws:
                    self._ws = ws
                    self.connects += 1
                    self.connected.set()
                    backoff = self.backoff_initial_s
                    logger.info("link: connected to %s (connection %d)", self._redacted(), self.connects)
                    try:
                        await self._resend_pending(ws)
                        async for message in ws:
                            self._on_frame(message)
                    except asyncio.CancelledError:
                        # The agent is done: say goodbye properly rather than drop the socket.
                        with contextlib.suppress(ConnectionClosed, TimeoutError, OSError):
                            async with asyncio.timeout(1.0):
                                await ws.close(1000, "agent finished")
                        raise
            except InvalidStatus as error:
                status = error.response.status_code
                if status in (401, 403, 404):
                    self._reject(f"the service refused the link with HTTP {status}")
                    return
                logger.warning("link: handshake refused with HTTP %d; retrying in %.1f s", status, backoff)
            except InvalidURI as error:
                self._reject(f"bad link address: {error}")
                return
            except ConnectionClosed as error:
                code = error.rcvd.code if error.rcvd is not None else None
                if code in _FINAL_CLOSE_CODES:
                    reason = error.rcvd.reason if error.rcvd is not None else ""
                    self._reject(f"the service closed the link with code {code} {reason}".strip())
                    return
                logger.warning("link: connection closed (%s); reconnecting in %.1f s", code, backoff)
            except (OSError, TimeoutError, InvalidHandshake) as error:
                logger.warning("link: cannot connect (%s); retrying in %.1f s", error or type(error).__name__, backoff)
            finally:
                self._ws = None
                self.connected.clear()
            await asyncio.sleep(backoff)
            backoff = min(self.backoff_max_s, backoff * 2)

    def _redacted(self) -> str:
        return self.url.split("?", 1)[0]

    def _reject(self, reason: str) -> None:
        logger.error("link: %s", reason)
        self.rejected = LinkRejected(reason)
        if self._pending is not None and not self._pending[2].done():
            self._pending[2].set_exception(self.rejected)

    async def _resend_pending(self, ws: ClientConnection) -> None:
        if self._pending is not None and not self._pending[2].done():
            seq, text, _ = self._pending
            logger.info("link: resending observation seq %d", seq)
            await ws.send(text)
            self.observations_sent += 1

    def _on_frame(self, message: str | bytes) -> None:
        try:
            frame = json.loads(message)
        except (json.JSONDecodeError, UnicodeDecodeError):
            logger.warning("link: dropped a frame that is not JSON: %.80r", message)
            return
        if not isinstance(frame, dict):
            logger.warning("link: dropped a frame that is not an object: %.80r", frame)
            return
        kind = frame.get("type")
        pending = self._pending
        if kind == "action":
            seq = frame.get("seq")
            if pending is None or seq != pending[0] or pending[2].done():
                self.duplicates_dropped += 1
                logger.debug("link: dropped action seq %r (awaiting %r)", seq, pending and pending[0])
                return
            pending[2].set_result(frame)
            if frame.get("action") is None:
                self._end(frame)
        elif kind == "done":
            self._end(frame)
            if pending is not None and not pending[2].done():
                pending[2].set_result(frame)
        elif kind == "error":
            self.errors.append(frame)
            if frame.get("code") == "mission_ended":
                # What a team's other drones hear once one has found the target: no fault.
                logger.info("link: the mission has ended (%s); a done frame follows", frame.get("state"))
                return
            logger.warning("link: the service reports an error: %s", frame)
            if frame.get("status") == 429:
                return  # busy: the periodic resend retries
            seq = frame.get("seq")
            if pending is not None and not pending[2].done() and seq == pending[0]:
                pending[2].set_result(frame)
        elif kind == "command":
            try:
                self.commands.put_nowait(frame)
            except asyncio.QueueFull:
                logger.warning("link: dropped an operator command, the queue is full: %.120r", frame)
        elif kind == "hello":
            self.hello = frame
            self._set_state(frame.get("state"))
            self.greeted.set()
        elif kind == "status":
            self._set_state(frame.get("state"))
        else:
            logger.debug("link: ignored frame of type %r", kind)

    def _set_state(self, state: Any) -> None:
        if isinstance(state, str):
            self.mission_state = state
            self.state_changed.set()

    def _end(self, frame: dict[str, Any]) -> None:
        self._set_state(frame.get("state"))
        if self.end_frame is None:
            self.end_frame = frame
            logger.info("link: the mission has ended: %s", frame.get("state"))
        self.ended.set()

    # -- what the agent calls -------------------------------------------------------------

    async def wait_connected(self, timeout_s: float) -> None:
        """Return once connected; `LinkRejected` or `TimeoutError` otherwise."""
        async with asyncio.timeout(timeout_s):
            while not self.connected.is_set():
                if self.rejected is not None:
                    raise self.rejected
                try:
                    async with asyncio.timeout(0.1):  # wake up to look at `rejected`
                        await self.connected.wait()
                except TimeoutError:
                    pass
        if self.rejected is not None:
            raise self.rejected

    async def wait_prepared(self, timeout_s: float) -> None:
        """Return once the mission is no longer `preparing` (or has ended); `TimeoutError`
        when it still is after `timeout_s`. Call it once connected: the hello says the state."""
        async with asyncio.timeout(timeout_s):
            while self.mission_state == "preparing" and not self.ended.is_set():
                self.state_changed.clear()
                if self.mission_state != "preparing":
                    break
                await self.state_changed.wait()

    async def exchange(self, seq: int, observation: dict[str, Any]) -> dict[str, Any]:
        """Send observation `seq` (again, if it was sent before) and wait for its answer frame.

        The answer is the `action` frame of that seq, a `done` frame, or an `error`
        frame. No timeout here: the caller bounds the wait, and may call again with
        the same seq, which resends it. Raises `LinkRejected` when refused for good.
        """
        if self.rejected is not None:
            raise self.rejected
        loop = asyncio.get_running_loop()
        text = json.dumps({"type": "observation", "seq": seq, "observation": observation})
        future: asyncio.Future[dict[str, Any]] = loop.create_future()
        self._pending = (seq, text, future)
        try:
            while True:
                ws = self._ws
                if ws is not None:
                    try:
                        await ws.send(text)
                        self.observations_sent += 1
                    except ConnectionClosed:
                        pass  # the reconnect sends it again
                try:
                    # Resend now and then on a live link too: a frame may be dropped
                    # (the service says 429 when busy); the service de-duplicates by seq.
                    async with asyncio.timeout(self.resend_interval_s):
                        return await asyncio.shield(future)
                except TimeoutError:
                    logger.info("link: no answer to observation %d yet; sending it again", seq)
        finally:
            if self._pending is not None and self._pending[2] is future:
                self._pending = None

    async def send_telemetry(self, frame: dict[str, Any], timeout_s: float = 1.0) -> bool:
        """Send a telemetry frame if connected; False when it was dropped."""
        ws = self._ws
        if ws is None:
            return False
        try:
            async with asyncio.timeout(timeout_s):
                await ws.send(json.dumps({"type": "telemetry", **frame}))
            return True
        except (ConnectionClosed, TimeoutError, OSError):
            return False
