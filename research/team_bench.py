"""The team benchmark: k drones over one belief on the field benchmark's scenarios.

Scenarios, statistics and the report's tables and figures are the field benchmark's
(`research.field_bench`, `research.field_report`); this module adds the team's episode
and its checks. A team launches side by side from the scenario's launch cell, at its
level: drone i at x + 0, +1, -1, +2 (cells off the field skipped). Episode i of every
team size and policy uses world seed (seed, i) as the single-drone episodes do, so a team
of one meets the same targets as `uav-search field-bench`, and a team-search of one
flies exactly field-search's episode.

Every round of every episode is checked for the team's rule, independently of the world
that enforces it: two drones in one cell and level is a `DeconflictionError`, which ends
the run. Steps are rounds (every drone one action); an episode not found within the
scenario's max_steps rounds counts as max_steps.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

from research.field_bench import Scenario, settings_key
from research.reproduce import ResultStore, Setting

# Part of every stored result's key: raised whenever a change alters the team's decisions
# on given settings, so that episodes of older code are never counted as this code's.
TEAM_BENCH_VERSION = 3
# `yield_weight` of a planner dict that names none: the episodes flown before the knob.
YIELD_OFF = 1.0
# `spare_looks`, `balance` and `lead` of a planner dict that names none: the episodes flown
# before those knobs.
SPARE_OFF = 0
BALANCE_OFF = 0.0
LEAD_OFF = False
ALONE_OFF = False
# `drone_tempers` of a planner dict that names none: every drone at field-search's temper.
TEMPERS_OFF: tuple[float, ...] = ()
# The world's `noise` of a planner dict that names none: the single-drone model's stream.
NOISE_OFF = "stream"


class DeconflictionError(RuntimeError):
    """Two drones held one cell and level: the rule was broken, the run stops."""


def team_starts(scenario: Scenario, drones: int) -> list[tuple[int, int, int]]:
    """The team's start cells: side by side along x from the launch (module docstring)."""
    from planner.team import check_drones

    check_drones(drones)
    n = scenario.model.n
    x, y, z = scenario.start["x"], scenario.start["y"], scenario.start["z"]
    cells = []
    for offset in (0, 1, -1, 2, -2, 3, -3):
        if 0 <= x + offset < n:
            cells.append((x + offset, y, z))
        if len(cells) == drones:
            return cells
    raise ValueError(f"drones: {drones} drones do not fit side by side on a {n}-cell field")


@dataclass(frozen=True)
class TeamPolicy:
    """A team policy: `team-search` with its coordination, or `sector-lawnmower`."""

    algorithm: str
    coordination: str | None = None

    @property
    def label(self) -> str:
        return self.algorithm + (f"[{self.coordination}]" if self.coordination else "")


def parse_team_policy(text: str) -> TeamPolicy:
    """`sector-lawnmower`, `team-search` (its default coordination) or `team-search:NAME`."""
    from planner.config import TEAM_ALGORITHMS, TEAM_COORDINATIONS
    from planner.team_search import TeamSearchSettings

    name, _, coordination = text.strip().partition(":")
    if name not in TEAM_ALGORITHMS:
        raise ValueError(f"--policies: {name!r} is not one of {TEAM_ALGORITHMS}")
    if name == "sector-lawnmower":
        if coordination:
            raise ValueError("--policies: sector-lawnmower takes no coordination")
        return TeamPolicy(name)
    coordination = coordination or TeamSearchSettings().coordination
    if coordination not in TEAM_COORDINATIONS:
        raise ValueError(f"--policies: team-search:{coordination}: the coordination is not one "
                         f"of {TEAM_COORDINATIONS}")
    return TeamPolicy(name, coordination)


