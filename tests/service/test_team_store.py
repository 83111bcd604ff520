"""The log of team missions: steps with their drone in arrival order, beliefs per (drone,
seq), drones' ends; and a log of schema 1 migrated with its steps and beliefs readable."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from service.auth import token_digest
from service.store import SCHEMA_VERSION, MissionStore, StoredMission, StoredStep, StoreError

# The tables of schema 1, as a service before team missions wrote them.
SCHEMA_1 = """
CREATE TABLE missions (id TEXT PRIMARY KEY, created_at REAL NOT NULL, updated_at REAL NOT NULL,
    config TEXT NOT NULL, token_sha256 TEXT NOT NULL, state TEXT NOT NULL, ended_at REAL,
    end_reason TEXT, final_belief TEXT);
CREATE TABLE steps (mission_id TEXT NOT NULL REFERENCES missions(id), seq INTEGER NOT NULL,
    observation TEXT NOT NULL, action INTEGER, state TEXT NOT NULL, stats TEXT NOT NULL,
    received_at REAL NOT NULL, decided_at REAL NOT NULL, PRIMARY KEY (mission_id, seq));
CREATE TABLE events (id INTEGER PRIMARY KEY AUTOINCREMENT,
    mission_id TEXT NOT NULL REFERENCES missions(id), at REAL NOT NULL, source TEXT NOT NULL,
    event TEXT NOT NULL, data TEXT NOT NULL);
CREATE TABLE step_beliefs (mission_id TEXT NOT NULL, seq INTEGER NOT NULL, grid TEXT NOT NULL,
    PRIMARY KEY (mission_id, seq), FOREIGN KEY (mission_id, seq) REFERENCES steps(mission_id, seq));
PRAGMA user_version=1;
"""


def _mission(mission_id: str = "t1") -> StoredMission:
    return StoredMission(id=mission_id, created_at=1.0, updated_at=1.0,
                         config={"model": {"variant": "field", "n": 5}, "planner": {}},
                         token_sha256=token_digest("drone"), state="ready")


def _step(seq: int, drone: int | None, action: int | None = 6) -> StoredStep:
    return StoredStep(seq=seq, observation={"x": 1, "y": 1, "z": 2, "detection": None},
                      action=action, state="flying", stats={"reserved": []},
                      received_at=2.0 + seq, decided_at=2.5 + seq, drone=drone)


def test_team_steps_come_back_in_arrival_order_with_their_drone(tmp_path: Path):
    path = tmp_path / "m.sqlite3"
    store = MissionStore(path)
    store.create_mission(_mission())
    arrivals = [(0, 0), (1, 0), (1, 1), (0, 1), (1, 2)]  # (drone, seq)
    for i, (drone, seq) in enumerate(arrivals):
        store.record_step("t1", _step(seq, drone), belief=[[float(i)]])
    with pytest.raises(StoreError, match="seq 1 of drone 0"):
        store.record_step("t1", _step(1, 0))
    end = store.record_drone_end("t1", 1, "landed", 9.0, "landed")
    assert end.after == len(arrivals)
    store.close()

    store = MissionStore(path)
    (loaded,) = store.load_missions()
    assert [(s.drone, s.seq) for s in loaded.steps] == arrivals
    assert loaded.steps[2].to_json()["drone"] == 1
    assert [(e.drone, e.state, e.after) for e in loaded.drone_ends] == [(1, "landed", 5)]
    for i, (drone, seq) in enumerate(arrivals):
        assert store.step_belief("t1", seq, drone) == [[float(i)]]
    assert store.step_belief("t1", 3, 0) is None
    with pytest.raises(StoreError):
        store.record_drone_end("t1", 1, "landed", 10.0)


def test_a_drones_end_can_end_the_mission_in_the_same_write(tmp_path: Path):
    store = MissionStore(tmp_path / "m.sqlite3")
    store.create_mission(_mission())
    store.record_step("t1", _step(0, 0))
    store.record_drone_end("t1", 0, "stopped", 5.0, "stopped by the operator",
                           ("exhausted", "every drone done"), [[1.0]])
    (loaded,) = store.load_missions()
    assert (loaded.state, loaded.end_reason, loaded.ended_at) == ("exhausted",
                                                                  "every drone done", 5.0)
    assert loaded.final_belief == [[1.0]]


def test_a_single_drones_step_has_no_drone_and_its_seq_is_still_unique(tmp_path: Path):
    store = MissionStore(tmp_path / "m.sqlite3")
    store.create_mission(_mission())
    store.record_step("t1", _step(0, None), belief=[[0.5]])
    with pytest.raises(StoreError):
        store.record_step("t1", _step(0, None))
    (step,) = store.steps("t1")
    assert step.drone is None and "drone" not in step.to_json()
    assert store.step_belief("t1", 0) == [[0.5]]


def test_a_log_of_schema_1_is_migrated_and_reads_as_it_was(tmp_path: Path):
    path = tmp_path / "old.sqlite3"
    with sqlite3.connect(path) as db:
        db.executescript(SCHEMA_1)
        db.execute("INSERT INTO missions VALUES ('m1', 1.0, 2.0, ?, 'digest', 'flying', NULL,"
                   " NULL, NULL)", (json.dumps({"model": {"n": 7}, "planner": {}}),))
        for seq in range(3):
            db.execute("INSERT INTO steps VALUES ('m1', ?, '{\"z\": 4}', 5, 'flying', '{}',"
                       " ?, ?)", (seq, 3.0 + seq, 3.5 + seq))
            db.execute("INSERT INTO step_beliefs VALUES ('m1', ?, ?)",
                       (seq, json.dumps([[float(seq)]])))
    store = MissionStore(path)
    (loaded,) = store.load_missions()
    assert [s.to_json() for s in loaded.steps] == [
        {"seq": seq, "observation": {"z": 4}, "action": 5, "state": "flying", "stats": {},
         "received_at": 3.0 + seq, "decided_at": 3.5 + seq} for seq in range(3)]
    assert [store.step_belief("m1", seq) for seq in range(3)] == [[[0.0]], [[1.0]], [[2.0]]]
    store.record_step("m1", StoredStep(seq=3, observation={"z": 4}, action=5, state="flying",
                                       stats={}, received_at=7.0, decided_at=7.5),
                      belief=[[3.0]])
    with pytest.raises(StoreError):
        store.record_step("m1", StoredStep(seq=2, observation={"z": 4}, action=5,
                                           state="flying", stats={}, received_at=8.0,
                                           decided_at=8.5))
    store.close()
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert db.execute("PRAGMA foreign_key_check").fetchall() == []
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert not {"steps_v1", "step_beliefs_v1"} & tables
    assert [s.seq for s in MissionStore(path).steps("m1")] == [0, 1, 2, 3]


def test_a_log_older_than_step_beliefs_is_migrated_too(tmp_path: Path):
    path = tmp_path / "older.sqlite3"
    with sqlite3.connect(path) as db:
        db.executescript(SCHEMA_1.split("CREATE TABLE step_beliefs")[0])
        db.execute("INSERT INTO missions VALUES ('m1', 1.0, 2.0, '{}', 'd', 'flying', NULL,"
                   " NULL, NULL)")
        db.execute("INSERT INTO steps VALUES ('m1', 0, '{}', 5, 'flying', '{}', 3.0, 3.5)")
    store = MissionStore(path)
    assert [s.seq for s in store.steps("m1")] == [0]
    assert store.step_belief("m1", 0) is None
