"""Lower bounds on the field benchmark's mean steps: the coverage bound and the oracle.

    .venv/bin/python benchmarks/field_bounds.py [--scenarios FILE] [--only NAME,...] [--oracle]

Prints, per scenario, the coverage bound (`planner.field_bounds.coverage_bound_steps`: no
policy's mean steps, unfound searches counted at the budget, can be lower for a static
target) and the median time of five runs; with `--oracle` also the exact oracle mean
(`planner.field_baselines.oracle_mean_steps`, a value iteration per cell of the prior:
seconds at 21x21, minutes at 41x41) and the ratio bound / oracle. A scenario with a
walking target has no coverage bound.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from planner.field_baselines import oracle_mean_steps
from planner.field_bounds import coverage_bound_steps
from research.field_bench import SCENARIOS_FILE, load_scenarios


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", type=Path, default=SCENARIOS_FILE,
                        help="a field-bench scenarios file (default: research/scenarios/field.toml)")
    parser.add_argument("--only", default=None, help="scenarios, comma-separated (default: all)")
    parser.add_argument("--oracle", action="store_true",
                        help="also the exact oracle mean (slow: minutes at 41x41)")
    args = parser.parse_args()
    try:
        scenarios = load_scenarios(args.scenarios, args.only.split(",") if args.only else None)
    except ValueError as error:
        parser.error(str(error))
    header = "| scenario | coverage bound | ms (median of 5) |"
    rule = "| --- | --- | --- |"
    if args.oracle:
        header += " oracle (exact) | bound / oracle |"
        rule += " --- | --- |"
    print(header)
    print(rule)
    for scenario in scenarios:
        if scenario.model.p_target_move != 0.0:
            print(f"| {scenario.name} | no bound (walking target) | |" + (" | |" if args.oracle
                                                                          else ""))
            continue
        bound = coverage_bound_steps(scenario.model, scenario.start)  # compiles, the first time
        elapsed = []
        for _ in range(5):
            began = time.perf_counter()
            coverage_bound_steps(scenario.model, scenario.start)
            elapsed.append((time.perf_counter() - began) * 1000.0)
        line = f"| {scenario.name} | {bound:.2f} | {statistics.median(elapsed):.1f} |"
        if args.oracle:
            oracle = oracle_mean_steps(scenario.model, scenario.start)
            line += f" {oracle:.2f} | {bound / oracle:.2f} |"
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