def team_search_settings(coordination: str | None = None, *,
                         planning_temper: float | None = None, **knobs: Any) -> Any:
    """`TeamSearchSettings` with the knobs given (None: the planner's own), checked by it;
    `planning_temper` is each drone's field-search's. Raises ValueError naming the knob."""
    from planner.field_search import FieldSearchSettings
    from planner.team_search import TeamSearchSettings

    default = TeamSearchSettings()
    field = default.field if planning_temper is None \
        else FieldSearchSettings(planning_temper=planning_temper)
    given = {name: value for name, value in knobs.items() if value is not None}
    return replace(default, coordination=coordination or default.coordination, field=field,
                   **given)


def team_setting(scenario: Scenario, policy: TeamPolicy, drones: int, *, time_ms: float | None,
                 seed: int, tour_horizon: int | None = None, commit_margin: float | None = None,
                 sweeps: int | None = None, yield_weight: float | None = None,
                 spare_looks: int | None = None, balance: float | None = None,
                 lead: bool | None = None, alone_after_sighting: bool | None = None,
                 planning_temper: float | None = None, drone_tempers: tuple[float, ...] | None = None,
                 noise: str | None = None) -> Setting:
    """The stored setting of one scenario, policy and team size (its key holds the code's
    versions and the planner's settings; a knob of one coordination only with it, so that
    the others' keys do not change with it)."""
    from planner.field_search import FIELD_SEARCH_VERSION
    from planner.team_search import ARRIVAL_FAMILY, TeamSearchSettings

    planner: dict[str, Any] = {"algorithm": policy.algorithm, "drones": drones, "seed": seed}
    key: dict[str, Any] = {"scenario": scenario.name, "bench": "team",
                           "starts": [list(c) for c in team_starts(scenario, drones)],
                           "version": TEAM_BENCH_VERSION}
    label = f"{scenario.name}/{policy.label}"
    if policy.algorithm == "team-search":
        default = TeamSearchSettings()
        settings = team_search_settings(
            policy.coordination, planning_temper=planning_temper, tour_horizon=tour_horizon,
            commit_margin=commit_margin, sweeps=sweeps, yield_weight=yield_weight,
            spare_looks=spare_looks, balance=balance, lead=lead,
            alone_after_sighting=alone_after_sighting, drone_tempers=drone_tempers)
        planner["time_ms"] = time_ms
        planner["coordination"] = settings.coordination
        stored = asdict(settings)
        stored["field"] = settings_key(settings.field)
        # Knobs of one coordination: in the planner and the key only with it.
        for name, coordination in (("commit_margin", "arrival-commit"),
                                   ("sweeps", "arrival-sweep")):
            if settings.coordination == coordination:
                planner[name] = stored[name]
            del stored[name]
        knobs = []
        if settings.tour_horizon != default.tour_horizon:
            # Only when not the default: the default's stored episodes keep their key.
            planner["tour_horizon"] = settings.tour_horizon
            knobs.append(f"horizon={settings.tour_horizon}")
        if settings.field.planning_temper != default.field.planning_temper:
            # Each drone's planner's temper (the key has it already, in the field settings).
            planner["planning_temper"] = settings.field.planning_temper
            knobs.append(f"temper={settings.field.planning_temper:g}")
        reads_yield = settings.coordination in ARRIVAL_FAMILY
        for name, off, tag in (("yield_weight", YIELD_OFF, "yield"),
                               ("spare_looks", SPARE_OFF, "spare"),
                               ("balance", BALANCE_OFF, "balance"),
                               ("lead", LEAD_OFF, "lead"),
                               ("alone_after_sighting", ALONE_OFF, "alone")):
            del stored[name]
            value = getattr(settings, name)
            if reads_yield and value != off:
                # In the key, and the planner, only when it changes anything: the episodes
                # flown before the knob keep their key, and the coordinations that do not
                # read it keep theirs.
                stored[name] = planner[name] = value
            if reads_yield and value != getattr(default, name):
                knobs.append(f"{tag}={value:g}")
        del stored["drone_tempers"]
        if settings.drone_tempers != TEMPERS_OFF:
            # Every coordination reads it; keyed only when set, as the knobs above.
            stored["drone_tempers"] = planner["drone_tempers"] = list(settings.drone_tempers)
            knobs.append("tempers=" + "/".join(f"{t:g}" for t in settings.drone_tempers))
        for name in ("commit_margin", "sweeps"):
            if name in planner and planner[name] != getattr(default, name):
                knobs.append(f"{name.replace('_', '-')}={planner[name]}")
        if knobs:
            label += f"[{','.join(knobs)}]"
        key["search"] = {"settings": stored, "field_search_version": FIELD_SEARCH_VERSION}
    if noise is not None and noise != NOISE_OFF:
        from planner.team import WORLD_NOISE

        if noise not in WORLD_NOISE:
            raise ValueError(f"noise: {noise!r} is not one of {list(WORLD_NOISE)}")
        # The world's, for every policy; keyed only when not the stream's, as the knobs.
        planner["noise"] = key["noise"] = noise
        label += f"[noise={noise}]"
    return Setting(f"{label}/k{drones}", scenario.model.to_dict(), planner, key)


