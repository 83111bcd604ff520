"""Fixtures of the browser tests: the real service under uvicorn, the Debian Chromium.

The service runs as `uav-search serve` in a subprocess on 127.0.0.1 with a free port
and a temporary mission log; the browser is /usr/bin/chromium driven by Playwright
(never a browser Playwright downloads: `make test` installs Chromium with apt).
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from web_helpers import Service

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "artifacts" / "web"
OPERATOR_TOKEN = "web-test-operator-token"
START_TIMEOUT_S = 120.0  # the first start compiles the planner's kernels


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    here = Path(__file__).parent
    for item in items:
        if here in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.browser)


@pytest.fixture(scope="session")
def base_url() -> str | None:
    # pytest-playwright's own fallback fixture is an instance method, which pytest 9
    # deprecates (a warning, so an error here); the tests build their addresses anyway.
    return None


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args: dict[str, Any]) -> dict[str, Any]:
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: `make test` installs it (apt-get install chromium)")
    return {
        **browser_type_launch_args,
        "executable_path": str(CHROMIUM),
        "headless": True,
        "args": CHROMIUM_FLAGS,
    }


@pytest.fixture(scope="session")
def browser_context_args(browser_context_args: dict[str, Any]) -> dict[str, Any]:
    return {**browser_context_args, "viewport": {"width": 1440, "height": 1000}}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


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


@pytest.fixture(scope="session")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    workdir = tmp_path_factory.mktemp("web-service")
    port = free_port()
    log_path = workdir / "service.log"
    env = {**os.environ, "UAV_SEARCH_TOKEN": OPERATOR_TOKEN}
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "uav_search", "serve", "--host", "127.0.0.1",
             "--port", str(port), "--db", str(workdir / "missions.sqlite3"),
             "--log-level", "warning"],
            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
        )
    base_url = f"http://127.0.0.1:{port}"
    client = httpx.Client(base_url=base_url, headers={"Authorization": f"Bearer {OPERATOR_TOKEN}"},
                          timeout=30.0)
    try:
        _wait_ready(client, process, log_path)
        yield Service(base_url=base_url, token=OPERATOR_TOKEN, client=client, log_path=log_path)
    finally:
        client.close()
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5)


@pytest.fixture
def console_errors(page: Any) -> Iterator[list[str]]:
    """Every console error and uncaught exception of the page; the test may allow some."""
    errors: list[str] = []
    page.on("console", lambda message: errors.append(message.text) if message.type == "error" else None)
    page.on("pageerror", lambda error: errors.append(f"uncaught: {error}"))
    yield errors


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS
