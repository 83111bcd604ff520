"""Helpers of the browser tests: the service as the tests drive it, a simulated flight."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from waits import WORK_TIMEOUT_S, http_timeout

REPO = Path(__file__).resolve().parents[2]
OPERATOR_TOKEN = "web-test-operator-token"
# The first start compiles the planner's kernels (a cold numba cache, slow on a busy CI):
# only pytest's own per-test bound stops it.
START_TIMEOUT_S = 0.9 * WORK_TIMEOUT_S


def overlay_pixel_at(page: Any, attribute: str = "drone", index: int = 0) -> tuple[int, int, int]:
    """The overlay's colour just off the centre of a drone's cell, as the page placed it: the
    cell in the overlay canvas's `data-drone` ("x,y,z"), or entry `index` of `data-team`
    ("x,y,z;x,y,z"). Off the centre: the level's digit is drawn there."""
    return tuple(page.evaluate(
        """([attribute, index]) => {
          const canvas = document.getElementById('overlay-layer');
          const [x, y] = canvas.dataset[attribute].split(';')[index].split(',').map(Number);
          const n = Number(document.getElementById('belief-layer').dataset.n);
          const ratio = canvas.width / canvas.clientWidth;
          const margin = { left: 26, bottom: 22, top: 8, right: 8 };
          const size = Math.min(canvas.clientWidth - margin.left - margin.right,
                                canvas.clientHeight - margin.top - margin.bottom);
          const cell = size / n;
          const px = (margin.left + (x + 0.5) * cell) * ratio;
          const py = (margin.top + (n - 1 - y + 0.5) * cell - cell * 0.18) * ratio;
          const data = canvas.getContext('2d').getImageData(Math.round(px), Math.round(py), 1, 1).data;
          return [data[0], data[1], data[2]];
        }""", [attribute, index]))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@dataclass
class Service:
    """The running service: its address, the operator's token, an HTTP client."""

    base_url: str
    token: str
    client: httpx.Client
    log_path: Path
    missions: list[str] = field(default_factory=list)

    def page_url(self, token: str | None = None, mission_id: str | None = None) -> str:
        url = f"{self.base_url}/"
        if token is not None:
            url += f"?token={token}"
        if mission_id is not None:
            url += f"#mission={mission_id}"
        return url

    def create(self, model: dict[str, Any], planner: dict[str, Any] | None = None,
               **extra: Any) -> dict[str, Any]:
        body: dict[str, Any] = {"model": model, **extra}
        if planner is not None:
            body["planner"] = planner
        response = self.client.post("/api/v1/missions", json=body)
        assert response.status_code == 201, response.text
        created = response.json()
        self.missions.append(created["id"])
        return created

    def mission(self, mission_id: str) -> dict[str, Any]:
        response = self.client.get(f"/api/v1/missions/{mission_id}")
        assert response.status_code == 200, response.text
        return response.json()

    def belief(self, mission_id: str) -> dict[str, Any]:
        response = self.client.get(f"/api/v1/missions/{mission_id}/belief")
        assert response.status_code == 200, response.text
        return response.json()

    def step(self, mission_id: str, mission_token: str, seq: int,
             observation: dict[str, Any]) -> dict[str, Any]:
        # As the drone does: the mission's own token, not the operator's.
        response = self.client.post(
            f"/api/v1/missions/{mission_id}/steps",
            json={"seq": seq, "observation": {k: v for k, v in observation.items() if v is not None}},
            headers={"Authorization": f"Bearer {mission_token}"},
        )
        assert response.status_code == 200, response.text
        return response.json()


class Flight:
    """A mission flown through a simulated world, one step at a time, over REST."""

    def __init__(self, service: Service, created: dict[str, Any], world: Any) -> None:
        self.service = service
        self.mission_id: str = created["id"]
        self.mission_token: str = created["token"]
        self.world = world
        self.observation: dict[str, Any] = world.start_observation()
        self.seq = 0
        self.decisions: list[dict[str, Any]] = []
        self.observations: list[dict[str, Any]] = []
        self.beliefs: list[list[list[float]]] = []  # the service's belief for each seq
        self.ended = False

    def step(self, *, record_belief: bool = False) -> dict[str, Any]:
        """Report the current observation, get the decision, execute it in the world."""
        assert not self.ended, "the mission has ended"
        decision = self.service.step(self.mission_id, self.mission_token, self.seq, self.observation)
        assert decision["seq"] == self.seq
        self.observations.append(self.observation)
        self.decisions.append(decision)
        if record_belief:
            belief = self.service.belief(self.mission_id)
            assert belief["seq"] == self.seq
            self.beliefs.append(belief["grid"])
        if decision["action"] is None:
            self.ended = True
        else:
            self.observation, _reward, _done = self.world.step(decision["action"])
            self.seq += 1
        return decision

    def fly(self, max_steps: int, *, record_belief: bool = False) -> None:
        """Step until the mission ends or `max_steps` decisions were made."""
        for _ in range(max_steps):
            if self.ended:
                return
            self.step(record_belief=record_belief)


def _wait_ready(client: httpx.Client, process: subprocess.Popen[bytes], log_path: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"the service exited with {process.returncode}:\n{log_path.read_text()}")
        with contextlib.suppress(httpx.TransportError):
            if client.get("/readyz", timeout=2.0).status_code == 200:
                return
        time.sleep(0.2)
    raise RuntimeError(f"the service was not ready in {START_TIMEOUT_S:.0f} s:\n{log_path.read_text()}")


@contextlib.contextmanager
def running_service(workdir: Path, port: int, token: str,
                    env: dict[str, str] | None = None) -> Iterator[Service]:
    """`uav-search serve` on 127.0.0.1:port with the mission log in `workdir`, until the block
    ends; `env` adds settings (`UAV_SEARCH_POLICY_DIR`, ...)."""
    log_path = workdir / f"service-{port}-{time.monotonic_ns()}.log"
    # A first step waits for an offline solve as long as a test waits for any work.
    env = {**os.environ, "UAV_SEARCH_PREPARE_WAIT_S": str(WORK_TIMEOUT_S), **(env or {}),
           "UAV_SEARCH_TOKEN": token}
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "uav_search", "serve", "--host", "127.0.0.1",
             "--port", str(port), "--db", str(workdir / "missions.sqlite3"),
             "--log-level", "warning"],
            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
        )
    base_url = f"http://127.0.0.1:{port}"
    client = httpx.Client(base_url=base_url, headers={"Authorization": f"Bearer {token}"},
                          timeout=http_timeout())
    try:
        _wait_ready(client, process, log_path)
        yield Service(base_url=base_url, token=token, client=client, log_path=log_path)
    finally:
        client.close()
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5)
