"""Fixtures for the drone agent's tests (helpers and fakes live in agent_fakes.py)."""

from __future__ import annotations

import pytest
from agent_fakes import small_grid

from drone_agent.grid import GridMapping


@pytest.fixture
def grid() -> GridMapping:
    return small_grid()
