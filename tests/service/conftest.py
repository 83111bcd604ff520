"""Fixtures for the service tests: a real `uav-search serve` on 127.0.0.1, and its clients."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from service_process import ServiceProcess
from solved_vectors import session_shared_folder, solved_vector_folder


@pytest.fixture(scope="session")
def solved_vectors(tmp_path_factory: pytest.TempPathFactory, worker_id: str) -> Path:
    """The paper model's vectors, solved once for every worker of the session."""
    return solved_vector_folder(session_shared_folder(tmp_path_factory.getbasetemp(), worker_id))


@pytest.fixture
def make_service(tmp_path: Path, solved_vectors: Path) -> Iterator[Any]:
    """Start services on demand (same db for restarts); all are stopped at the end.
    `solved=True`: the service starts with the paper model's vectors solved."""
    started: list[ServiceProcess] = []

    def make(db: Path | None = None, solved: bool = False, **kwargs: Any) -> ServiceProcess:
        if solved:
            kwargs["vectors_from"] = solved_vectors
        service = ServiceProcess(db or tmp_path / "missions.sqlite3",
                                 tmp_path / f"service-{len(started)}.log", **kwargs)
        started.append(service)
        return service

    yield make
    for service in started:
        service.stop()


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory,
            solved_vectors: Path) -> Iterator[ServiceProcess]:
    """One service shared by a test module, with the paper model's vectors solved."""
    folder = tmp_path_factory.mktemp("service")
    process = ServiceProcess(folder / "missions.sqlite3", folder / "service.log",
                             vectors_from=solved_vectors).start()
    yield process
    process.stop()


@pytest.fixture
def api(service: ServiceProcess) -> Iterator[httpx.Client]:
    with service.client() as client:
        yield client
