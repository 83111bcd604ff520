"""Operator commands in the manager on its own: a jammed link, a log that refuses the write,
and the cap on the agent's events kept in the log."""

from __future__ import annotations

import asyncio
import sqlite3
import time
from pathlib import Path

import pytest
from pydantic import SecretStr
from waits import WORK_TIMEOUT_S

import service.event_log as event_log_module
from service.config import Settings
from service.errors import ApiError
from service.events import LINK_OUTBOX_SIZE
from service.manager import MissionManager
from service.metrics import ServiceMetrics
from service.schemas import MissionCreate
from service.store import MissionStore

BODY = {"model": {"variant": "paper", "n": 5}, "planner": {"algorithm": "heuristic", "seed": 1},
        "start": {"z": 2}}


async def _manager_and_mission(tmp_path: Path):
    settings = Settings(db=tmp_path / "m.sqlite3", token=SecretStr("op"), warmup=False,
                        prepare_wait_s=WORK_TIMEOUT_S, vector_dir=tmp_path / "vectors")
    manager = MissionManager(MissionStore(settings.db), settings, ServiceMetrics())
    await manager.start()
    mission, _ = await manager.create(MissionCreate.model_validate(BODY))
    return manager, mission


def test_a_jammed_link_answers_no_link_and_the_log_says_it_was_not_sent(tmp_path):
    async def scenario():
        manager, mission = await _manager_and_mission(tmp_path)
        with manager.events.attach_link(mission) as link:
            for _ in range(LINK_OUTBOX_SIZE - link.outbox.qsize()):
                link.outbox.put_nowait({"type": "filler"})
            with pytest.raises(ApiError) as refused:
                await manager.command(mission, "hold", "alice")
            assert refused.value.status == 503 and refused.value.code == "no_link"
            (row,) = manager.store.events(mission.id)
            assert row.data == {"command": "hold", "by": "alice", "forwarded": False}
            assert refused.value.extra["command_id"] == row.id
            link.outbox.get_nowait()
            sent = await manager.command(mission, "land", "alice")
            frames = [link.outbox.get_nowait() for _ in range(link.outbox.qsize())]
            assert frames[-1] == {"type": "command", "command": "land", "by": "alice",
                                  "id": sent.id}

    asyncio.run(scenario())


def test_a_log_that_refuses_the_write_sends_nothing(tmp_path, monkeypatch):
    async def scenario():
        manager, mission = await _manager_and_mission(tmp_path)
        with manager.events.attach_link(mission) as link:
            def broken(*args, **kwargs):
                raise sqlite3.OperationalError("disk I/O error")

            monkeypatch.setattr(manager.store, "record_event", broken)
            with pytest.raises(ApiError) as refused:
                await manager.command(mission, "return", "operator")
            assert refused.value.status == 503 and refused.value.code == "log_unavailable"
            frames = [link.outbox.get_nowait() for _ in range(link.outbox.qsize())]
            assert all(f is None or f.get("type") != "command" for f in frames), frames

    asyncio.run(scenario())


def test_the_agent_events_kept_are_capped_and_shown_beyond_it(tmp_path, monkeypatch):
    monkeypatch.setattr(event_log_module, "MAX_AGENT_EVENTS_LOGGED", 3)

    async def scenario():
        manager, mission = await _manager_and_mission(tmp_path)
        real_write = manager.store.record_event

        def first_write_slow(mission_id, at, source, event, data):
            # Written concurrently, the later events would overtake this one in the log.
            if data.get("message") == "move 0":
                time.sleep(0.3)
            return real_write(mission_id, at, source, event, data)

        monkeypatch.setattr(manager.store, "record_event", first_write_slow)
        with manager.events.subscribe(mission) as watcher:
            for i in range(5):
                manager.telemetry(mission, {"event": "refused", "message": f"move {i}"})
            manager.telemetry(mission, {"battery_percent": 70.0})  # no event: not logged
            for _ in range(200):  # the writes run off the link's path
                if len(manager.store.events(mission.id)) >= 3 and not manager.background:
                    break
                await asyncio.sleep(0.01)
            shown = [watcher.queue.get_nowait() for _ in range(watcher.queue.qsize())]
        assert [e.get("message") for e in shown if e.get("event")] == [f"move {i}" for i in range(5)]
        logged = manager.store.events(mission.id)
        assert [e.data["message"] for e in logged] == ["move 0", "move 1", "move 2"]
        assert all(e.source == "agent" for e in logged)

    asyncio.run(scenario())
