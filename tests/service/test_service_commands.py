"""Operator commands (`POST /missions/{id}/commands`) on a real uvicorn: forwarded to a fake
agent on the drone's link, shown to the watchers, kept in the log; bad input logs nothing."""

from __future__ import annotations

import json
import time

import pytest
from service_helpers import OPERATOR_TOKEN, PAPER, create_ready, error_of, mission_body
from waits import WORK_TIMEOUT_S
from websockets.sync.client import connect


def link(service, mission):
    return connect(f"{service.ws_url}/api/v1/missions/{mission['id']}/link",
                   additional_headers={"Authorization": f"Bearer {mission['token']}"},
                   open_timeout=10)


def watch(service, mission_id):
    return connect(f"{service.ws_url}/api/v1/missions/{mission_id}/events?token={OPERATOR_TOKEN}",
                   open_timeout=10)


def recv_until(ws, test, limit=200):
    for _ in range(limit):
        frame = json.loads(ws.recv(timeout=WORK_TIMEOUT_S))
        if test(frame):
            return frame
    raise AssertionError("no such frame")


def log_events(api, mission_id):
    response = api.get(f"/api/v1/missions/{mission_id}/log")
    assert response.status_code == 200
    lines = [json.loads(line) for line in response.text.splitlines()]
    return [line for line in lines if line["type"] == "event"]


def post(api, mission_id, body):
    return api.post(f"/api/v1/missions/{mission_id}/commands", json=body)


@pytest.fixture
def mission(api):
    return create_ready(api, mission_body(PAPER, start={"z": 4}))


def test_a_command_reaches_the_agent_the_watchers_and_the_log(service, api, mission):
    with watch(service, mission["id"]) as watcher, link(service, mission) as agent:
        assert json.loads(agent.recv(timeout=30))["type"] == "hello"
        recv_until(watcher, lambda f: f["type"] == "link" and f["connected"])
        response = post(api, mission["id"], {"command": "hold", "by": "alice"})
        assert response.status_code == 202, response.text
        accepted = response.json()
        assert accepted["command"] == "hold" and accepted["by"] == "alice"
        command_id = accepted["id"]
        frame = json.loads(agent.recv(timeout=WORK_TIMEOUT_S))
        assert frame == {"type": "command", "command": "hold", "by": "alice", "id": command_id}
        shown = recv_until(watcher, lambda f: f["type"] == "command")
        assert (shown["id"], shown["command"], shown["by"]) == (command_id, "hold", "alice")
        # The agent's answer rides on telemetry, and is shown and logged as it is.
        answer = {"type": "telemetry", "authority": "paused", "battery_percent": 70.0,
                  "event": "command", "message": "holding", "command": "hold", "by": "alice",
                  "id": command_id, "accepted": True}
        agent.send(json.dumps(answer))
        shown = recv_until(watcher, lambda f: f["type"] == "telemetry")
        assert shown["event"] == "command" and shown["accepted"] is True
        assert shown["id"] == command_id
        takeover = {"type": "telemetry", "authority": "pilot", "event": "takeover",
                    "message": "the vehicle left offboard for posctl", "mode": "posctl",
                    "by": "pilot or autopilot"}
        agent.send(json.dumps(takeover))
        recv_until(watcher, lambda f: f.get("event") == "takeover")
        second = post(api, mission["id"], {"command": "release"})
        assert second.status_code == 202 and second.json()["by"] == "operator"
        assert second.json()["id"] > command_id
        assert json.loads(agent.recv(timeout=WORK_TIMEOUT_S))["command"] == "release"
    events = log_events(api, mission["id"])
    kinds = [(e["source"], e["event"]) for e in events]
    assert kinds == [("operator", "command"), ("agent", "command"), ("agent", "takeover"),
                     ("operator", "command")], kinds
    assert events[0]["id"] == command_id
    assert events[0]["data"] == {"command": "hold", "by": "alice", "forwarded": True}
    assert events[1]["data"]["id"] == command_id and events[1]["data"]["accepted"] is True
    detail = api.get(f"/api/v1/missions/{mission['id']}").json()
    assert [e["event"] for e in detail["events"]] == ["command", "command", "takeover", "command"]


