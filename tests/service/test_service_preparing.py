"""Offline solves off the request path: a mission of a new model is created `preparing` at
once, its vectors solve in a worker process, other missions fly meanwhile, and its first
step waits for the solve (bounded) or answers 503 `preparing` with Retry-After."""

from __future__ import annotations

import asyncio
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from pydantic import SecretStr
from waits import WORK_TIMEOUT_S

import service.solves as solves_module
from planner.config import ModelConfig
from service.config import Settings
from service.errors import ApiError
from service.manager import MissionManager
from service.metrics import ServiceMetrics
from service.schemas import MissionCreate
from service.solves import BoundedVectorStore
from service.store import MissionStore


def _manager(tmp_path: Path, **overrides) -> MissionManager:
    settings = Settings(db=tmp_path / "m.sqlite3", token=SecretStr("op"), warmup=False,
                        vector_dir=tmp_path / "vectors", **{"prepare_wait_s": WORK_TIMEOUT_S,
                                                            **overrides})
    return MissionManager(MissionStore(settings.db), settings, ServiceMetrics())


def _paper(p_move: float = 0.83, n: int = 7, **planner) -> MissionCreate:
    """A paper mission whose model no test has solved before (its own p_move)."""
    return MissionCreate.model_validate({
        "model": {"variant": "paper", "n": n, "p_move": p_move},
        "planner": {"algorithm": "pomcp", "simulations": 200, "seed": 3, **planner},
        "start": {"z": 4 if n == 7 else 2},
    })


def _heuristic() -> MissionCreate:
    return MissionCreate.model_validate({"model": {"variant": "paper", "n": 7},
                                         "planner": {"algorithm": "heuristic"},
                                         "start": {"z": 4}})


def test_a_new_model_is_created_preparing_and_others_fly_while_it_solves(tmp_path):
    async def scenario():
        manager = _manager(tmp_path, prepare_wait_s=0.0)
        await manager.start()
        try:
            started = time.perf_counter()
            # n = 5: a solve of a few seconds is long enough to fly five heuristic steps in.
            mission, _token = await manager.create(_paper(n=5))
            created_s = time.perf_counter() - started
            # Answered before the solve could end: the creation did not wait for it.
            assert mission.state == "preparing", mission.state
            assert created_s < 10.0, created_s
            # Another mission flies, step after step, while the solve runs in the worker.
            other, _ = await manager.create(_heuristic())
            observation = {"z": 4}
            for seq in range(5):
                step = await manager.step(other, seq, observation)
                z = observation["z"] + (step.action == 4) - (step.action == 5)
                observation = {"z": z, "detection": False if step.action == 6 else None}
            assert mission.state == "preparing"
            assert manager.solves.solving(manager.solves.key_of(mission.model))
            # The first step of the preparing one: 503 `preparing`, with Retry-After.
            with pytest.raises(ApiError) as early:
                await manager.step(mission, 0, {"z": 2})
            assert early.value.status == 503 and early.value.code == "preparing"
            assert early.value.headers == {"Retry-After": "5"}
            assert mission.next_seq == 0
            # The link's wait: held until the solve is done, then decided.
            step = await asyncio.wait_for(
                manager.step(mission, 0, {"z": 2}, hold_while_preparing=True), WORK_TIMEOUT_S)
            assert step.action is not None and mission.state == "flying"
            assert manager.store.load_missions()[0].state == "flying"
        finally:
            await manager.close()
            manager.store.close()

    asyncio.run(scenario())


