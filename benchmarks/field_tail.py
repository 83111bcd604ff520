"""Where the unfound searches' targets were: their prior rank and mass, found against unfound.

    .venv/bin/python benchmarks/field_tail.py --out OUT --only SCENARIO [--policies field-search,pos-greedy]

Reads a field-bench folder's stored episodes (OUT/episodes), draws each episode's target
again from its world seed (research.episodes.run_episode's, so the same cell), and prints,
per policy, for its found and unfound searches: how many, the median distance of the
target from the launch (cells), the median rank of the target's cell in the prior (0 the
likeliest) and its median prior mass as a multiple of the uniform share. A static target's
cell is where it stayed; a walking one's is where it started.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from field_paired import episodes

from planner._numba import make_rng
from planner.models import search_decode
from planner.problem import SearchProblem
from research.episodes import WORLD_STREAM, start_state
from research.field_bench import SCENARIOS_FILE, load_scenarios


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, type=Path, help="the field-bench folder")
    parser.add_argument("--only", required=True, help="the scenario")
    parser.add_argument("--policies", default="field-search,pos-greedy")
    parser.add_argument("--scenarios", type=Path, default=SCENARIOS_FILE)
    parser.add_argument("--seed", type=int, default=1, help="the bench's --seed")
    args = parser.parse_args()
    scenario = load_scenarios(args.scenarios, [args.only])[0]
    problem = SearchProblem(scenario.model)
    n = scenario.model.n
    prior = problem.prior / problem.prior.sum()
    rank = np.empty(n * n, dtype=np.int64)
    rank[np.argsort(-prior, kind="stable")] = np.arange(n * n)
    print("| policy | searches | count | target's distance, median | prior rank, median "
          "| prior mass x uniform, median |")
    print("| --- | --- | --- | --- | --- | --- |")
    targets: dict[int, tuple[int, int]] = {}  # episode index: its target's (cell, distance)

    def target(index: int) -> tuple[int, int]:
        if index not in targets:
            state = start_state(problem, make_rng(args.seed, WORLD_STREAM + index), scenario.start)
            _, _, _, tx, ty = search_decode(problem.ip, state)
            targets[index] = (ty * n + tx, abs(tx - scenario.start["x"]) + abs(ty - scenario.start["y"]))
        return targets[index]

    for policy in args.policies.split(","):
        records = episodes(args.out, args.only, policy)
        rows = []
        for index in sorted(records):
            cell, distance = target(index)
            rows.append((bool(records[index]["found"]), distance, rank[cell], prior[cell] * n * n))
        for found in (True, False):
            chosen = np.array([r[1:] for r in rows if r[0] == found], dtype=float)
            if not len(chosen):
                print(f"| {policy} | {'found' if found else 'unfound'} | 0 | | | |")
                continue
            print(f"| {policy} | {'found' if found else 'unfound'} | {len(chosen)} "
                  f"| {np.median(chosen[:, 0]):.1f} | {np.median(chosen[:, 1]):.0f} "
                  f"| {np.median(chosen[:, 2]):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
