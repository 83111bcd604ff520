"""The team benchmark runs and checks what it claims (its speed figures are not asserted)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "team_service.py"


def test_team_benchmark_flies_every_drone_and_its_log_checks_out(capsys, monkeypatch):
    spec = importlib.util.spec_from_file_location("team_service", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "team_service", module)
    spec.loader.exec_module(module)
    code = module.main(["--drones", "2", "--n", "9", "--levels", "3", "--steps", "5",
                        "--time-ms", "20", "--seconds", "60", "--json"])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0, result
    assert len(result["per_drone"]) == 2 and min(result["per_drone"]) >= 1
    assert result["decisions"] == sum(result["per_drone"])
    assert result["logged_in_order"] and result["logged_every_step"]
    assert result["moments_two_drones_shared_a_cell"] == 0
    assert result["round_trip_ms"]["p50"] > 0 and result["planner_ms_median"] is not None
