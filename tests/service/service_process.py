"""A real `uav-search serve` on 127.0.0.1 in a subprocess, for the service tests (the
fixtures in this folder's conftest use it; a test module imports it from here, since every
test folder has a module named `conftest`)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
from service_helpers import OPERATOR_TOKEN
from solved_vectors import copy_solved_vectors
from waits import WORK_TIMEOUT_S, http_timeout

REPO_ROOT = Path(__file__).resolve().parents[2]
# A cold numba cache compiles the planner at start (slow on a busy CI): only pytest's own
# per-test bound stops it.
READY_TIMEOUT_S = 0.9 * WORK_TIMEOUT_S


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class ServiceProcess:
    """`python -m uav_search serve` in a subprocess, on loopback, with its own log file."""

    def __init__(self, db: Path, log: Path, token: str | None = OPERATOR_TOKEN,
                 env: dict[str, str] | None = None, vectors_from: Path | None = None) -> None:
        """`vectors_from`: solved vectors copied into the service's vector folder (beside
        `db`) before it starts, as if it had solved those models before."""
        self.db, self.log_path, self.token = db, log, token
        self.extra_env = env or {}
        self.vectors_from = vectors_from
        self.port = 0
        self.process: subprocess.Popen[bytes] | None = None

    @classmethod
    def started_in(cls, folder: Path, env: dict[str, str]) -> ServiceProcess:
        """Another service, started with its log and database in `folder` and `env`'s
        settings (a policy or tile folder), beside a module's plain one."""
        return cls(folder / "missions.sqlite3", folder / "service.log", env=env).start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def start(self, wait: bool = True) -> ServiceProcess:
        if self.vectors_from is not None:
            copy_solved_vectors(self.vectors_from, self.db.parent / "vectors")
        self.port = free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("UAV_SEARCH_")}
        env.update(self.extra_env)
        if self.token is not None:
            env["UAV_SEARCH_TOKEN"] = self.token
        env.setdefault("UAV_SEARCH_PLANNING_THREADS", "4")
        # A first step waits for an offline solve as long as a test waits for any work.
        env.setdefault("UAV_SEARCH_PREPARE_WAIT_S", str(WORK_TIMEOUT_S))
        log = self.log_path.open("ab")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "uav_search", "serve", "--host", "127.0.0.1",
             "--port", str(self.port), "--db", str(self.db)],
            cwd=REPO_ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
        )
        log.close()
        if wait:
            self.wait_ready()
        return self

    def wait_ready(self, timeout: float = READY_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.process is not None
            if self.process.poll() is not None:
                raise RuntimeError(f"service exited with {self.process.returncode}:\n{self.output()}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        # Not left running: a later test would see its Popen collected while alive.
        self.kill()
        raise TimeoutError(f"service not ready after {timeout} s:\n{self.output()}")

    def output(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def kill(self) -> None:
        """SIGKILL: no shutdown handler runs, as in a crash or an OOM kill."""
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)
            self.process.wait(timeout=30)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.kill()

    def client(self, token: str | None = OPERATOR_TOKEN) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token is not None else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=http_timeout())
