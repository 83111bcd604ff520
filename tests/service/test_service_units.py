"""The service's parts on their own: store, errors, tokens, metrics, and the manager's faults."""

from __future__ import annotations

import asyncio
import logging
import sqlite3
from pathlib import Path

import pytest
from pydantic import SecretStr, ValidationError
from solved_vectors import copy_solved_vectors
from waits import WORK_TIMEOUT_S

from planner.config import ModelConfig
from planner.point_based import solved_bound
from planner.problem import SearchProblem
from policy_io.vector_store import kept_solves
from service.auth import (
    RedactTokensFilter,
    bearer_token,
    digest_matches,
    redact,
    token_digest,
    tokens_equal,
)
from service.config import Settings
from service.errors import ApiError, from_pydantic, from_value_error
from service.manager import MissionManager
from service.metrics import Histogram, ServiceMetrics
from service.mission import json_safe
from service.schemas import MissionCreate
from service.store import MissionStore, StoredMission, StoredStep, StoreError, StoreInUse


def _mission(mission_id: str = "m1") -> StoredMission:
    return StoredMission(id=mission_id, created_at=1.0, updated_at=1.0,
                         config={"model": {"n": 7}, "planner": {}, "start": None, "field": None},
                         token_sha256=token_digest("drone"), state="ready")


def _step(seq: int, state: str = "flying", action: int | None = 5) -> StoredStep:
    return StoredStep(seq=seq, observation={"z": 4, "detection": None}, action=action,
                      state=state, stats={"simulations": 10, "value": 1.5},
                      received_at=2.0 + seq, decided_at=2.5 + seq)


# ---------------------------------------------------------------------------- store

def test_store_round_trip_survives_reopening(tmp_path: Path):
    path = tmp_path / "log" / "missions.sqlite3"
    store = MissionStore(path)
    assert store.journal_mode() == "wal"
    store.create_mission(_mission())
    store.record_step("m1", _step(0))
    store.record_step("m1", _step(1, state="found", action=None), end_reason="found",
                      final_belief=[[1.0]])
    store.close()

    (loaded,) = MissionStore(path).load_missions()
    assert loaded.state == "found" and loaded.end_reason == "found" and loaded.ended_at == 3.5
    assert loaded.final_belief == [[1.0]]
    assert [s.to_json() for s in loaded.steps] == [_step(0).to_json(),
                                                   _step(1, "found", None).to_json()]
    assert digest_matches("drone", loaded.token_sha256)


def test_store_refuses_a_seq_twice_and_keeps_the_first(tmp_path: Path):
    store = MissionStore(tmp_path / "m.sqlite3")
    store.create_mission(_mission())
    store.record_step("m1", _step(0))
    with pytest.raises(StoreError):
        store.record_step("m1", StoredStep(**{**_step(0).__dict__, "action": 2}))
    (loaded,) = store.load_missions()
    assert [s.action for s in loaded.steps] == [5] and loaded.state == "flying"


def test_store_refuses_a_step_for_no_mission_and_nan_stats(tmp_path: Path):
    store = MissionStore(tmp_path / "m.sqlite3")
    with pytest.raises(StoreError):
        store.record_step("ghost", _step(0))
    store.create_mission(_mission())
    with pytest.raises(ValueError):
        store.record_step("m1", StoredStep(**{**_step(0).__dict__, "stats": {"v": float("nan")}}))
    assert store.steps("m1") == []


def test_one_service_per_log_and_the_claim_goes_with_the_store(tmp_path: Path):
    path = tmp_path / "m.sqlite3"
    first = MissionStore(path)
    with pytest.raises(StoreInUse):
        MissionStore(path)
    first.close()
    MissionStore(path).close()


def test_store_says_which_log_it_cannot_open(tmp_path: Path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(StoreError, match="cannot open the mission log"):
        MissionStore(blocker / "missions.sqlite3")
    garbage = tmp_path / "garbage.sqlite3"
    garbage.write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError, match="cannot open the mission log"):
        MissionStore(garbage)


def test_store_refuses_a_newer_schema(tmp_path: Path):
    path = tmp_path / "m.sqlite3"
    with sqlite3.connect(path) as db:
        db.execute("PRAGMA user_version=99")
    with pytest.raises(StoreError, match="schema 99"):
        MissionStore(path)
    with sqlite3.connect(path) as db:
        db.execute("PRAGMA user_version=1")
    MissionStore(path).close()  # the failed open did not keep the log claimed


# ---------------------------------------------------------------------------- errors, tokens