def run_team_episode(scenario: Scenario, planner: Mapping[str, Any], index: int, *,
                     fly_past: int | None = None) -> dict[str, Any]:
    """Play episode `index` of one setting's planner dict; the record of `field_bench`'s
    statistics (steps = rounds) plus the team's: who found it, refusals, held moves, and the
    drone decisions the round's deadline cut short (`cut`).

    `fly_past`: a longer flight than the scenario's budget, for measuring what the budget
    cuts off (`benchmarks/team_budget.py`): the rounds within the budget are decided as
    without it (the same steps left), then the team flies on to `fly_past` rounds."""
    from planner.models import LOOK_ACTION
    from planner.problem import SearchProblem
    from planner.team import TeamBelief, TeamWorld
    from planner.team_baselines import SectorLawnmower
    from planner.team_search import TeamSearch
    from research.episodes import WORLD_STREAM

    model = scenario.model
    budget = model.max_steps
    if fly_past is not None and (isinstance(fly_past, bool) or not isinstance(fly_past, int)
                                 or fly_past < budget):
        raise ValueError(f"fly_past: {fly_past!r} is not a whole number of rounds of at least "
                         f"the budget's {budget}")
    last = budget if fly_past is None else fly_past
    drones = int(planner["drones"])
    seed = int(planner["seed"])
    starts = team_starts(scenario, drones)
    world = TeamWorld(model, starts, seed=seed, stream=WORLD_STREAM + index,
                      noise=str(planner.get("noise", NOISE_OFF)))
    belief = TeamBelief(model, starts)
    if planner["algorithm"] == "team-search":
        # A knob the dict does not name: the planner's own, but the knobs added after
        # episodes were stored: what those were flown at.
        settings = team_search_settings(
            str(planner["coordination"]), planning_temper=planner.get("planning_temper"),
            tour_horizon=planner.get("tour_horizon"), commit_margin=planner.get("commit_margin"),
            sweeps=planner.get("sweeps"), yield_weight=float(planner.get("yield_weight", YIELD_OFF)),
            spare_looks=int(planner.get("spare_looks", SPARE_OFF)),
            balance=float(planner.get("balance", BALANCE_OFF)),
            lead=bool(planner.get("lead", LEAD_OFF)),
            alone_after_sighting=bool(planner.get("alone_after_sighting", ALONE_OFF)),
            drone_tempers=tuple(float(t) for t in planner.get("drone_tempers", TEMPERS_OFF)))
        team: Any = TeamSearch(SearchProblem(model), drones, settings, seed=seed + index)
    else:
        team = SectorLawnmower(model.n, model.n_levels, drones, seed=seed + index)
        team.reset(starts)
    time_ms = planner.get("time_ms")
    latencies: list[float] = []
    simulations = refused = held = looks = cut = 0
    found_by = -1
    rounds = 0
    while rounds < last:
        before = world.wheres
        began = time.perf_counter()
        if planner["algorithm"] == "team-search":
            left = budget - rounds if rounds < budget else last - rounds
            actions, stats = team.plan(belief.probabilities, before, left, time_ms)
        else:
            actions, stats = team.plan(before)
        latencies.append((time.perf_counter() - began) * 1000.0)
        simulations += int(stats["simulations"])
        refused += int(stats["refused"])
        cut += int(stats.get("cut", 0))
        looks += sum(a == LOOK_ACTION for a in actions)
        try:
            observation = world.step(actions)
        except ValueError as error:
            raise DeconflictionError(f"{scenario.name} episode {index}, round {rounds + 1}: the "
                                     f"planner proposed an illegal round: {error}") from None
        rounds += 1
        if len(set(world.cells)) != drones:
            raise DeconflictionError(f"{scenario.name} episode {index}, round {rounds}: two "
                                     f"drones share a cell and level: {world.cells}")
        held += len(observation.held)
        if observation.found:
            found_by = observation.found_by
            break
        belief.update(before, actions, observation)
    found = found_by >= 0
    reward = model.r_found * model.discount ** (rounds - 1) if found else 0.0
    return {"index": index, "discounted_return": reward, "steps": rounds, "found": found,
            "found_by": found_by, "looks": looks, "simulations": simulations,
            "latencies_ms": [round(v, 4) for v in latencies], "refused": refused, "held": held,
            "cut": cut}


