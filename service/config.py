"""Service settings, read from `UAV_SEARCH_*` environment variables.

`get_settings()` is cached so that every part of the app sees one object; tests
build their own `Settings(...)` and hand it to `create_app(settings)`.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

from pydantic import DirectoryPath, Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict


def default_db_path() -> Path:
    """The mission log's default home: the user's data folder (XDG on Linux)."""
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "uav-search" / "missions.sqlite3"


class Settings(BaseSettings):
    """Everything an operator may tune, with safe defaults for a laptop ground station."""

    model_config = SettingsConfigDict(env_prefix="UAV_SEARCH_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8765, ge=0, le=65535)
    db: Path = Field(default_factory=default_db_path, description="SQLite mission log")
    token: SecretStr | None = Field(
        None, description="operator token; when unset one is made at start and printed"
    )
    static_dir: Path = Path(__file__).resolve().parent / "static"
    # Worker threads that plan; one decision of one mission at a time each.
    # The numba kernels release the GIL, so this many decisions run in parallel.
    planning_threads: int = Field(default_factory=lambda: max(2, os.cpu_count() or 2), ge=1, le=256)
    # How soon a planning thread waiting for the GIL (between two kernel calls) gets it from
    # the event loop. Python's 5 ms made 50 ms decisions overrun by 30-40 ms on a busy
    # 2-core machine (benchmarks/load_service.py); 1 ms roughly halves that.
    gil_switch_ms: float = Field(1.0, gt=0.0, le=100.0)
    warmup: bool = Field(True, description="compile the planner before /readyz says ready")
    max_body_bytes: int = Field(1_048_576, ge=1024, description="request body and frame cap")
    max_connections: int = Field(512, ge=8, description="open HTTP and websocket connections; "
                                 "beyond, a new one is answered 503 `too_many_connections`")
    header_timeout_s: float = Field(5.0, gt=0, le=300, description="a connection that sends "
                                    "no complete request head this long after opening (or "
                                    "after its last answer) is closed")
    max_active_missions: int = Field(64, ge=1, description="missions ready or flying at once")
    # Caps on what one mission may ask of the machine (the planner's own limits are wider).
    max_time_ms: float = Field(10_000.0, gt=0)
    max_simulations: int = Field(2_000_000, ge=1)
    max_nodes: int = Field(1_000_000, ge=16, description="about 200 bytes a node")
    max_particles: int = Field(1_000_000, ge=10)
    max_decision_s: float = Field(10.0, gt=0, description="the longest one decision may take: "
                                  "a mission whose estimated worst decision is longer is "
                                  "refused (422), and a search still running then is stopped")
    cost_scale: float = Field(1.0, gt=0, description="multiplies the decision-cost estimate "
                              "(measured on a 2-core reference machine): >1 on a slower one")
    drain_s: float = Field(3.0, ge=0, description="on SIGTERM, decisions in flight get this "
                           "long to finish; the rest are cancelled (not logged: retried)")
    rebuild_wait_s: float = Field(30.0, ge=0, description="a step for a mission still replaying "
                                  "its log after a restart waits this long, then gets 503")
    max_telemetry_bytes: int = Field(16_384, ge=256, description="a telemetry frame's cap: it "
                                     "goes to every watcher, several times a second")
    event_queue_size: int = Field(256, ge=8, description="frames buffered per watcher")
    solve_workers: int = Field(1, ge=1, le=64, description="worker processes that solve offline "
                               "vectors for new models (never a planning thread)")
    vector_max_bytes: int = Field(256 * 2**20, ge=0, description="size bound of the vectors "
                                  "folder; beyond, the least recently used files are removed")
    prepare_wait_s: float = Field(30.0, ge=0, description="a first step for a mission still "
                                  "`preparing` (its vectors solving) waits this long, then "
                                  "gets 503 `preparing` with Retry-After")
    prepare_retry_after_s: int = Field(5, ge=1, description="Retry-After of that 503")
    vector_dir: Path | None = Field(None, description="folder where solved offline vectors "
                                    "are kept (POMCP's default leaf on the paper variant); "
                                    "unset: 'vectors' beside the mission log")
    # alpha-vectors missions name a file in this folder (bare names only); unset: no such missions.
    policy_dir: DirectoryPath | None = Field(None, description="folder of SARSOP .policy files "
                                             "that alpha-vectors missions may fly")

    # The page's offline map background: XYZ tiles, {z}/{x}/{y}.png, never fetched elsewhere.
    tiles_dir: DirectoryPath | None = Field(None, description="folder of map tiles "
                                            "({z}/{x}/{y}.png) the page draws under the grid")

    @property
    def vector_folder(self) -> Path:
        return self.vector_dir if self.vector_dir is not None else self.db.parent / "vectors"


@lru_cache
def get_settings() -> Settings:
    return Settings()
