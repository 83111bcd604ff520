"""`uav-search serve`: the printed page address, and no token in the logs."""

from __future__ import annotations

import json
import re
import time

import httpx
import pytest
from service_helpers import OPERATOR_TOKEN, PAPER, create, mission_body
from waits import WORK_TIMEOUT_S
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect


def _use_tokens_everywhere(service, token):
    """Requests that put tokens where a careless log would show them."""
    with service.client(token=token) as api:
        mission = create(api, mission_body(PAPER, start={"z": 4}))
        httpx.get(f"{service.url}/?token={token}")
        base = f"{service.ws_url}/api/v1/missions/{mission['id']}"
        with connect(f"{base}/link?token={mission['token']}", open_timeout=10) as ws:
            json.loads(ws.recv(timeout=30))
            ws.send(json.dumps({"type": "observation", "seq": 0, "observation": {"z": 4}}))
            frame = json.loads(ws.recv(timeout=WORK_TIMEOUT_S))
            while frame["type"] == "status":  # preparing: the action follows
                frame = json.loads(ws.recv(timeout=WORK_TIMEOUT_S))
            assert frame["type"] == "action"
        with connect(f"{base}/events?token={token}", open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=30))["type"] == "snapshot"
        api.get("/api/v1/missions", headers={"Authorization": "Bearer wrong-token-123"})
    return mission


def test_serve_without_a_token_makes_one_and_prints_the_page_address(make_service):
    service = make_service(token=None, solved=True).start()
    printed = re.findall(r"http://127\.0\.0\.1:(\d+)/\?token=(\S+)", service.output())
    assert len(printed) == 1, service.output()
    port, token = printed[0]
    assert int(port) == service.port and len(token) >= 32
    with service.client(token=token) as api:
        assert api.get("/api/v1/missions").status_code == 200
    with service.client(token=OPERATOR_TOKEN) as api:
        assert api.get("/api/v1/missions").status_code == 401
    mission = _use_tokens_everywhere(service, token)
    service.stop()
    output = service.output()
    assert output.count(token) == 1, "the operator token appears beyond the printed address"
    assert mission["token"] not in output
    assert "[redacted]" in output  # the websocket lines were logged, without their tokens
    assert "Logging error" not in output


def test_no_token_reaches_the_log_when_it_comes_from_the_environment(make_service):
    service = make_service(solved=True).start()
    mission = _use_tokens_everywhere(service, OPERATOR_TOKEN)
    time.sleep(0.2)
    service.stop()
    output = service.output()
    assert "WebSocket" in output and "/link" in output  # uvicorn did log the connections
    assert OPERATOR_TOKEN not in output
    assert mission["token"] not in output and "wrong-token-123" not in output
    assert "the operator page is at http://127.0.0.1" in output


def test_a_second_service_on_the_same_log_refuses_to_start(make_service):
    first = make_service().start()
    second = make_service(db=first.db).start(wait=False)
    assert second.process is not None
    assert second.process.wait(timeout=120) != 0
    assert "in use by another uav-search service" in second.output()
    with first.client() as api:
        assert api.get("/readyz").status_code == 200


def test_sigterm_closes_links_cleanly_and_shuts_down(make_service):
    service = make_service().start()
    with service.client() as api:
        mission = create(api, mission_body(PAPER, start={"z": 4}))
    url = f"{service.ws_url}/api/v1/missions/{mission['id']}/link?token={mission['token']}"
    with connect(url, open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=30))["type"] == "hello"
        service.stop()
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=30)
    assert closed.value.rcvd is not None and closed.value.rcvd.code in (1001, 1012)
    # uvicorn re-raises the signal once it has shut down, as supervisors expect.
    assert service.process is not None and service.process.returncode in (0, -15)
    assert "Application shutdown complete" in service.output()
