"""Where a field search's steps go: traces of flown episodes and the figures read from them.

`trace_episode` flies one episode as `research.episodes.run_episode` does (the same world
seed (seed, index), so the same target and the same outcome) and keeps, for every step, the
drone's cell, the target's cell, the action, the planner's macro (`stats["macro"]` of a
planner that reports one, as `field-search` does), the detection and the belief's mass on
the target's cell before the step. `diagnose` reads a list of traces:

- steps by phase: climbing or descending toward a look, crossing toward a look, looking,
  descending for a tour, touring at level 1 (a policy without macros: by the action alone);
- false alarms (a look that saw the target outside its footprint) and what each cost: the
  steps until the belief's mass in that footprint was back at or below its mass before the
  look (the end of the search if never), and how many of those steps were at level 1;
- misses (a look whose footprint held the target and saw nothing), and the steps from the
  first miss to the end of the search;
- the steps before the first look whose footprint held the target (coverage), and from it
  to the find (localisation);
- the belief's mass on the target's cell, and its rank among the cells, along the search.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner._numba import make_rng
from planner.config import LOOK, ModelConfig, PlannerConfig
from planner.models import DET_POSITIVE, model_step, search_decode
from research.episodes import WORLD_STREAM, start_observation, start_state

PHASES = ("climb/descend to a look", "cross to a look", "look", "descend for a tour",
          "tour at level 1", "other")
MASS_STEPS = (0, 10, 25, 50, 100, 150, 200, 250)


@dataclass(frozen=True)
class Step:
    """One step of a traced episode: where the drone and the target were before it."""

    x: int
    y: int
    z: int
    tx: int
    ty: int
    action: int
    macro: str
    detection: int
    target_mass: float
    target_rank: int
    footprint_mass: float  # belief mass in the drone's footprint before the step


@dataclass(frozen=True)
class Trace:
    index: int
    n: int
    found: bool
    steps: tuple[Step, ...]
    # Each false alarm: (its step, the steps until its footprint's mass was back at or below
    # its mass before the look, whether it got there before the search ended).
    alarms: tuple[tuple[int, int, bool], ...]


def _footprint_mass(belief: np.ndarray, n: int, x: int, y: int, z: int) -> float:
    r = z - 1
    grid = belief.reshape(n, n)
    return float(grid[max(y - r, 0): y + r + 1, max(x - r, 0): x + r + 1].sum())


def trace_episode(model: ModelConfig, planner: PlannerConfig, index: int, policy: Any,
                  start: Mapping[str, Any] | None = None) -> Trace:
    """Episode `index` of `policy` (reset here) on world seed (planner.seed, index), traced."""
    problem = policy.problem
    n = problem.n
    world_rng = make_rng(planner.seed, WORLD_STREAM + index)
    state = start_state(problem, world_rng, start)
    policy.config = PlannerConfig.from_dict({**planner.to_dict(), "seed": planner.seed + index})
    policy.reset(start_observation(problem, state))
    steps: list[Step] = []
    open_alarms: list[tuple[int, int, int, int, float]] = []
    alarms: list[tuple[int, int, bool]] = []
    found = False
    while len(steps) < model.max_steps:
        x, y, z, tx, ty = search_decode(problem.ip, state)
        belief = policy._exact.probabilities
        still = []
        for alarm in open_alarms:
            i, ax, ay, az, before = alarm
            if _footprint_mass(belief, n, ax, ay, az) <= before:
                alarms.append((i, len(steps) - i, True))
            else:
                still.append(alarm)
        open_alarms = still
        target = ty * n + tx
        mass = float(belief[target])
        rank = int(np.count_nonzero(belief > mass)) + 1
        here = _footprint_mass(belief, n, x, y, z)
        decision = policy.act()
        action = int(decision.action)
        state, observation, _, done = model_step(problem.ip, problem.fp, state, action, world_rng)
        detection = int(observation) % 4
        steps.append(Step(int(x), int(y), int(z), int(tx), int(ty), action,
                          str(decision.stats.get("macro", "")), detection, mass, rank, here))
        if done:
            found = True
            break
        if action == LOOK and detection == DET_POSITIVE and not _inside(steps[-1]):
            open_alarms.append((len(steps) - 1, int(x), int(y), int(z), here))
        policy.update_encoded(action, int(observation))
    alarms.extend((i, len(steps) - i - 1, False) for i, *_ in open_alarms)
    return Trace(index, n, found, tuple(steps), tuple(sorted(alarms)))


def phase_of(step: Step) -> str:
    """The step's phase, from the planner's macro and the action (moves: 0-3 across, 4-5
    up and down, 6 the look)."""
    if step.action == LOOK:
        return "look"
    vertical = step.action in (4, 5)
    if step.macro.startswith("look"):
        return "climb/descend to a look" if vertical else "cross to a look"
    if step.macro.startswith("tour"):
        if vertical:
            return "descend for a tour"
        return "tour at level 1" if step.z == 1 else "other"
    if not step.macro:
        if vertical:
            return "climb/descend to a look"
        return "tour at level 1" if step.z == 1 else "cross to a look"
    return "other"


def _inside(step: Step) -> bool:
    r = step.z - 1
    return abs(step.x - step.tx) <= r and abs(step.y - step.ty) <= r


def diagnose(traces: Sequence[Trace], max_steps: int) -> dict[str, Any]:
    """The figures of the module docstring over `traces` (steps of unfound searches count
    at `max_steps`)."""
    phases = {p: 0 for p in PHASES}
    looks = 0
    true_sightings = 0
    levels: dict[int, int] = {}
    alarms = 0
    alarm_costs: list[int] = []
    alarm_level1: list[int] = []
    alarms_uncleared = 0
    to_cover: list[int] = []
    cover_to_find: list[int] = []
    never_covered = 0
    misses = 0
    searches_missed = 0
    after_miss: list[int] = []
    missed_unfound = 0
    mass_at: dict[int, list[float]] = {t: [] for t in MASS_STEPS}
    rank_at: dict[int, list[float]] = {t: [] for t in MASS_STEPS}
    total = []
    for trace in traces:
        steps = trace.steps
        total.append(len(steps) if trace.found else max_steps)
        first_miss = None
        first_cover = None
        for i, step in enumerate(steps):
            phases[phase_of(step)] += 1
            if step.action != LOOK:
                continue
            looks += 1
            levels[step.z] = levels.get(step.z, 0) + 1
            inside = _inside(step)
            if inside and first_cover is None:
                first_cover = i
            seen = step.detection == DET_POSITIVE
            if seen and inside:
                true_sightings += 1
            elif seen:
                alarms += 1
            elif inside:
                misses += 1
                if first_miss is None:
                    first_miss = i
        if first_cover is not None:
            to_cover.append(first_cover)
            if trace.found:
                cover_to_find.append(len(steps) - first_cover - 1)
        else:
            never_covered += 1
        for i, cost, cleared in trace.alarms:
            alarm_costs.append(cost)
            alarm_level1.append(sum(1 for s in steps[i + 1: i + 1 + cost] if s.z == 1))
            alarms_uncleared += not cleared
        if first_miss is not None:
            searches_missed += 1
            after_miss.append((len(steps) if trace.found else max_steps) - first_miss - 1)
            missed_unfound += not trace.found
        for t in MASS_STEPS:
            if t < len(steps):
                mass_at[t].append(steps[t].target_mass)
                rank_at[t].append(steps[t].target_rank)
    steps_total = sum(phases.values())
    return {
        "searches": len(traces),
        "found": sum(t.found for t in traces),
        "mean_steps": float(np.mean(total)) if total else float("nan"),
        "phases": {p: (c, c / steps_total if steps_total else 0.0) for p, c in phases.items()},
        "steps_flown": steps_total,
        "looks": looks,
        "look_levels": dict(sorted(levels.items())),
        "true_sightings": true_sightings,
        "false_alarms": alarms,
        "false_alarm_cost": _spread(alarm_costs),
        "false_alarm_level1": _spread(alarm_level1),
        "false_alarm_steps": int(sum(alarm_costs)),
        "false_alarms_uncleared": alarms_uncleared,
        "steps_to_first_cover": _spread(to_cover),
        "first_cover_to_find": _spread(cover_to_find),
        "never_covered": never_covered,
        "misses": misses,
        "searches_with_a_miss": searches_missed,
        "steps_after_first_miss": _spread(after_miss),
        "missed_unfound": missed_unfound,
        "target_mass": {t: (_spread(v), len(v)) for t, v in mass_at.items()},
        "target_rank": {t: (_spread(v), len(v)) for t, v in rank_at.items()},
    }


def _spread(values: Sequence[float]) -> tuple[float, float, float, int]:
    """(mean, median, p90, count)."""
    if not values:
        return (float("nan"), float("nan"), float("nan"), 0)
    a = np.asarray(values, dtype=float)
    return (float(a.mean()), float(np.median(a)), float(np.quantile(a, 0.9)), int(a.size))


def format_report(name: str, figures: Mapping[str, Any]) -> str:
    """The figures of `diagnose` as Markdown lines."""
    f = figures
    lines = [f"## {name}: {f['searches']} searches, {f['found']} found, mean steps "
             f"{f['mean_steps']:.1f} (unfound at the budget)", "",
             "| phase | steps | share |", "| --- | --- | --- |"]
    for phase, (count, share) in f["phases"].items():
        lines.append(f"| {phase} | {count} | {share:.0%} |")
    lines.append(f"| all | {f['steps_flown']} | |")

    def spread(v: tuple[float, float, float, int]) -> str:
        return f"mean {v[0]:.1f}, median {v[1]:.0f}, p90 {v[2]:.0f} (n {v[3]})"

    levels = ", ".join(f"z={z}: {c}" for z, c in f["look_levels"].items())
    lines += ["", f"- looks: {f['looks']} ({levels})",
              f"- true sightings (target in the footprint, seen): {f['true_sightings']}",
              f"- false alarms (seen, target outside): {f['false_alarms']}; steps until the "
              f"footprint's mass was back at its value before the look: "
              f"{spread(f['false_alarm_cost'])}, {f['false_alarms_uncleared']} never; "
              f"of them at level 1: {spread(f['false_alarm_level1'])}; "
              f"{f['false_alarm_steps']} steps in all",
              f"- steps before the first look whose footprint held the target: "
              f"{spread(f['steps_to_first_cover'])}; {f['never_covered']} searches had none "
              f"(found by a level-1 pass, or never); from that look to the find (found "
              f"searches): {spread(f['first_cover_to_find'])}",
              f"- misses (target in the footprint, not seen): {f['misses']}, in "
              f"{f['searches_with_a_miss']} searches; steps from the first miss to the end: "
              f"{spread(f['steps_after_first_miss'])}; {f['missed_unfound']} of those "
              f"searches not found", "",
              "| step | searches still flying | target cell's mass: mean / median | its rank: median / p90 |",
              "| --- | --- | --- | --- |"]
    for t in MASS_STEPS:
        (mass, count), (rank, _) = f["target_mass"][t], f["target_rank"][t]
        if count:
            lines.append(f"| {t} | {count} | {mass[0]:.2e} / {mass[1]:.2e} | {rank[1]:.0f} / {rank[2]:.0f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m research.field_diagnosis --only SCENARIO --episodes 20 [--settings JSON]`."""
    import argparse
    import json

    from planner.field_policy import FieldSearchPolicy
    from planner.field_search import FieldSearchSettings
    from research.field_bench import SCENARIOS_FILE, load_scenarios

    parser = argparse.ArgumentParser(prog="python -m research.field_diagnosis",
                                     description="where field-search's steps go, from traces")
    parser.add_argument("--scenarios", default=str(SCENARIOS_FILE))
    parser.add_argument("--only", required=True, help="scenario names, comma-separated")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--first", type=int, default=0, help="first episode index")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--time-ms", type=float, default=100.0)
    parser.add_argument("--settings", default="{}", help="FieldSearchSettings fields, JSON")
    args = parser.parse_args(argv)
    try:
        settings = FieldSearchSettings(**json.loads(args.settings))
        scenarios = load_scenarios(args.scenarios, args.only.split(","))
    except (ValueError, TypeError) as error:
        parser.error(str(error))
    for scenario in scenarios:
        planner = PlannerConfig.from_dict({"algorithm": "field-search", "seed": args.seed,
                                           "time_ms": args.time_ms})
        policy = FieldSearchPolicy(scenario.model, planner, start=scenario.start,
                                   settings=settings)
        traces = [trace_episode(scenario.model, planner, i, policy, start=scenario.start)
                  for i in range(args.first, args.first + args.episodes)]
        print(format_report(scenario.name, diagnose(traces, scenario.model.max_steps)))
        print("\nsteps per search: " + " ".join(
            f"{t.index}:{len(t.steps) if t.found else '-'}" for t in traces), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
