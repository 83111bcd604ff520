"""The service tried as an attacker or an unlucky operator would: the mission cap under
concurrent creations, a corrupt log row, deeply nested frames, idle sockets, the connection
cap with websockets, OPTIONS, a chunked body over the cap, and start-up refusals."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr
from service_helpers import FIELD, OPERATOR_TOKEN, create, error_of, mission_body
from service_process import REPO_ROOT
from waits import WORK_TIMEOUT_S
from websockets.sync.client import connect

from service.config import Settings
from service.errors import ApiError
from service.manager import MissionManager
from service.metrics import ServiceMetrics
from service.schemas import MissionCreate
from service.store import MissionStore

HEURISTIC = {"model": {"variant": "paper", "n": 7}, "planner": {"algorithm": "heuristic"},
             "start": {"z": 4}}


def _manager(tmp_path: Path, **overrides) -> MissionManager:
    settings = Settings(db=tmp_path / "m.sqlite3", token=SecretStr("op"), warmup=False,
                        vector_dir=tmp_path / "vectors", prepare_wait_s=WORK_TIMEOUT_S,
                        **overrides)
    return MissionManager(MissionStore(settings.db), settings, ServiceMetrics())


def test_concurrent_creations_never_pass_the_mission_cap(tmp_path):
    async def scenario():
        manager = _manager(tmp_path, max_active_missions=64)
        await manager.start()
        body = MissionCreate.model_validate(HEURISTIC)
        try:
            for _ in range(60):
                await manager.create(body)
            results = await asyncio.gather(*(manager.create(body) for _ in range(12)),
                                           return_exceptions=True)
            refused = [r for r in results if isinstance(r, ApiError)]
            assert len(refused) == 8 and {r.code for r in refused} == {"too_many_missions"}
            assert sum(not m.ended for m in manager.missions.values()) == 64
            assert len(manager.store.load_missions()) == 64
        finally:
            await manager.close()
            manager.store.close()

    asyncio.run(scenario())


def test_a_corrupt_step_row_fails_its_own_mission_and_the_rest_load(tmp_path):
    async def scenario():
        manager = _manager(tmp_path)
        await manager.start()
        body = MissionCreate.model_validate(HEURISTIC)
        broken, _ = await manager.create(body)
        healthy, _ = await manager.create(body)
        for mission in (broken, healthy):
            await manager.step(mission, 0, {"z": 4})
        await manager.close()
        manager.store.close()
        return broken.id, healthy.id

    broken_id, healthy_id = asyncio.run(scenario())
    with sqlite3.connect(tmp_path / "m.sqlite3") as db:
        db.execute("UPDATE steps SET stats = '{not json' WHERE mission_id = ?", (broken_id,))
    manager = _manager(tmp_path)
    try:
        manager.load()
        broken, healthy = manager.missions[broken_id], manager.missions[healthy_id]
        assert broken.state == "failed"
        assert "log unreadable" in broken.end_reason and "seq 0" in broken.end_reason
        assert healthy.state == "flying" and healthy.next_seq == 1
        assert {m.id: m.state for m in manager.store.load_missions()}[broken_id] == "failed"
    finally:
        manager.store.close()


def test_a_log_in_use_is_refused_at_start_in_one_line(tmp_path):
    holder = MissionStore(tmp_path / "m.sqlite3")
    try:
        done = subprocess.run(
            [sys.executable, "-m", "uav_search", "serve", "--port", "0", "--db",
             str(tmp_path / "m.sqlite3")], cwd=REPO_ROOT, capture_output=True, text=True,
            timeout=120, env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)})
    finally:
        holder.close()
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "in use by another uav-search service" in lines[0], done.stderr
    assert "Traceback" not in done.stderr


@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    """A service with a small connection cap and a short header timeout."""
    from service_process import ServiceProcess

    folder = tmp_path_factory.mktemp("guarded")
    process = ServiceProcess(folder / "missions.sqlite3", folder / "service.log", env={
        "UAV_SEARCH_MAX_CONNECTIONS": "24", "UAV_SEARCH_HEADER_TIMEOUT_S": "1",
        "UAV_SEARCH_WARMUP": "false"}).start()
    yield process
    process.stop()


def _link(service, mission):
    return connect(f"{service.ws_url}/api/v1/missions/{mission['id']}/link",
                   additional_headers={"Authorization": f"Bearer {mission['token']}"},
                   open_timeout=10)


def test_a_deeply_nested_frame_gets_an_error_frame_and_the_link_stays_up(guarded):
    with guarded.client() as api:
        mission = create(api, mission_body(FIELD, start={"x": 0, "y": 0, "z": 3},
                                           algorithm="heuristic"))
    with _link(guarded, mission) as ws:
        assert json.loads(ws.recv(timeout=30))["type"] == "hello"
        for frame in ("[" * 100_000 + "]" * 100_000,
                      '{"type": "telemetry", "x": ' + "[" * 40 + "]" * 40 + "}",
                      '{"type": "observation", "seq": 0, "observation": ' + "[" * 5000):
            ws.send(frame)
            error = json.loads(ws.recv(timeout=30))
            assert error["type"] == "error" and error["field"] == "frame", error
            assert "nested deeper" in error["message"]
        ws.send(json.dumps({"type": "observation", "seq": 0,
                            "observation": {"x": 0, "y": 0, "z": 3}}))
        answer = json.loads(ws.recv(timeout=WORK_TIMEOUT_S))
        assert answer["type"] == "action" and answer["seq"] == 0
    assert "RecursionError" not in guarded.output()


def _idle_sockets(port: int, count: int) -> list[socket.socket]:
    sockets = []
    for _ in range(count):
        sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        sockets.append(sock)
    return sockets


def _closed_by_server(sock: socket.socket, within_s: float) -> bytes | None:
    """What the server sent before closing, or None if it kept the socket open that long."""
    sock.settimeout(within_s)
    received = b""
    try:
        while chunk := sock.recv(4096):
            received += chunk
    except TimeoutError:
        return None
    return received


def test_idle_sockets_are_closed_and_the_cap_answers_json(guarded):
    sockets = _idle_sockets(guarded.port, 30)
    try:
        # Beyond the cap (24, the fixture's), at once: a JSON 503.
        refused = [_closed_by_server(s, 0.5) for s in sockets[-4:]]
        assert all(r is not None and r.startswith(b"HTTP/1.1 503") for r in refused), refused
        body = json.loads(refused[0].split(b"\r\n\r\n", 1)[1])
        assert body["error"]["code"] == "too_many_connections"
        # Those that sent nothing: closed by the server after the header timeout (1 s).
        started = time.monotonic()
        closed = [_closed_by_server(s, 5.0) for s in sockets[:20]]
        assert all(c == b"" for c in closed), closed
        assert time.monotonic() - started < 5.0
        with httpx.Client(base_url=guarded.url, timeout=10) as client:
            assert client.get("/healthz").status_code == 200
    finally:
        for sock in sockets:
            sock.close()


def test_websockets_count_against_the_connection_cap(guarded):
    with guarded.client() as api:
        mission = create(api, mission_body(FIELD, start={"x": 0, "y": 0, "z": 3},
                                           algorithm="heuristic"))
    url = f"{guarded.ws_url}/api/v1/missions/{mission['id']}/events?token={OPERATOR_TOKEN}"
    with contextlib.ExitStack() as stack:
        watchers = []
        for _ in range(24):
            try:
                watchers.append(stack.enter_context(connect(url, open_timeout=10)))
            except Exception:  # noqa: BLE001 - the cap refused it: enough are open
                break
        assert 20 <= len(watchers) <= 24, len(watchers)
        response = httpx.get(f"{guarded.url}/healthz", timeout=10)
        assert response.status_code == 503
        assert error_of(response)["code"] == "too_many_connections"
    time.sleep(0.5)
    assert httpx.get(f"{guarded.url}/healthz", timeout=10).status_code == 200


def test_options_on_post_routes_and_the_chunked_413(guarded):
    with guarded.client() as api:
        answer = api.options("/api/v1/missions")
        assert answer.status_code == 204
        assert {"GET", "POST", "OPTIONS"} <= {m.strip() for m in answer.headers["allow"].split(",")}
        steps = api.options("/api/v1/missions/abc/steps")
        assert steps.status_code == 204 and "POST" in steps.headers["allow"]

        def chunks():
            yield b'{"model": {"variant": "paper"}, "x": "'
            for _ in range(80):
                yield b"x" * 16_384
            yield b'"}'

        too_large = api.post("/api/v1/missions", content=chunks(),
                             headers={"content-type": "application/json"})
        assert too_large.status_code == 413
        assert error_of(too_large) == {**error_of(too_large), "code": "body_too_large",
                                       "field": "body"}


def test_a_planner_fault_mid_flight_hands_over_to_the_named_fallback(tmp_path):
    from planner.config import ACTION_NAMES, ModelConfig
    from planner.world import SearchWorld

    body = MissionCreate.model_validate({
        "model": {"variant": "field", "n": 6, "levels": 3},
        "planner": {"algorithm": "pomcp", "simulations": 50, "seed": 2, "leaf": "belief"},
        "start": {"x": 3, "y": 3, "z": 3}})
    start = {"x": 3, "y": 3, "z": 3}
    world = SearchWorld(ModelConfig.from_dict(body.model.model_dump(exclude_none=True)),
                        seed=5, start=start, target=(0, 0))

    def broken_act():
        raise RuntimeError("kernel fault (test)")

    # A cold numba cache compiles inside the first decision: with the default ceiling
    # (max_decision_s) a slow machine truncates it, and the replay, warm, would differ.
    async def scenario():
        manager = _manager(tmp_path, max_decision_s=WORK_TIMEOUT_S)
        await manager.start()
        mission, _ = await manager.create(body)
        first = await manager.step(mission, 0, start)
        assert "fallback" not in first.stats
        observation, _reward, _done = world.step(ACTION_NAMES[first.action])
        mission.policy.act = broken_act
        handed = await manager.step(mission, 1, observation)
        assert handed.action is not None and handed.state == "flying"
        assert handed.stats["fallback"] == "heuristic"
        assert "kernel fault" in handed.stats["planner_error"]
        assert mission.policy.algorithm == "heuristic"
        observation, _reward, _done = world.step(ACTION_NAMES[handed.action])
        following = await manager.step(mission, 2, observation)
        assert following.action is not None and "planner_error" not in following.stats
        await manager.close()
        manager.store.close()
        return mission.id

    mission_id = asyncio.run(scenario())

    async def restarted():
        manager = _manager(tmp_path, max_decision_s=WORK_TIMEOUT_S)
        manager.load()
        await manager.start()
        try:
            mission = manager.missions[mission_id]
            assert mission.state == "flying" and mission.policy.algorithm == "heuristic"
            assert manager.metrics.replay_mismatches.value() == 0
        finally:
            await manager.close()
            manager.store.close()

    asyncio.run(restarted())
