"""What the flight budget does to a team's ratio to one drone: the team bench's searches
flown on past the budget.

    .venv/bin/python benchmarks/team_budget.py --only SCENARIO[,...] --drones 1,2,4 \
        --episodes 100 --fly-past 1200 --time-ms none --out OUT

team-bench counts a search not found within the scenario's budget (300 rounds) as 300, so
its means are E[min(T, 300)]. One drone leaves more searches unfound than a team, so the
censoring shrinks one drone's mean more than a team's, and the ratio of the two is not the
ratio of the searches' true lengths. This flies the team-search (its defaults) on the same
targets as team-bench (world seed (seed, i), episode i), deciding the budget's rounds as
team-bench does (the same steps left), then on to `--fly-past` rounds, and prints for the
budgets B = 300, 600, ... up to `--fly-past`: each team's E[min(T, B)], the searches still
unfound, and its ratio to one drone at the same B. "ideal split" is the issue's 0.5x (k
drones doing in t rounds what one drone does in k*t steps) on the same footing:
(1/k) * E[min(T1, k*300)] / E[min(T1, 300)], from one drone's own flights (given where
k*300 <= --fly-past). It is the issue's yardstick, not a bound: k drones can do better than
one drone's k*t steps (they fly to two places at once; a walking target has walked for t
rounds, not k*t).

Episodes are stored as they end (OUT/SCENARIO_kK_past-P_time-T.jsonl, `_seed-S` before the
.jsonl for a seed other than 1), and a rerun flies only the missing ones.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def capped_mean(steps: dict[int, int | None], cap: int, indices: list[int]) -> float:
    """E[min(T, cap)] over `indices`; None (not found within the flight) counts as cap."""
    return sum(cap if steps[i] is None else min(steps[i], cap) for i in indices) / len(indices)


def main() -> int:
    from planner.team import check_drones
    from research import field_bench as bench
    from research import team_bench as team

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", required=True, help="scenarios, comma-separated")
    parser.add_argument("--drones", default="1,2,4", help="team sizes, comma-separated "
                        "(one drone is needed for the ratios)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--fly-past", type=int, default=1200,
                        help="rounds to fly on to (default 1200: four budgets of 300)")
    parser.add_argument("--time-ms", default="100", help="a round's planning budget in ms, "
                        "or 'none' (default 100, as team-bench)")
    parser.add_argument("--seed", type=int, default=1,
                        help="episode i uses world seed (seed, i), as team-bench (default 1)")
    parser.add_argument("--scenarios", default=bench.SCENARIOS_FILE)
    parser.add_argument("--out", required=True, type=Path)
    args = parser.parse_args()
    try:
        scenarios = bench.load_scenarios(args.scenarios, args.only.split(","))
        try:
            drones = [check_drones(int(k)) for k in args.drones.split(",")]
        except ValueError as error:
            raise ValueError(f"--drones: {args.drones!r}: {error}") from None
        try:
            time_ms = None if args.time_ms.lower() == "none" else float(args.time_ms)
        except ValueError:
            raise ValueError(f"--time-ms: {args.time_ms!r} is not a number of ms or "
                             "'none'") from None
        if time_ms is not None and not time_ms > 0:
            raise ValueError(f"--time-ms: {args.time_ms!r} is not a positive number of ms")
        if args.episodes < 1:
            raise ValueError(f"--episodes: {args.episodes} is not a positive count")
        for scenario in scenarios:
            if args.fly_past < scenario.model.max_steps:
                raise ValueError(f"--fly-past: {args.fly_past} is below {scenario.name}'s "
                                 f"budget of {scenario.model.max_steps} rounds")
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    policy = team.TeamPolicy("team-search", "arrival")
    for scenario in scenarios:
        budget = scenario.model.max_steps
        flown: dict[int, dict[int, int | None]] = {}
        for k in drones:
            setting = team.team_setting(scenario, policy, k, time_ms=time_ms, seed=args.seed)
            seeded = "" if args.seed == 1 else f"_seed-{args.seed}"
            path = args.out / (f"{scenario.name}_k{k}_past-{args.fly_past}_time-"
                               f"{args.time_ms.lower()}{seeded}.jsonl")
            steps: dict[int, int | None] = {}
            if path.exists():
                for line in path.read_text(encoding="utf-8").splitlines():
                    if line.strip():
                        record = json.loads(line)
                        steps[int(record["index"])] = record["steps"]
            with path.open("a", encoding="utf-8") as out:
                for index in range(args.episodes):
                    if index in steps:
                        continue
                    record = team.run_team_episode(scenario, setting.planner, index,
                                                   fly_past=args.fly_past)
                    steps[index] = record["steps"] if record["found"] else None
                    out.write(json.dumps({"index": index, "steps": steps[index]}) + "\n")
                    out.flush()
                    print(f"{scenario.name} k{k} episode {index}: {steps[index]}",
                          file=sys.stderr, flush=True)
            flown[k] = steps
        indices = list(range(args.episodes))
        caps = list(range(budget, args.fly_past + 1, budget))
        print(f"\n{scenario.name} ({args.episodes} searches, world seed {args.seed}, time "
              f"{args.time_ms} ms a round)\n")
        print("| drones | " + " | ".join(f"E[min(T, {b})]" for b in caps)
              + " | unfound at " + " / ".join(map(str, caps)) + " | vs 1 drone at "
              + " / ".join(map(str, caps)) + " | ideal split |")
        print("| --- " * (len(caps) + 4) + "|")
        one = flown.get(1)
        for k in drones:
            means = [capped_mean(flown[k], b, indices) for b in caps]
            unfound = [sum(1 for i in indices if flown[k][i] is None or flown[k][i] > b)
                       for b in caps]
            if one is None:
                ratios, ideal = "n/a", "n/a"
            else:
                ratios = " / ".join(f"{m / capped_mean(one, b, indices):.3f}"
                                    for m, b in zip(means, caps, strict=True))
                ideal = "n/a" if k * budget > args.fly_past else \
                    f"{capped_mean(one, k * budget, indices) / k / capped_mean(one, budget, indices):.3f}"
            print(f"| {k} | " + " | ".join(f"{m:.1f}" for m in means) + " | "
                  + " / ".join(map(str, unfound)) + f" | {ratios} | {ideal} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
