"""Cost-bounded admission, the decision-time ceiling, and cancellation: an abort stops a
running search at once, and SIGTERM ends the service in seconds with decisions in flight."""

from __future__ import annotations

import asyncio
import signal
import subprocess
import threading
import time
from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr
from service_helpers import create, error_of
from waits import WORK_TIMEOUT_S

from planner.config import ModelConfig, PlannerConfig
from service.admission import estimate, refusal
from service.config import Settings
from service.errors import ApiError
from service.manager import MissionManager
from service.metrics import ServiceMetrics
from service.schemas import MissionCreate
from service.store import MissionStore

# A long search on a model that needs no offline solve: about a minute of simulations.
LONG_FIELD = {"model": {"variant": "field", "n": 10, "levels": 3},
              "planner": {"algorithm": "pomcp", "simulations": 2_000_000, "seed": 1,
                          "leaf": "belief"},
              "start": {"x": 5, "y": 5, "z": 3}}


async def _compiled(manager: MissionManager) -> None:
    """One short decision of LONG_FIELD's kind, so that the kernels are compiled before a
    test times anything."""
    short = {**LONG_FIELD, "planner": {**LONG_FIELD["planner"], "simulations": 20}}
    mission, _ = await manager.create(MissionCreate.model_validate(short))
    await manager.step(mission, 0, {"x": 5, "y": 5, "z": 3})
    await manager.abort(mission)


def _manager(tmp_path: Path, **overrides) -> MissionManager:
    settings = Settings(db=tmp_path / "m.sqlite3", token=SecretStr("op"), warmup=False,
                        vector_dir=tmp_path / "vectors", prepare_wait_s=WORK_TIMEOUT_S,
                        **overrides)
    return MissionManager(MissionStore(settings.db), settings, ServiceMetrics())


@pytest.mark.parametrize(("model", "planner", "field"), [
    ({"variant": "paper", "n": 101}, {"simulations": 200}, "planner.simulations"),
    ({"variant": "paper", "n": 7}, {"simulations": 2_000_000}, "planner.simulations"),
    ({"variant": "paper", "n": 7}, {"time_ms": 10_000, "simulations": 2_000_000}, None),
    ({"variant": "paper", "n": 31}, {"time_ms": 100, "leaf": "mdp"}, "planner.leaf"),
])
def test_a_mission_over_the_decision_ceiling_is_refused_at_once(tmp_path, model, planner, field):
    async def scenario():
        manager = _manager(tmp_path, max_time_ms=20_000.0)
        await manager.start()
        body = MissionCreate.model_validate({"model": model,
                                             "planner": {"algorithm": "pomcp", **planner}})
        try:
            started = time.perf_counter()
            if field is None:  # 10 s of time and a cap on simulations: within the ceiling
                config, _model, _planner = manager.mission_config(body)
                assert config["planner"]["time_ms"] == 10_000
                return
            with pytest.raises(ApiError) as refused:
                await manager.create(body)
            assert time.perf_counter() - started < 5.0  # refused, not tried
            assert refused.value.status == 422 and refused.value.field == field
            assert "max_decision_s" in refused.value.message
            assert not manager.missions and not manager.store.load_missions()
        finally:
            await manager.close()
            manager.store.close()

    asyncio.run(scenario())


def test_the_estimate_follows_the_budget_and_the_ceiling_setting():
    model = ModelConfig.from_dict({"variant": "paper", "n": 7})
    small = estimate(model, PlannerConfig(simulations=1000, time_ms=None))
    large = estimate(model, PlannerConfig(simulations=100_000, time_ms=None))
    assert large.search_s == pytest.approx(100 * small.search_s)
    capped = estimate(model, PlannerConfig(simulations=100_000_000, time_ms=50.0))
    assert capped.search_s == pytest.approx(0.05)
    planner = PlannerConfig(simulations=200_000, time_ms=None)
    assert refusal(model, planner, 10.0) is not None
    assert refusal(model, planner, 60.0) is None
    assert refusal(model, planner, 60.0, scale=10.0) is not None
    heuristic = PlannerConfig(algorithm="heuristic")
    assert refusal(ModelConfig.from_dict({"variant": "paper", "n": 101}), heuristic, 10.0) is None


