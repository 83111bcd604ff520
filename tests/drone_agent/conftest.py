"""Fixtures for the drone agent's tests (helpers and fakes live in agent_fakes.py)."""

from __future__ import annotations

import pytest
from agent_fakes import small_grid

from drone_agent.grid import GridMapping


@pytest.fixture
def grid() -> GridMapping:
    return small_grid()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # The mutation check is the longest test file by far (two to three minutes of one
    # worker). Collected first, it is the first file a worker of `--dist loadfile` takes,
    # so the other worker runs the rest beside it instead of the suite ending on it alone.
    first = [item for item in items if item.path.name == "test_mutations.py"]
    if first:
        rest = [item for item in items if item.path.name != "test_mutations.py"]
        items[:] = first + rest