def run_settings(store: ResultStore, settings: Sequence[Setting], scenarios: Mapping[str, Scenario],
                 episodes: int, progress: Any = None) -> dict[str, int]:
    """Every missing episode of `settings`, in this process, each stored as it ends (a
    rerun runs only what is missing). A `DeconflictionError` propagates: the run stops."""
    import os

    from research.field_bench import warm_field_search

    # The kernels are the same for any number of drones: one warm-up serves every setting.
    if any(setting.planner["algorithm"] == "team-search" for setting in settings):
        warm_field_search(drones=2)
    ran: dict[str, int] = {}
    for setting in settings:
        have = store.load(setting)
        scenario = scenarios[setting.extra_key["scenario"]]
        for index in range(episodes):
            if index in have:
                continue
            began = time.perf_counter()
            record = run_team_episode(scenario, setting.planner, index)
            record["seconds"] = round(time.perf_counter() - began, 6)
            record["pid"] = os.getpid()
            store.append(setting, [record])
            ran[setting.filename] = ran.get(setting.filename, 0) + 1
            if progress is not None:
                progress(setting, index, record)
    return ran


def ratio_rows(summaries: Sequence[Any]) -> list[str]:
    """Markdown rows: each team's mean steps against one drone's of the same policy (for a
    team-search, of any coordination: a drone alone has no one to coordinate with), and
    against the sector lawnmower of the same size (the issue's targets: 0.6x at 2, 0.35x at
    4, 30% below the baseline)."""
    by = {(s.scenario, s.policy): s for s in summaries}
    lines = ["| scenario | policy | drones | mean steps | vs 1 drone | vs sector-lawnmower |",
             "| --- | --- | --- | --- | --- | --- |"]
    for s in summaries:
        label, _, k = s.policy.rpartition("/k")
        one = by.get((s.scenario, f"{label}/k1"))
        if one is None and label.startswith("team-search"):
            # One drone plans alone whatever the coordination: any team-search of one.
            one = next((v for (scenario, policy), v in by.items() if scenario == s.scenario
                        and policy.startswith("team-search") and policy.endswith("/k1")), None)
        base = by.get((s.scenario, f"sector-lawnmower/k{k}"))
        vs_one = f"{s.mean_steps / one.mean_steps:.2f}x" if one else "n/a"
        vs_base = "n/a" if base is None or label == "sector-lawnmower" else \
            f"{100 * (1 - s.mean_steps / base.mean_steps):.0f}% below" \
            if s.mean_steps <= base.mean_steps else \
            f"{100 * (s.mean_steps / base.mean_steps - 1):.0f}% above"
        lines.append(f"| {s.scenario} | {label} | {k} | {s.mean_steps:.1f} | {vs_one} | "
                     f"{vs_base} |")
    return lines