def test_a_search_still_running_at_the_ceiling_is_stopped(tmp_path):
    async def scenario():
        # The estimate told it fits (cost_scale); the search is cut at the ceiling anyway.
        manager = _manager(tmp_path, max_decision_s=0.5, cost_scale=1e-6)
        await manager.start()
        try:
            await _compiled(manager)
            mission, _ = await manager.create(MissionCreate.model_validate(LONG_FIELD))
            started = time.perf_counter()
            step = await manager.step(mission, 0, {"x": 5, "y": 5, "z": 3})
            elapsed = time.perf_counter() - started
            assert step.action is not None and "max_decision_s" in step.stats["truncated"]
            assert step.stats["simulations"] < 2_000_000
            assert elapsed < 5.0, elapsed
        finally:
            await manager.close()
            manager.store.close()

    asyncio.run(scenario())


def test_an_abort_interrupts_a_running_search(tmp_path):
    async def scenario():
        manager = _manager(tmp_path, max_decision_s=600.0, cost_scale=1e-6)
        await manager.start()
        try:
            await _compiled(manager)
            mission, _ = await manager.create(MissionCreate.model_validate(LONG_FIELD))
            deciding = asyncio.create_task(manager.step(mission, 0, {"x": 5, "y": 5, "z": 3}))
            await asyncio.sleep(1.0)
            assert not deciding.done() and manager.decisions_in_progress == 1
            started = time.perf_counter()
            await asyncio.wait_for(manager.abort(mission), 5.0)
            aborted_in = time.perf_counter() - started
            with pytest.raises(ApiError) as ended:
                await asyncio.wait_for(deciding, 5.0)
            assert ended.value.code == "mission_ended" and mission.state == "aborted"
            assert mission.next_seq == 0  # the interrupted search was not a decision
            logged = {m.id: m for m in manager.store.load_missions()}
            assert not logged[mission.id].steps and logged[mission.id].state == "aborted"
            assert aborted_in < 1.0, aborted_in
        finally:
            await manager.close()
            manager.store.close()

    asyncio.run(scenario())


def test_sigterm_with_a_decision_in_flight_exits_in_seconds_and_frees_the_log(make_service):
    env = {"UAV_SEARCH_MAX_DECISION_S": "600", "UAV_SEARCH_COST_SCALE": "1e-6",
           "UAV_SEARCH_DRAIN_S": "1"}
    first = make_service(env=env).start()
    with first.client() as api:
        mission = create(api, LONG_FIELD)
    answers: list[httpx.Response | Exception] = []

    def step() -> None:
        with first.client() as api:
            try:
                answers.append(api.post(f"/api/v1/missions/{mission['id']}/steps",
                                        json={"seq": 0, "observation": {"x": 5, "y": 5, "z": 3}}))
            except httpx.TransportError as error:
                answers.append(error)

    thread = threading.Thread(target=step)
    thread.start()
    time.sleep(2.0)
    assert first.process is not None and first.process.poll() is None
    started = time.monotonic()
    first.process.send_signal(signal.SIGTERM)
    try:
        first.process.wait(timeout=20)
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running 20 s after SIGTERM:\n{first.output()[-3000:]}")
    exited_in = time.monotonic() - started
    thread.join(timeout=10)
    assert exited_in < 8.0, exited_in
    assert answers and (isinstance(answers[0], Exception)
                        or error_of(answers[0])["code"] == "shutting_down"), answers
    # The log's lock went with it: a restart opens the log, and seq 0 is still owed.
    second = make_service(env=env).start()
    with second.client() as api:
        detail = api.get(f"/api/v1/missions/{mission['id']}").json()
    assert detail["next_seq"] == 0 and detail["state"] == "ready"