@pytest.mark.parametrize(("body", "field"), [
    ({"command": "jump"}, "command"),
    ({}, "command"),
    ({"command": 1}, "command"),
    ({"command": "hold", "by": ""}, "by"),
    ({"command": "hold", "by": "x" * 41}, "by"),
    ({"command": "hold", "by": "<script>"}, "by"),
    ({"command": "hold", "extra": 1}, "extra"),
])
def test_bad_commands_are_refused_naming_the_field_and_change_nothing(service, api, mission,
                                                                      body, field):
    with link(service, mission) as agent:
        agent.recv(timeout=30)
        response = post(api, mission["id"], body)
        assert response.status_code == 422, response.text
        assert error_of(response)["field"] == field
        # The agent got nothing: the next frame it sees is the one after a good command.
        assert post(api, mission["id"], {"command": "land"}).status_code == 202
        assert json.loads(agent.recv(timeout=WORK_TIMEOUT_S))["command"] == "land"
    assert [e["data"]["command"] for e in log_events(api, mission["id"])] == ["land"]


def test_no_link_unknown_ended_and_a_drone_token_are_refused_and_log_nothing(service, api,
                                                                             mission):
    response = post(api, mission["id"], {"command": "hold"})
    assert response.status_code == 503
    assert error_of(response)["code"] == "no_link"
    assert "not connected" in error_of(response)["message"]
    response = post(api, "0123456789abcdef", {"command": "hold"})
    assert response.status_code == 404
    drone = api.post(f"/api/v1/missions/{mission['id']}/commands", json={"command": "hold"},
                     headers={"Authorization": f"Bearer {mission['token']}"})
    assert drone.status_code == 403
    with link(service, mission) as agent:
        agent.recv(timeout=30)
        assert api.post(f"/api/v1/missions/{mission['id']}/abort").status_code == 200
        response = post(api, mission["id"], {"command": "return"})
        assert response.status_code == 409
        assert error_of(response)["code"] == "mission_ended"
    assert log_events(api, mission["id"]) == []


def test_a_restart_keeps_the_commands_and_events(make_service):
    service = make_service(solved=True).start()
    with service.client() as api:
        mission = create_ready(api, mission_body(PAPER, start={"z": 4}))
        with link(service, mission) as agent:
            agent.recv(timeout=30)
            command_id = post(api, mission["id"], {"command": "hold", "by": "bob"}).json()["id"]
            agent.recv(timeout=WORK_TIMEOUT_S)
            agent.send(json.dumps({"type": "telemetry", "event": "vehicle_lost",
                                   "message": "vehicle lost", "authority": "lost"}))
            with watch(service, mission["id"]) as watcher:
                # The event reached the service once the watcher sees a later frame.
                agent.send(json.dumps({"type": "telemetry", "battery_percent": 50.0}))
                recv_until(watcher, lambda f: f["type"] == "telemetry")
        for _ in range(100):  # the agent's event is written off the link's path
            before = log_events(api, mission["id"])
            if len(before) == 2:
                break
            time.sleep(0.05)
    service.kill()
    restarted = make_service(db=service.db).start()
    with restarted.client() as api:
        after = log_events(api, mission["id"])
        detail = api.get(f"/api/v1/missions/{mission['id']}").json()
        with link(restarted, mission) as agent:
            agent.recv(timeout=30)
            again = post(api, mission["id"], {"command": "resume"}).json()["id"]
    assert [e["event"] for e in before] == ["command", "vehicle_lost"]
    assert after == before and after[0]["id"] == command_id
    assert [e["id"] for e in detail["events"]] == [e["id"] for e in before]
    assert again > command_id  # ids are never reused across a restart
