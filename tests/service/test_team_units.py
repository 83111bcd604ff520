"""A team mission's faults, in-process: a planner that raises, a log that refuses a write."""

from __future__ import annotations

import asyncio
import sqlite3
from pathlib import Path

import pytest
from pydantic import SecretStr
from team_helpers import TEAM_MODEL, TeamSim, team_body
from waits import WORK_TIMEOUT_S

from planner.config import ACTION_NAMES
from planner.team_policy import TeamPolicy
from service.config import Settings
from service.errors import ApiError
from service.manager import MissionManager
from service.metrics import ServiceMetrics
from service.schemas import MissionCreate
from service.store import MissionStore

STARTS = [{"x": 0, "y": 0, "z": 3}, {"x": 6, "y": 6, "z": 3}]


def _manager(db: Path) -> MissionManager:
    settings = Settings(db=db, token=SecretStr("op"), warmup=False,
                        prepare_wait_s=WORK_TIMEOUT_S, vector_dir=db.parent / "vectors")
    return MissionManager(MissionStore(settings.db), settings, ServiceMetrics())


async def _started(db: Path) -> MissionManager:
    manager = _manager(db)
    manager.load()
    await manager.start()
    return manager


async def _fly(manager, mission, sim, drones, steps):
    """`steps` drone steps in `drones` order; the decisions."""
    decisions = []
    for drone in drones[:steps]:
        slot = mission.team.slots[drone]
        seq = slot.next_seq
        observation = sim.start(drone) if seq == 0 else sim.step(
            drone, ACTION_NAMES[slot.steps[-1].action])
        decisions.append(await manager.step(mission, seq, observation, drone=drone))
    return decisions


def test_a_planner_fault_makes_the_drone_look_and_the_log_replays_past_it(tmp_path, monkeypatch):
    db = tmp_path / "m.sqlite3"

    async def scenario():
        manager = await _started(db)
        mission, tokens = await manager.create(MissionCreate.model_validate(
            team_body(2, starts=STARTS, simulations=100)))
        assert len(tokens) == 2
        sim = TeamSim(TEAM_MODEL, [[c["x"], c["y"], c["z"]] for c in STARTS], (3, 3), seed=2)
        await _fly(manager, mission, sim, [0, 1, 0], 3)
        real_act = TeamPolicy.act

        def broken(self, drone):
            raise RuntimeError("a planner bug")

        monkeypatch.setattr(TeamPolicy, "act", broken)
        (faulted,) = await _fly(manager, mission, sim, [1], 1)
        assert ACTION_NAMES[faulted.action] == "look" and faulted.state == "flying"
        assert faulted.stats["fallback"] == "look"
        assert "a planner bug" in faulted.stats["planner_error"]
        assert mission.policy_stale
        monkeypatch.setattr(TeamPolicy, "act", real_act)
        after = await _fly(manager, mission, sim, [0, 1, 0], 3)
        assert all(d.action is not None and "fallback" not in d.stats for d in after)
        assert not mission.policy_stale
        # The rebuild at the step after the fault replayed every logged decision but the
        # fault's; one rebuilt from the log anew ends where the live planner is.
        assert manager.metrics.replay_mismatches.value() == 0
        live = mission.policy
        await manager.close()
        manager.store.close()
        restarted = await _started(db)
        again = restarted.missions[mission.id]
        await restarted.planning.run(restarted.replayer.rebuild, again)
        assert restarted.metrics.replay_mismatches.value() == 0
        assert again.policy.cells == live.cells
        assert again.policy.reservations == live.reservations
        assert (again.policy.belief() == live.belief()).all()
        await restarted.close()
        restarted.store.close()

    asyncio.run(scenario())


def test_a_failed_log_write_is_503_changes_nothing_and_the_retry_decides_the_same(tmp_path,
                                                                                    monkeypatch):
    async def scenario():
        manager = await _started(tmp_path / "m.sqlite3")
        body = MissionCreate.model_validate(team_body(2, starts=STARTS, simulations=100))
        mission, _ = await manager.create(body)
        reference, _ = await manager.create(body)
        sims = [TeamSim(TEAM_MODEL, [[c["x"], c["y"], c["z"]] for c in STARTS], (3, 3), seed=5)
                for _ in range(2)]
        await _fly(manager, mission, sims[0], [0, 1], 2)
        await _fly(manager, reference, sims[1], [0, 1], 2)
        real_write = manager.store.record_step

        def broken(*args, **kwargs):
            raise sqlite3.OperationalError("disk I/O error")

        monkeypatch.setattr(manager.store, "record_step", broken)
        observation = sims[0].step(0, ACTION_NAMES[mission.team.slots[0].steps[-1].action])
        with pytest.raises(ApiError) as failed:
            await manager.step(mission, 1, observation, drone=0)
        assert failed.value.code == "log_unavailable"
        assert mission.policy_stale and mission.team.slots[0].next_seq == 1
        assert len(mission.steps) == 2
        monkeypatch.setattr(manager.store, "record_step", real_write)
        retried = await manager.step(mission, 1, observation, drone=0)
        (expected,) = await _fly(manager, reference, sims[1], [0], 1)
        assert (retried.action, retried.stats["reserved"]) == (expected.action,
                                                               expected.stats["reserved"])
        assert [(s.drone, s.seq) for s in manager.store.steps(mission.id)] == [(0, 0), (1, 0),
                                                                              (0, 1)]
        await manager.close()
        manager.store.close()

    asyncio.run(scenario())
