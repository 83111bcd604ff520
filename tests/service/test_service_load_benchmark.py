"""The load benchmark runs and checks what it claims (its speed figures are not asserted)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "load_service.py"


def test_load_benchmark_flies_every_drone_and_loses_no_step(capsys, monkeypatch):
    spec = importlib.util.spec_from_file_location("load_service", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "load_service", module)  # dataclasses look it up
    spec.loader.exec_module(module)
    code = module.main(["--missions", "3", "--steps", "6", "--algorithm", "pomcp",
                        "--time-ms", "10", "--seconds", "60", "--json"])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0, result
    assert result["decisions"] == 18 and result["fewest_decisions_of_a_drone"] == 6
    assert 1 <= result["reconnects"] <= 3  # once per drone, unless its searches ended first
    assert (result["steps_lost"], result["steps_doubled"], result["answers_not_in_log"]) == (0, 0, 0)
    assert result["round_trip_ms"]["p50"] > 0 and result["simulations_per_decision_mean"] > 0
