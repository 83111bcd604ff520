"""The mission log: SQLite through the standard library, one file, WAL journal.

Every step is committed (and fsynced: `synchronous=FULL`) before its decision is
answered, so a decision the drone has seen is always in the log, and after a
crash the log is the truth the service rebuilds from. Tokens are stored as
SHA-256 digests only.

One connection, guarded by a lock: calls come from worker threads (never the
event loop, a commit can wait on the disk).
"""

from __future__ import annotations

import fcntl
import json
import os
import sqlite3
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 2

# Steps in arrival order (`arrival`, per mission from 0, across its drones); `drone` is the
# drone of a team mission, NULL for a single drone's step (whose arrival is its seq). A
# drone's seq is unique: `ifnull` makes the single drone's NULL one key.
_SCHEMA = """
CREATE TABLE IF NOT EXISTS missions (
    id           TEXT PRIMARY KEY,
    created_at   REAL NOT NULL,
    updated_at   REAL NOT NULL,
    config       TEXT NOT NULL,
    token_sha256 TEXT NOT NULL,
    state        TEXT NOT NULL,
    ended_at     REAL,
    end_reason   TEXT,
    final_belief TEXT
);
CREATE TABLE IF NOT EXISTS steps (
    mission_id  TEXT NOT NULL REFERENCES missions(id),
    arrival     INTEGER NOT NULL,
    drone       INTEGER,
    seq         INTEGER NOT NULL,
    observation TEXT NOT NULL,
    action      INTEGER,
    state       TEXT NOT NULL,
    stats       TEXT NOT NULL,
    received_at REAL NOT NULL,
    decided_at  REAL NOT NULL,
    PRIMARY KEY (mission_id, arrival)
);
CREATE UNIQUE INDEX IF NOT EXISTS steps_by_drone ON steps (mission_id, ifnull(drone, 0), seq);
CREATE TABLE IF NOT EXISTS events (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    mission_id  TEXT NOT NULL REFERENCES missions(id),
    at          REAL NOT NULL,
    source      TEXT NOT NULL,
    event       TEXT NOT NULL,
    data        TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS events_by_mission ON events (mission_id, id);
-- The belief each decision was planned from, as the watchers got it with the step, by the
-- step's arrival (so by its drone and seq). A table of its own: a log written without it
-- opens as it is (its steps have no belief to serve).
CREATE TABLE IF NOT EXISTS step_beliefs (
    mission_id  TEXT NOT NULL,
    arrival     INTEGER NOT NULL,
    grid        TEXT NOT NULL,
    PRIMARY KEY (mission_id, arrival),
    FOREIGN KEY (mission_id, arrival) REFERENCES steps(mission_id, arrival)
);
-- A team drone's end that is not a step: stopped by the operator, or landed (its cell and
-- reservation freed). `after`: the mission's steps logged before it, so that a replay
-- frees the cell where the live service did.
CREATE TABLE IF NOT EXISTS drone_ends (
    mission_id  TEXT NOT NULL REFERENCES missions(id),
    drone       INTEGER NOT NULL,
    state       TEXT NOT NULL,
    after       INTEGER NOT NULL,
    at          REAL NOT NULL,
    reason      TEXT,
    PRIMARY KEY (mission_id, drone, state)
);
"""

# A log of schema 1 (steps keyed by seq alone, one drone): its steps and beliefs copied
# into the tables above, each step's arrival its seq. One transaction: all or nothing.
_MIGRATE_FROM_1 = """
BEGIN IMMEDIATE;
ALTER TABLE steps RENAME TO steps_v1;
ALTER TABLE step_beliefs RENAME TO step_beliefs_v1;
""" + _SCHEMA + """
INSERT INTO steps (mission_id, arrival, drone, seq, observation, action, state, stats,
                   received_at, decided_at)
    SELECT mission_id, seq, NULL, seq, observation, action, state, stats, received_at,
           decided_at FROM steps_v1;
INSERT INTO step_beliefs (mission_id, arrival, grid)
    SELECT mission_id, seq, grid FROM step_beliefs_v1;
DROP TABLE step_beliefs_v1;
DROP TABLE steps_v1;
COMMIT;
"""


@dataclass
class StoredEvent:
    """An event of a mission's log: an operator's command (`source` "operator", its row id is
    the command's id) or what the drone's agent reported (`source` "agent")."""

    id: int
    at: float
    source: str
    event: str
    data: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "at": self.at, "source": self.source, "event": self.event,
                "data": self.data}


class StoreError(RuntimeError):
    """The log refused a write (a bug upstream: e.g. a seq written twice), or cannot be opened."""


class StoreInUse(StoreError):
    """Another service process has this mission log open."""