def test_concurrent_creations_of_one_model_share_one_solve_and_restart_finishes_it(tmp_path):
    # n = 3: the sharing and the restart do not depend on the solve's length.
    async def scenario():
        manager = _manager(tmp_path)
        await manager.start()
        try:
            missions = await asyncio.gather(*(manager.create(_paper(0.84, n=3))
                                              for _ in range(3)))
            assert [m.state for m, _ in missions] == ["preparing"] * 3
            steps = await asyncio.gather(*(manager.step(m, 0, {"z": 2}) for m, _ in missions))
            assert manager.solves.solves_started == 1
            assert len({s.action for s in steps}) == 1  # one model, one seed: one decision
            # The vectors are at hand now: a fourth mission is ready at once.
            fourth, _ = await manager.create(_paper(0.84, n=3))
            assert fourth.state == "ready"
            # Created preparing, then the service stops before the solve ends.
            pending, _ = await manager.create(_paper(0.86, n=3))
            assert pending.state == "preparing"
        finally:
            await manager.close()
            manager.store.close()
        # A restart picks the preparing mission up and solves it.
        again = _manager(tmp_path)
        again.load()
        assert again.missions[pending.id].state == "preparing"
        await again.start()
        try:
            step = await again.step(again.missions[pending.id], 0, {"z": 2})
            assert step.action is not None
        finally:
            await again.close()
            again.store.close()

    asyncio.run(scenario())


def _fail_to_solve(model):
    raise ValueError("p_move: the solver refuses this model (test)")


def test_a_failed_solve_fails_its_mission_with_the_reason(tmp_path, monkeypatch):
    monkeypatch.setattr(solves_module, "solve_model", _fail_to_solve)

    async def scenario():
        manager = _manager(tmp_path)
        # The failing solve in a thread: a spawned worker would not see the monkeypatch.
        threads = ThreadPoolExecutor(1)
        monkeypatch.setattr(manager.solves, "_executor", lambda: threads)
        await manager.start()
        try:
            mission, _ = await manager.create(_paper(0.85, n=5))
            assert mission.state == "preparing"
            with pytest.raises(ApiError) as ended:
                await manager.step(mission, 0, {"z": 2})
            assert ended.value.code == "mission_ended"
            assert mission.state == "failed"
            assert "offline solve failed" in mission.end_reason
            assert "the solver refuses this model" in mission.end_reason
            assert manager.store.load_missions()[0].state == "failed"
        finally:
            await manager.close()
            manager.store.close()
            threads.shutdown()

    asyncio.run(scenario())


def test_an_abort_gets_through_while_a_step_waits_for_the_solve(tmp_path):
    async def scenario():
        manager = _manager(tmp_path)
        await manager.start()
        try:
            mission, _ = await manager.create(_paper(0.87))
            waiting = asyncio.create_task(manager.step(mission, 0, {"z": 4}))
            await asyncio.sleep(0.2)
            assert not waiting.done()
            await asyncio.wait_for(manager.abort(mission), 5.0)
            with pytest.raises(ApiError) as ended:
                await asyncio.wait_for(waiting, 5.0)
            assert ended.value.code == "mission_ended" and mission.state == "aborted"
        finally:
            await manager.close()
            manager.store.close()

    asyncio.run(scenario())


def _solution(size: int) -> dict[str, np.ndarray]:
    return {"vectors": np.zeros((1, 1, size)), "actions": np.zeros((1, 1), dtype=np.int64),
            "counts": np.ones(1, dtype=np.int64)}


def test_the_vectors_folder_keeps_to_its_bound_least_recently_used_out_first(tmp_path):
    store = BoundedVectorStore(tmp_path, max_bytes=10**9)
    keys = [f"{i:032x}" for i in range(4)]
    for i, key in enumerate(keys):
        store.save(key, _solution(10_000))
        past = time.time() - 100 + i  # saved in this order, a second apart
        os.utime(store.path(key), (past, past))
    one = store.path(keys[0]).stat().st_size
    store.load(keys[0])  # the oldest is used again: now the most recent
    store.max_bytes = 3 * one
    store.save(f"{9:032x}", _solution(10_000))
    left = sorted(p.stem for p in tmp_path.glob("*.npz"))
    assert left == sorted([keys[0], keys[3], f"{9:032x}"]), left
    assert store.total_bytes() <= store.max_bytes


def test_vectors_that_do_not_fit_are_solved_again(tmp_path):
    manager = _manager(tmp_path)
    model = ModelConfig.from_dict({"variant": "paper", "n": 5, "p_move": 0.9})
    key = manager.solves.key_of(model)
    manager.solves.store.save(key, _solution(3))
    assert not manager.solves.available(key, model)
    manager.store.close()