@pytest.mark.parametrize(("message", "section", "field", "text"), [
    ("n: 8 is outside", "model", "model.n", "model.n: 8 is outside"),
    ("model.colour: unknown parameter", "model", "model.colour", "model.colour: unknown parameter"),
    ("prior[3]: -1 is outside", "model", "model.prior[3]", "model.prior[3]: -1 is outside"),
    ("observation.z: unreachable", "observation", "observation.z", "observation.z: unreachable"),
    ("observation: impossible", "observation", "observation", "observation: impossible"),
    ("no field named here", "planner", "planner", "no field named here"),
    ("start.z: 9 is outside", None, "start.z", "start.z: 9 is outside"),
])
def test_value_errors_become_422_naming_the_field(message, section, field, text):
    error = from_value_error(ValueError(message), section)
    assert (error.status, error.field, error.message) == (422, field, text)
    assert error.body() == {"error": {"code": "invalid_input", "message": text, "field": field}}


@pytest.mark.parametrize(("body", "field", "message"), [
    ({"model": {"variant": "paper", "n": 7}, "start": {"x": 1, "z": 3}}, "start.x",
     "start.x: the paper variant starts from a level z only"),
    ({"model": {"variant": "paper", "n": 7}, "start": {"z": 8}}, "start.z",
     "start.z: 8 is outside [1, 7]"),
    ({"model": {"variant": "field", "n": 6}, "start": {"x": 6, "y": 0, "z": 1}}, "start.x",
     "start.x: 6 is outside [0, 5]"),
    ({"model": {"variant": "field", "n": 5, "levels": 3}, "field": {"altitudes_m": [5, 10]}},
     "field.altitudes_m", "field.altitudes_m: expected 3 altitudes (one per level), got 2"),
    ({"model": {"variant": "field", "n": 5, "levels": 3},
      "field": {"altitudes_m": [5, 20, 10]}},
     "field.altitudes_m", "field.altitudes_m: altitudes must increase with the level"),
])
def test_the_schemas_cross_field_checks_name_the_field(body, field, message):
    with pytest.raises(ValidationError) as refused:
        MissionCreate.model_validate(body)
    error = from_pydantic(refused.value)
    assert (error.status, error.code, error.field, error.message) == (
        422, "invalid_input", field, message)
    # The grid's own bounds: the same start on a larger grid is taken.
    if field.startswith("start"):
        body = {**body, "model": {**body["model"], "n": 9}}
        if body["model"]["variant"] == "paper":
            body["start"] = {"z": 8}
        assert MissionCreate.model_validate(body).start is not None


def test_tokens_compare_in_constant_time_helpers():
    assert tokens_equal("abc", "abc") and not tokens_equal("abc", "abd")
    assert not tokens_equal("é", "abc")  # non-ASCII input is refused, not an exception
    assert bearer_token("Bearer xyz") == "xyz" and bearer_token("bearer  xyz ") == "xyz"
    assert bearer_token("Basic xyz") is None and bearer_token("Bearer ") is None
    assert bearer_token(None) is None


def test_redaction_cleans_messages_and_arguments():
    assert redact("GET /?token=abc&x=1") == "GET /?token=[redacted]&x=1"
    assert redact("Authorization: Bearer s3cret") == "Authorization: Bearer [redacted]"
    record = logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1,
                               '%s - "%s %s HTTP/%s" %d', ("127.0.0.1:1", "GET",
                                                          "/link?token=abc", "1.1", 101), None)
    assert RedactTokensFilter().filter(record)
    assert record.getMessage() == '127.0.0.1:1 - "GET /link?token=[redacted] HTTP/1.1" 101'


# ---------------------------------------------------------------------------- metrics

def test_histogram_buckets_are_cumulative_and_render_in_prometheus_text():
    histogram = Histogram("x_seconds", "help", (0.1, 1.0), ("algorithm",))
    for value in (0.05, 0.5, 5.0):
        histogram.observe(value, "pomcp")
    lines = list(histogram.render())
    assert lines[:2] == ["# HELP x_seconds help", "# TYPE x_seconds histogram"]
    assert 'x_seconds_bucket{algorithm="pomcp",le="0.1"} 1' in lines
    assert 'x_seconds_bucket{algorithm="pomcp",le="1"} 2' in lines
    assert 'x_seconds_bucket{algorithm="pomcp",le="+Inf"} 3' in lines
    assert 'x_seconds_count{algorithm="pomcp"} 3' in lines
    assert 'x_seconds_sum{algorithm="pomcp"} 5.55' in lines


def test_metrics_escape_labels_and_end_with_a_newline():
    metrics = ServiceMetrics()
    metrics.rejected.inc('bad "quote"\n')
    text = metrics.render()
    assert 'uav_search_steps_rejected_total{reason="bad \\"quote\\"\\n"} 1' in text
    assert text.endswith("\n")


def test_json_safe_unwraps_numpy_and_nan():
    import numpy as np

    assert json_safe({"a": np.float64(1.5), "b": np.array([1, 2]), "c": float("nan"),
                      "d": (np.int64(3), None)}) == {"a": 1.5, "b": [1, 2], "c": None,
                                                     "d": [3, None]}