@dataclass
class StoredStep:
    """One decision as logged. `drone`: its drone in a team mission (each drone counts its
    own `seq` from 0); None for a single drone's step."""

    seq: int
    observation: dict[str, Any]
    action: int | None
    state: str
    stats: dict[str, Any]
    received_at: float
    decided_at: float
    drone: int | None = None

    def to_json(self) -> dict[str, Any]:
        head: dict[str, Any] = {"seq": self.seq}
        if self.drone is not None:
            head["drone"] = self.drone
        return {
            **head, "observation": self.observation, "action": self.action,
            "state": self.state, "stats": self.stats,
            "received_at": self.received_at, "decided_at": self.decided_at,
        }


@dataclass
class StoredDroneEnd:
    """A team drone's end that is not a step: `stopped` (by the operator) or `landed` (its
    cell freed), after the mission's first `after` steps."""

    drone: int
    state: str
    after: int
    at: float
    reason: str | None = None


@dataclass
class StoredMission:
    id: str
    created_at: float
    updated_at: float
    config: dict[str, Any]
    token_sha256: str
    state: str
    ended_at: float | None = None
    end_reason: str | None = None
    final_belief: list[list[float]] | None = None
    steps: list[StoredStep] = field(default_factory=list)
    drone_ends: list[StoredDroneEnd] = field(default_factory=list)
    # Why a row of this mission could not be read (its steps are then those before it).
    unreadable: str | None = None


_STEP_BELIEFS_V1 = ("CREATE TABLE step_beliefs (mission_id TEXT NOT NULL, seq INTEGER NOT NULL,"
                    " grid TEXT NOT NULL, PRIMARY KEY (mission_id, seq))")


def _columns(db: sqlite3.Connection, table: str) -> set[str]:
    """The columns of `table` (none: no such table)."""
    return {row[1] for row in db.execute(f"PRAGMA table_info({table})")}


def _dumps(value: Any) -> str:
    # allow_nan=False: a NaN in a stats dict would make the log unreadable as JSON.
    return json.dumps(value, separators=(",", ":"), allow_nan=False, default=_json_default)


def _json_default(value: Any) -> Any:
    # numpy scalars and arrays from the planner's stats.
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"cannot store {type(value).__name__} in the log")