# ---------------------------------------------------------------------------- manager faults

@pytest.fixture(autouse=True)
def _paper_vectors_solved(tmp_path: Path, solved_vectors: Path) -> None:
    """The session's solved paper vectors in the folder `_settings` names (so a mission is
    ready at once) and in this process's own cache of solves (where a manager without the
    service's store, which `service.main` hands the planner, builds its planner from)."""
    copy_solved_vectors(solved_vectors, tmp_path.parent / "vectors")
    with kept_solves(solved_vectors):
        solved_bound(SearchProblem(ModelConfig(variant="paper", n=7)))


def _settings(tmp_path: Path, **overrides) -> Settings:
    """A manager's settings: its own log, and vectors shared by the session's tests (a solve
    gives the same vectors every time, and takes tens of seconds on a busy machine)."""
    return Settings(db=tmp_path / "m.sqlite3", token=SecretStr("op"), warmup=False,
                    prepare_wait_s=WORK_TIMEOUT_S, vector_dir=tmp_path.parent / "vectors",
                    **overrides)


def _manager(tmp_path: Path) -> MissionManager:
    settings = _settings(tmp_path)
    manager = MissionManager(MissionStore(settings.db), settings, ServiceMetrics())
    return manager


def _body(**planner) -> MissionCreate:
    return MissionCreate.model_validate({
        "model": {"variant": "paper", "n": 7},
        "planner": {"algorithm": "pomcp", "simulations": 200, "seed": 3, **planner},
        "start": {"z": 4},
    })


async def _two_missions_one_step(tmp_path):
    """A started manager, a mission and an identical reference, each one decision in, and the
    observation that answers the mission's first action."""
    manager = _manager(tmp_path)
    await manager.start()
    mission, _ = await manager.create(_body())
    reference, _ = await manager.create(_body())
    first = await manager.step(mission, 0, {"z": 4})
    await manager.step(reference, 0, {"z": 4})
    observation = {"z": 4 + (first.action == 4) - (first.action == 5),
                   "detection": False if first.action == 6 else None}
    return manager, mission, reference, first, observation


def test_a_failed_log_write_answers_503_changes_nothing_and_the_retry_replays(tmp_path, monkeypatch):
    async def scenario():
        manager, mission, reference, first, observation = await _two_missions_one_step(tmp_path)
        real_write = manager.store.record_step

        def broken(*args, **kwargs):
            raise sqlite3.OperationalError("disk I/O error")

        monkeypatch.setattr(manager.store, "record_step", broken)
        with pytest.raises(ApiError) as failed:
            await manager.step(mission, 1, observation)
        assert failed.value.status == 503 and failed.value.code == "log_unavailable"
        assert mission.next_seq == 1 and mission.policy_stale
        monkeypatch.setattr(manager.store, "record_step", real_write)
        retried = await manager.step(mission, 1, observation)
        expected = await manager.step(reference, 1, observation)
        assert retried.action == expected.action
        assert retried.stats["visit_counts"] == expected.stats["visit_counts"]
        assert [s.seq for s in manager.store.steps(mission.id)] == [0, 1]

    asyncio.run(scenario())


def test_a_planner_crash_the_fallback_cannot_fly_fails_the_mission_and_is_logged(tmp_path):
    async def scenario():
        manager = _manager(tmp_path)
        await manager.start()
        mission, _ = await manager.create(_body(algorithm="heuristic"))

        def crash():
            raise RuntimeError("kernel exploded")

        mission.policy.act = crash
        # The fallback crashes as well (a planner crash alone hands over to it:
        # tests/service/test_service_abuse.py).
        manager.planning.fallback_policy = lambda _mission, failed: failed
        step = await manager.step(mission, 0, {"z": 4})
        assert step.action is None and step.state == "failed"
        assert "kernel exploded" in step.stats["end_reason"]
        assert "fallback error" in step.stats["end_reason"]
        with pytest.raises(ApiError) as ended:
            await manager.step(mission, 1, {"z": 4})
        assert ended.value.code == "mission_ended"
        (stored,) = manager.store.load_missions()
        assert stored.state == "failed" and stored.end_reason == step.stats["end_reason"]

    asyncio.run(scenario())


def test_a_logged_mission_the_planner_now_refuses_is_loaded_as_failed(tmp_path):
    store = MissionStore(tmp_path / "m.sqlite3")
    bad = _mission("old")
    bad.config = {"model": {"variant": "paper", "n": 8}, "planner": {}, "start": None,
                  "field": None}
    store.create_mission(bad)
    store.close()
    manager = _manager(tmp_path)
    manager.load()
    assert manager.missions["old"].state == "failed"
    assert "no longer valid" in (manager.missions["old"].end_reason or "")