class MissionStore:
    """The SQLite mission log."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._owner_fd: int | None = None
        try:
            if str(path) != ":memory:":
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._take_ownership()
            self._db = self._open(path)
        except (OSError, sqlite3.Error) as error:
            self._release()
            raise StoreError(f"{path}: cannot open the mission log: {error}") from error
        except BaseException:
            self._release()
            raise

    @staticmethod
    def _open(path: Path | str) -> sqlite3.Connection:
        db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        try:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=FULL")
            db.execute("PRAGMA foreign_keys=ON")
            db.execute("PRAGMA busy_timeout=5000")
            version = db.execute("PRAGMA user_version").fetchone()[0]
            if version not in (0, 1, SCHEMA_VERSION):
                raise StoreError(f"{path}: mission log schema {version}, this service reads "
                                 f"{SCHEMA_VERSION} (and migrates 1)")
            step_columns = _columns(db, "steps")
            if step_columns and "arrival" not in step_columns:
                if not _columns(db, "step_beliefs"):
                    db.execute(_STEP_BELIEFS_V1)  # a log older than the beliefs: none to copy
                try:
                    db.executescript(_MIGRATE_FROM_1)
                except BaseException:
                    if db.in_transaction:
                        db.execute("ROLLBACK")
                    raise
            db.executescript(_SCHEMA)
            db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        except BaseException:
            db.close()
            raise
        return db

    def _take_ownership(self) -> None:
        """One service per log: two would each keep their own idea of the missions in memory.
        The lock is the kernel's (flock), so it goes with the process, SIGKILL included."""
        lock_path = self.path.with_name(self.path.name + ".lock")
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StoreInUse(f"{self.path} is in use by another uav-search service") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._owner_fd = fd

    def _release(self) -> None:
        if self._owner_fd is not None:
            os.close(self._owner_fd)  # releases the flock
            self._owner_fd = None

    def close(self) -> None:
        with self._lock:
            self._db.close()
            self._release()

    def journal_mode(self) -> str:
        with self._lock:
            return str(self._db.execute("PRAGMA journal_mode").fetchone()[0])

    def create_mission(self, mission: StoredMission) -> None:
        with self._lock, self._db:
            self._db.execute("BEGIN IMMEDIATE")
            self._db.execute(
                "INSERT INTO missions (id, created_at, updated_at, config, token_sha256, state)"
                " VALUES (?, ?, ?, ?, ?, ?)",
                (mission.id, mission.created_at, mission.updated_at, _dumps(mission.config),
                 mission.token_sha256, mission.state),
            )

    def record_step(self, mission_id: str, step: StoredStep, *, end_reason: str | None = None,
                    final_belief: list[list[float]] | None = None,
                    belief: list[list[float]] | None = None) -> None:
        """Append one step (and the belief it was planned from) and move the mission to the
        step's state, in one transaction."""
        ended = step.state not in ("preparing", "ready", "flying")
        try:
            with self._lock, self._db:
                self._db.execute("BEGIN IMMEDIATE")
                arrival = self._count_steps(mission_id)
                self._db.execute(
                    "INSERT INTO steps (mission_id, arrival, drone, seq, observation, action,"
                    " state, stats, received_at, decided_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (mission_id, arrival, step.drone, step.seq, _dumps(step.observation),
                     step.action, step.state, _dumps(step.stats), step.received_at,
                     step.decided_at),
                )
                if belief is not None:
                    self._db.execute(
                        "INSERT INTO step_beliefs (mission_id, arrival, grid) VALUES (?, ?, ?)",
                        (mission_id, arrival, _dumps(belief)))
                self._db.execute(
                    "UPDATE missions SET state = ?, updated_at = ?, ended_at = ?, end_reason = ?,"
                    " final_belief = ? WHERE id = ?",
                    (step.state, step.decided_at, step.decided_at if ended else None, end_reason,
                     _dumps(final_belief) if final_belief is not None else None, mission_id),
                )
        except sqlite3.IntegrityError as error:
            of = f" of drone {step.drone}" if step.drone is not None else ""
            raise StoreError(f"mission {mission_id}: cannot log seq {step.seq}{of}: "
                             f"{error}") from error

    def _count_steps(self, mission_id: str) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM steps WHERE mission_id = ?",
                                    (mission_id,)).fetchone()[0])

    def record_drone_end(self, mission_id: str, drone: int, state: str, at: float,
                         reason: str | None = None,
                         mission_end: tuple[str, str] | None = None,
                         final_belief: list[list[float]] | None = None) -> StoredDroneEnd:
        """A team drone's end (`stopped`, `landed`) after the steps logged so far; with
        `mission_end` (state, reason), the mission's end too (and its final belief), in one
        transaction."""
        try:
            with self._lock, self._db:
                self._db.execute("BEGIN IMMEDIATE")
                after = self._count_steps(mission_id)
                self._db.execute(
                    "INSERT INTO drone_ends (mission_id, drone, state, after, at, reason)"
                    " VALUES (?, ?, ?, ?, ?, ?)", (mission_id, drone, state, after, at, reason))
                if mission_end is not None:
                    self._db.execute(
                        "UPDATE missions SET state = ?, updated_at = ?, ended_at = ?,"
                        " end_reason = ?, final_belief = COALESCE(?, final_belief) WHERE id = ?",
                        (mission_end[0], at, at, mission_end[1],
                         _dumps(final_belief) if final_belief is not None else None,
                         mission_id))
        except sqlite3.IntegrityError as error:
            raise StoreError(f"mission {mission_id}: cannot log drone {drone} {state}: "
                             f"{error}") from error
        return StoredDroneEnd(drone=drone, state=state, after=after, at=at, reason=reason)

    def end_mission(self, mission_id: str, state: str, at: float, reason: str | None,
                    final_belief: list[list[float]] | None = None) -> None:
        """Move a mission to an end state without a step (abort, a failed rebuild)."""
        with self._lock, self._db:
            self._db.execute("BEGIN IMMEDIATE")
            self._db.execute(
                "UPDATE missions SET state = ?, updated_at = ?, ended_at = ?, end_reason = ?,"
                " final_belief = COALESCE(?, final_belief) WHERE id = ?",
                (state, at, at, reason,
                 _dumps(final_belief) if final_belief is not None else None, mission_id),
            )

    def set_state(self, mission_id: str, state: str, at: float) -> None:
        """Move an active mission to another active state (`preparing` to `ready`)."""
        with self._lock, self._db:
            self._db.execute("BEGIN IMMEDIATE")
            self._db.execute("UPDATE missions SET state = ?, updated_at = ? WHERE id = ?",
                             (state, at, mission_id))

    def record_event(self, mission_id: str, at: float, source: str, event: str,
                     data: dict[str, Any]) -> int:
        """Append an event to the mission's log; its id (increasing, never reused)."""
        with self._lock, self._db:
            self._db.execute("BEGIN IMMEDIATE")
            cursor = self._db.execute(
                "INSERT INTO events (mission_id, at, source, event, data) VALUES (?, ?, ?, ?, ?)",
                (mission_id, at, source, event, _dumps(data)))
            assert cursor.lastrowid is not None
            return int(cursor.lastrowid)

    def update_event(self, event_id: int, data: dict[str, Any]) -> None:
        with self._lock, self._db:
            self._db.execute("BEGIN IMMEDIATE")
            self._db.execute("UPDATE events SET data = ? WHERE id = ?", (_dumps(data), event_id))

    def events(self, mission_id: str, limit: int | None = None) -> list[StoredEvent]:
        """The mission's events, oldest first (`limit`: only the last ones); unreadable rows
        are skipped (an event is a record, never needed to fly)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT id, at, source, event, data FROM events WHERE mission_id = ?"
                " ORDER BY id DESC LIMIT ?", (mission_id, -1 if limit is None else limit),
            ).fetchall()
        events = []
        for r in reversed(rows):
            try:
                data = json.loads(r[4])
            except ValueError:
                continue
            if isinstance(data, dict):
                events.append(StoredEvent(id=r[0], at=r[1], source=r[2], event=r[3], data=data))
        return events

    def count_events(self, mission_id: str, source: str) -> int:
        with self._lock:
            return int(self._db.execute(
                "SELECT COUNT(*) FROM events WHERE mission_id = ? AND source = ?",
                (mission_id, source)).fetchone()[0])

    def load_missions(self) -> list[StoredMission]:
        """Every mission with its steps, oldest first."""
        with self._lock:
            rows = self._db.execute(
                "SELECT id, created_at, updated_at, config, token_sha256, state, ended_at,"
                " end_reason, final_belief FROM missions ORDER BY created_at, id"
            ).fetchall()
            missions = [self._mission_from_row(r) for r in rows]
            for mission in missions:
                try:
                    for step in self._steps(mission.id):
                        mission.steps.append(step)
                except (ValueError, TypeError, KeyError) as error:
                    seq = len(mission.steps)
                    mission.unreadable = mission.unreadable or f"step row seq {seq}: {error}"
                mission.drone_ends = self._drone_ends(mission.id)
        return missions

    def _drone_ends(self, mission_id: str) -> list[StoredDroneEnd]:
        rows = self._db.execute(
            "SELECT drone, state, after, at, reason FROM drone_ends WHERE mission_id = ?"
            " ORDER BY after, at", (mission_id,)).fetchall()
        return [StoredDroneEnd(drone=r[0], state=r[1], after=r[2], at=r[3], reason=r[4])
                for r in rows]

    def drone_ends(self, mission_id: str) -> list[StoredDroneEnd]:
        with self._lock:
            return self._drone_ends(mission_id)

    @staticmethod
    def _mission_from_row(r: tuple[Any, ...]) -> StoredMission:
        """A mission row; one that cannot be parsed comes back with `unreadable` set (one bad
        row must not stop the service: that mission fails, the others fly)."""
        try:
            config = json.loads(r[3])
            if not isinstance(config, dict):
                raise ValueError("config: not a JSON object")
            final_belief = json.loads(r[8]) if r[8] is not None else None
            return StoredMission(id=r[0], created_at=r[1], updated_at=r[2], config=config,
                                 token_sha256=r[4], state=r[5], ended_at=r[6], end_reason=r[7],
                                 final_belief=final_belief)
        except (ValueError, TypeError) as error:
            return StoredMission(id=str(r[0]), created_at=float(r[1] or 0.0),
                                 updated_at=float(r[2] or 0.0), config={},
                                 token_sha256=str(r[4]), state=str(r[5]), ended_at=r[6],
                                 end_reason=r[7], unreadable=f"mission row: {error}")

    def _steps(self, mission_id: str) -> Iterator[StoredStep]:
        cursor = self._db.execute(
            "SELECT seq, observation, action, state, stats, received_at, decided_at, drone"
            " FROM steps WHERE mission_id = ? ORDER BY arrival",
            (mission_id,),
        )
        for r in cursor:
            observation, stats = json.loads(r[1]), json.loads(r[4])
            if not isinstance(observation, dict) or not isinstance(stats, dict):
                raise ValueError("observation and stats must be JSON objects")
            yield StoredStep(seq=r[0], observation=observation, action=r[2], state=r[3],
                             stats=stats, received_at=r[5], decided_at=r[6], drone=r[7])

    def steps(self, mission_id: str) -> list[StoredStep]:
        with self._lock:
            return list(self._steps(mission_id))

    def step_belief(self, mission_id: str, seq: int, drone: int | None = None
                    ) -> list[list[float]] | None:
        """The belief decision `seq` (of `drone`, in a team mission) was planned from, or None
        when the log has none."""
        with self._lock:
            row = self._db.execute(
                "SELECT b.grid FROM steps s JOIN step_beliefs b ON b.mission_id = s.mission_id"
                " AND b.arrival = s.arrival WHERE s.mission_id = ? AND s.drone IS ?"
                " AND s.seq = ?", (mission_id, drone, seq)).fetchone()
        return json.loads(row[0]) if row is not None else None