def test_nothing_is_planned_before_ready_and_active_missions_are_capped(tmp_path):
    async def scenario():
        settings = _settings(tmp_path, max_active_missions=1)
        manager = MissionManager(MissionStore(settings.db), settings, ServiceMetrics())
        with pytest.raises(ApiError) as early:
            await manager.create(_body())
        assert early.value.status == 503 and early.value.code == "not_ready"
        await manager.start()
        assert manager.ready
        first, _ = await manager.create(_body())
        with pytest.raises(ApiError) as full:
            await manager.create(_body())
        assert full.value.status == 409 and full.value.code == "too_many_missions"
        await manager.abort(first)
        await manager.create(_body())  # an ended mission frees its place

    asyncio.run(scenario())


def test_a_mission_replaying_its_log_holds_its_steps_and_no_one_else(tmp_path):
    async def scenario():
        first = _manager(tmp_path)
        await first.start()
        mission, _ = await first.create(_body())
        step0 = await first.step(mission, 0, {"z": 4})
        first.store.close()

        settings = _settings(tmp_path, rebuild_wait_s=0.0)
        second = MissionManager(MissionStore(settings.db), settings, ServiceMetrics())
        second.load()
        second.lifecycle.ready, second.planning.available_algorithms = True, {"pomcp"}
        loaded = second.missions[mission.id]
        assert loaded.state == "flying" and not loaded.rebuilt.is_set()
        assert (await second.step(loaded, 0, {"z": 4})).action == step0.action  # a retry
        observation = {"z": 4 + (step0.action == 4) - (step0.action == 5),
                       "detection": False if step0.action == 6 else None}
        with pytest.raises(ApiError) as waiting:
            await second.step(loaded, 1, observation)
        assert waiting.value.status == 503 and waiting.value.code == "rebuilding"
        other, _ = await second.create(_body())  # new missions do not wait
        assert (await second.step(other, 0, {"z": 4})).action == step0.action
        await second.lifecycle.rebuild_from_log(loaded)
        assert loaded.rebuilt.is_set()
        assert (await second.step(loaded, 1, observation)).seq == 1

    asyncio.run(scenario())


def test_a_watcher_that_cannot_keep_up_is_cut_off_not_buffered(tmp_path):
    async def scenario():
        settings = _settings(tmp_path, event_queue_size=8)
        manager = MissionManager(MissionStore(settings.db), settings, ServiceMetrics())
        await manager.start()
        mission, _ = await manager.create(_body())
        with manager.events.subscribe(mission) as slow, manager.events.subscribe(mission) as fast:
            received = []
            for i in range(20):
                manager.events.publish(mission, {"type": "telemetry", "i": i})
                received.append((await fast.queue.get())["i"])
            assert received == list(range(20)) and not fast.dropped
            assert fast in mission.subscribers
            assert slow.dropped and slow not in mission.subscribers
            items = [slow.queue.get_nowait() for _ in range(slow.queue.qsize())]
            assert len(items) == 8 and items[-1] is None  # the mark the websocket closes on
            # The oldest event made room for the mark.
            assert [item["i"] for item in items[:-1]] == list(range(1, 8))

    asyncio.run(scenario())


def test_a_planner_bug_in_an_update_is_not_half_applied(tmp_path):
    async def scenario():
        manager, mission, reference, first, observation = await _two_missions_one_step(tmp_path)
        real_update = mission.policy.update

        def broken(*args, **kwargs):
            real_update(*args, **kwargs)  # the belief moved on...
            raise RuntimeError("...and then the planner tripped")

        mission.policy.update = broken
        with pytest.raises(RuntimeError):
            await manager.step(mission, 1, observation)
        assert mission.next_seq == 1 and mission.policy_stale
        retried = await manager.step(mission, 1, observation)  # rebuilt from the log first
        expected = await manager.step(reference, 1, observation)
        assert retried.action == expected.action
        assert retried.stats["visit_counts"] == expected.stats["visit_counts"]

    asyncio.run(scenario())


def test_the_schema_lists_are_the_planners():
    from planner.config import ACTION_NAMES, LEAF_VALUES, PLANNER_ALGORITHMS
    from service.schemas import DecisionOut, PlannerIn

    planner = PlannerIn.model_json_schema()["properties"]
    enum = lambda prop: next(a["enum"] for a in prop.get("anyOf", [prop]) if "enum" in a)  # noqa: E731
    assert enum(planner["leaf"]) == list(LEAF_VALUES)
    assert enum(planner["algorithm"]) == list(PLANNER_ALGORITHMS)
    assert enum(DecisionOut.model_json_schema()["properties"]["action"]) == list(ACTION_NAMES)
