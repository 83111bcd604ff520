"""The field benchmark: named scenarios x policies, resumable, spread over Dask, with the oracle.

A scenario file (TOML, or JSON with the same shape) holds `[defaults]` and one table per
scenario under `[scenarios.NAME]`. A scenario's keys are the field model's own
(`planner.config.ModelConfig`: n, levels, p_move, obs_accuracy, p_target_move, r_found,
r_out, discount, max_steps) and the scenario's:

- `launch`: "centre" (the field's centre), "edge" (the middle of the south edge, y = 0:
  teams launch from a road), or a cell [x, y] or [x, y, z]; at the top level unless z is given;
- `prior`: "uniform", or a lost-person prior (`planner.priors.lost_person_prior`'s fields:
  `category` or `rings_km`, `lkp` [x, y], and optional `corridor` [[x, y], ...],
  `corridor_factor`, `corridor_halfwidth` in cells, `floor`); or explicit weights as
  the model's `prior` list (n*n, y-major);
- `cell_m`: a cell's side in metres (the prior's rings are in km);
- `battery_minutes` and `step_seconds`: the flight budget, max_steps = floor(60 *
  battery_minutes / step_seconds) unless `max_steps` is given;
- `description`: free text for the report.

Everything is checked when the file is read, by the model's own validation, and a bad
value is a `ValueError` naming `scenarios.NAME.field`; so is a budget too short to reach
every cell the prior allows from the launch point at level 1 with exact moves.

Episodes are `research.episodes.run_episode` from the scenario's launch cell: episode i
uses world seed (seed, i) for every policy, so all policies and the oracle meet the same
targets. They end when the target is found or the budget is spent (a drone must land):
the steps of an episode not found count as max_steps, so mean, median and p90 are
censored there (shown as "≥" when they touch it). Stored like `research.reproduce`
(one append-only JSON-lines file per scenario and policy, keyed by the full config), so a
rerun runs only what is missing, and run by its sweep (`run_sweep`, with `run_field_chunk`).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.config import steps_in_budget
from research.reproduce import ResultStore, Setting, record_to_dict

# The benchmark's own scenarios (the CLI names the same file without importing this module).
SCENARIOS_FILE = Path(__file__).resolve().parent / "scenarios" / "field.toml"
SCENARIO_KEYS = {"launch", "prior", "cell_m", "battery_minutes", "step_seconds", "description"}
MODEL_KEYS = {"n", "levels", "p_move", "obs_accuracy", "p_target_move", "r_found", "r_out",
              "discount", "max_steps"}
# Algorithms that take no search budget: time_ms and simulations are not theirs.
UNBUDGETED = ("heuristic", "random", "lawnmower", "lawnmower-look", "prior-greedy",
              "pos-greedy")
ORACLE = "oracle"
BOOTSTRAP_RESAMPLES = 2000


@dataclass(frozen=True)
class Scenario:
    """One named scenario: the field model, the launch cell and the flight budget's origin."""

    name: str
    model: Any  # planner.config.ModelConfig
    start: dict[str, int]
    cell_m: float | None = None
    battery_minutes: float | None = None
    step_seconds: float | None = None
    description: str = ""
    prior_spec: Any = None

    @property
    def max_steps(self) -> int:
        return int(self.model.max_steps)


def _number(where: str, value: Any, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
            or not low < value <= high:
        raise ValueError(f"{where}: {value!r} is not a number in ({low}, {high}]")
    return float(value)


def _launch(where: str, value: Any, n: int, levels: int) -> dict[str, int]:
    if value in (None, "centre", "center"):
        return {"x": n // 2, "y": n // 2, "z": levels}
    if value == "edge":
        return {"x": n // 2, "y": 0, "z": levels}
    if isinstance(value, Sequence) and not isinstance(value, str) and len(value) in (2, 3):
        cell = list(value) + ([levels] if len(value) == 2 else [])
        for axis, v, high in zip("xyz", cell, (n - 1, n - 1, levels), strict=True):
            low = 1 if axis == "z" else 0
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
                raise ValueError(f"{where}: {axis} = {v!r} is outside [{low}, {high}]")
        return {"x": cell[0], "y": cell[1], "z": cell[2]}
    raise ValueError(f"{where}: expected \"centre\", \"edge\" or a cell [x, y] or [x, y, z], "
                     f"got {value!r}")


def farthest_steps(model: Any, start: Mapping[str, int]) -> int:
    """Steps with exact moves from the launch to the farthest cell the prior allows, at level 1."""
    n = model.n
    ys, xs = np.mgrid[0:n, 0:n]
    distance = np.abs(xs - start["x"]) + np.abs(ys - start["y"]) + (start["z"] - 1)
    if model.prior is not None:
        allowed = np.asarray(model.prior).reshape(n, n) > 0.0
        distance = np.where(allowed, distance, 0)
    return int(distance.max())


def build_scenario(name: str, data: Mapping[str, Any], defaults: Mapping[str, Any]) -> Scenario:
    """One scenario from its table and the file's defaults; `ValueError` names the field."""
    from planner.config import ModelConfig
    from planner.priors import prior_from_spec

    where = f"scenarios.{name}"
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected a table of fields")
    merged = {**defaults, **data}
    unknown = sorted(set(merged) - SCENARIO_KEYS - MODEL_KEYS - {"prior"})
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown field (scenario fields: "
                         f"{sorted(SCENARIO_KEYS)}; model fields: {sorted(MODEL_KEYS)})")
    if "n" not in merged:
        raise ValueError(f"{where}.n: the field's size is required")
    cell_m = battery = step = None
    try:
        if merged.get("cell_m") is not None:
            cell_m = _number("cell_m", merged["cell_m"], 0.0, 1e5)
        if merged.get("battery_minutes") is not None:
            battery = _number("battery_minutes", merged["battery_minutes"], 0.0, 1e4)
        if merged.get("step_seconds") is not None:
            step = _number("step_seconds", merged["step_seconds"], 0.0, 1e4)
        model_fields = {k: merged[k] for k in MODEL_KEYS if k in merged}
        if "max_steps" not in model_fields:
            if battery is None or step is None:
                raise ValueError("max_steps: give max_steps, or battery_minutes and step_seconds")
            model_fields["max_steps"] = steps_in_budget(battery, step)
            if model_fields["max_steps"] < 1:
                raise ValueError(f"max_steps: a {battery:g}-minute battery at {step:g} s a step "
                                 "flies no step")
        prior_spec = merged.get("prior", "uniform")
        if isinstance(prior_spec, list):
            prior = prior_spec
        else:
            n = merged["n"]
            if isinstance(n, bool) or not isinstance(n, int):
                raise ValueError(f"n: {n!r} is not an integer")
            prior = prior_from_spec(n, prior_spec, cell_m)
        model = ModelConfig.from_dict({"variant": "field", **model_fields, "prior": prior})
        start = _launch("launch", merged.get("launch"), model.n, model.n_levels)
        needed = farthest_steps(model, start)
        if model.max_steps < needed:
            budget = f" ({battery:g} min at {step:g} s a step)" if battery and step \
                and "max_steps" not in merged else ""
            raise ValueError(f"max_steps: {model.max_steps} steps{budget} cannot be flown: the "
                             f"farthest cell the prior allows is {needed} steps from the launch")
        if model.prior is not None and farthest_steps(model, start) == 0 and start["z"] == 1:
            raise ValueError("launch: the prior puts all its weight under the launch cell")
    except ValueError as error:
        raise ValueError(f"{where}.{error}") from None
    description = merged.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"{where}.description: expected text")
    return Scenario(name, model, start, cell_m, battery, step, description, prior_spec)


def load_scenarios(path: str | Path, only: Sequence[str] | None = None) -> list[Scenario]:
    """The scenarios of a TOML or JSON file (in file order), or those named in `only`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ValueError(f"scenarios: cannot read {path}: {error.strerror or error}") from None
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        raise ValueError(f"scenarios: {path} is not valid {path.suffix.lstrip('.') or 'TOML'}: "
                         f"{error}") from None
    if not isinstance(data, dict):
        raise ValueError(f"scenarios: {path} holds no table")
    unknown = sorted(set(data) - {"defaults", "scenarios"})
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown top-level table (expected defaults, scenarios)")
    defaults = data.get("defaults", {})
    tables = data.get("scenarios")
    if not isinstance(defaults, dict):
        raise ValueError("defaults: expected a table")
    if not isinstance(tables, dict) or not tables:
        raise ValueError(f"scenarios: {path} defines no [scenarios.NAME] table")
    scenarios = [build_scenario(name, table, defaults) for name, table in tables.items()]
    if only:
        names = [s.name for s in scenarios]
        for name in only:
            if name not in names:
                raise ValueError(f"--only: no scenario {name!r} (the file has {names})")
        scenarios = [s for s in scenarios if s.name in only]
    return scenarios


# --- settings and running ----------------------------------------------------------------------

@dataclass(frozen=True)
class PolicySpec:
    """A policy to fly: an algorithm name and planner fields over its defaults."""

    algorithm: str
    fields: dict[str, Any] = field(default_factory=dict)


def parse_policy(text: str) -> PolicySpec:
    """`NAME` or `NAME:JSON` (planner fields, e.g. pomcp:{"leaf": "rollout"})."""
    name, _, extra = text.strip().partition(":")
    fields: dict[str, Any] = {}
    if extra:
        try:
            fields = json.loads(extra)
        except json.JSONDecodeError as error:
            raise ValueError(f"--policy: {text!r}: the fields are not JSON ({error.msg})") from None
        if not isinstance(fields, dict):
            raise ValueError(f"--policy: {text!r}: the fields must be a JSON object")
    return PolicySpec(name.strip(), fields)


def policy_label(planner: Mapping[str, Any], fields: Mapping[str, Any]) -> str:
    label = str(planner["algorithm"])
    if label not in UNBUDGETED:
        budget = []
        if planner.get("time_ms") is not None:
            budget.append(f"{planner['time_ms']:g}ms")
        if planner.get("simulations") is not None:
            budget.append(f"{planner['simulations']}sims")
        label += "@" + "/".join(budget)
    shown = {k: v for k, v in fields.items() if k not in ("time_ms", "simulations", "seed")}
    nested = shown.pop("settings", None)
    if isinstance(nested, Mapping):
        shown.update(nested)
    if shown:
        label += "[" + ",".join(f"{k}={v}" for k, v in sorted(shown.items())) + "]"
    return label


def build_settings(scenarios: Sequence[Scenario], policies: Sequence[PolicySpec], *,
                   time_ms: float | None = 100.0, simulations: int | None = None, seed: int = 1,
                   oracle: bool = True) -> list[Setting]:
    """The benchmark's settings; `ValueError` naming the field for a bad policy, before any run."""
    from planner.config import ALGORITHMS, PlannerConfig
    from planner.policy import make_policy, resolved_search

    settings: list[Setting] = []
    for scenario in scenarios:
        model_dict = scenario.model.to_dict()
        base_key = {"scenario": scenario.name, "start": scenario.start, "bench": "field"}
        if oracle:
            settings.append(Setting(f"{scenario.name}/{ORACLE}", model_dict,
                                    {"algorithm": ORACLE, "seed": seed, "rule": "value-iteration"},
                                    base_key))
        for spec in policies:
            if spec.algorithm not in ALGORITHMS:
                raise ValueError(f"--policies: {spec.algorithm!r} is not one of {ALGORITHMS}")
            fields = dict(spec.fields)
            # field-search's knobs are not planner fields: `settings` carries them.
            search_settings = fields.pop("settings", None) if spec.algorithm == "field-search" \
                else None
            data: dict[str, Any] = {"algorithm": spec.algorithm, "seed": seed}
            if spec.algorithm in UNBUDGETED:
                data["time_ms"] = None
            else:
                data["time_ms"] = time_ms
                data["simulations"] = simulations
            data.update(fields)
            try:
                field_settings = field_search_settings(search_settings) \
                    if spec.algorithm == "field-search" else None
                planner = PlannerConfig.from_dict(data)
                # Fails here, not in a worker, for a policy that cannot fly this model.
                make_policy(scenario.model, planner, start=scenario.start)
            except ValueError as error:
                raise ValueError(f"--policies: {spec.algorithm} on scenario {scenario.name}: "
                                 f"{error}") from None
            key = dict(base_key)
            if spec.algorithm == "pomcp":
                key["search"] = resolved_search(scenario.model, planner)
            elif spec.algorithm == "field-search":
                from planner.field_search import FIELD_SEARCH_VERSION, FieldSearchSettings

                # Its knobs are not planner fields: the settings flown and the code's version are.
                key["search"] = {"settings": settings_key(field_settings or FieldSearchSettings()),
                                 "version": FIELD_SEARCH_VERSION}
            settings.append(Setting(f"{scenario.name}/{policy_label(planner.to_dict(), spec.fields)}",
                                    model_dict, planner.to_dict(), key))
    return settings


# FieldSearchSettings fields added after episodes were stored, with the value that changes
# nothing: a key holds them only when set, so that the stored episodes keep their keys.
KEYED_WHEN_SET = {"temper_horizon": 0}


def settings_key(settings: Any) -> dict[str, Any]:
    """The stored key's form of `FieldSearchSettings` (every field, but those of
    `KEYED_WHEN_SET` at their value that changes nothing)."""
    fields = asdict(settings)
    for name, off in KEYED_WHEN_SET.items():
        if fields.get(name) == off:
            del fields[name]
    return fields


def field_search_settings(fields: Any) -> Any:
    """`FieldSearchSettings` from a policy's `settings` object (None: the defaults);
    `ValueError` naming the knob for a bad one."""
    from planner.field_search import FieldSearchSettings

    if fields is None:
        return FieldSearchSettings()
    if not isinstance(fields, Mapping):
        raise ValueError("settings: expected a JSON object of FieldSearchSettings fields")
    known = set(FieldSearchSettings.__dataclass_fields__)
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ValueError(f"settings: {unknown[0]!r} is not one of {sorted(known)}")
    return FieldSearchSettings(**fields)


def oracle_record(model: Any, seed: int, index: int, start: Mapping[str, int]) -> Any:
    """The oracle's episode `index` on the world seed (seed, index) of `run_episode`."""
    from planner._numba import make_rng
    from planner.field_baselines import oracle_episode
    from planner.problem import SearchProblem
    from research.episodes import WORLD_STREAM, EpisodeRecord, start_state

    problem = SearchProblem(model)
    world_rng = make_rng(seed, WORLD_STREAM + index)
    state = start_state(problem, world_rng, start)
    steps, found, total = oracle_episode(problem.ip, problem.fp, state, world_rng,
                                         model.max_steps, model.discount)
    return EpisodeRecord(index, float(total), int(steps), 0, bool(found), (), 0)


def warm_field_search(settings: Any = None, drones: int = 0) -> None:
    """Compile (or load from numba's cache) field-search's kernels, and with `drones` > 0 a
    team's, by one untimed decision on a 5x5 field: a time-budgeted decision that paid for
    the compile would run past its deadline and value fewer candidates, so the first
    episode of a process would not be what every later one is."""
    from planner.config import ModelConfig
    from planner.field_search import FieldSearch, FieldSearchSettings
    from planner.problem import SearchProblem

    problem = SearchProblem(ModelConfig(variant="field", n=5, levels=3))
    belief = np.full(25, 1.0 / 25)
    search = FieldSearch(problem, settings if settings is not None else FieldSearchSettings())
    for sighted in (False, True):
        search.plan(belief, 2 + 5 * 2 + 25 * 2, 10, None, None, sighted=sighted)
    if drones > 0:
        from planner.team_search import TeamSearch

        team = TeamSearch(problem, drones)
        team.plan(belief, [x + 25 * 2 for x in range(drones)], 10, None)


def run_field_chunk(setting: Setting, indices: Sequence[int],
                    vector_dir: str | None = None) -> list[dict[str, Any]]:
    """Episodes `indices` of one benchmark setting (what a Dask worker runs)."""
    import time

    from planner.config import ModelConfig, PlannerConfig
    from research.episodes import build_policy, run_episode

    model = ModelConfig.from_dict(setting.model)
    start = dict(setting.extra_key["start"])
    out = []
    if setting.planner["algorithm"] == ORACLE:
        for index in indices:
            began = time.perf_counter()
            record = oracle_record(model, int(setting.planner["seed"]), int(index), start)
            out.append(record_to_dict(record, time.perf_counter() - began))
        return out
    planner = PlannerConfig.from_dict(setting.planner)
    if planner.algorithm == "field-search":
        from planner.field_policy import FieldSearchPolicy

        settings = field_search_settings(setting.extra_key["search"]["settings"])
        policy = FieldSearchPolicy(model, planner, start=start, settings=settings)
        warm_field_search(settings)
    else:
        policy = build_policy(model, planner, start=start)
    for index in indices:
        began = time.perf_counter()
        record = run_episode(model, planner, int(index), start=start, policy=policy)
        out.append(record_to_dict(record, time.perf_counter() - began))
    return out


# --- statistics --------------------------------------------------------------------------------

@dataclass(frozen=True)
class FieldSummary:
    scenario: str
    policy: str
    episodes: int
    max_steps: int
    mean_steps: float
    mean_steps_ci95: float
    median_steps: float
    median_ci: tuple[float, float]
    p90_steps: float
    p90_ci: tuple[float, float]
    found_share: float
    censored: int
    mean_return: float
    return_ci95: float
    latency_p50_ms: float
    latency_p99_ms: float
    simulations_per_decision: float


def bootstrap_interval(values: np.ndarray, quantile: float, seed: int,
                       resamples: int = BOOTSTRAP_RESAMPLES) -> tuple[float, float]:
    """95% percentile-bootstrap interval of the `quantile` (0..100) of `values`, seeded."""
    if values.size < 2:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, values.size, size=(resamples, values.size))
    stats = np.percentile(values[picks], quantile, axis=1)
    low, high = np.percentile(stats, [2.5, 97.5])
    return float(low), float(high)


def summarise_field(scenario: str, policy: str, records: Sequence[Mapping[str, Any]],
                    max_steps: int, seed: int = 0) -> FieldSummary:
    """Figures of one scenario and policy from its episode records (unfound count at max_steps)."""
    from research.episodes import mean_interval

    if not records:
        raise ValueError("records: no episodes to summarise")
    steps = np.array([min(r["steps"], max_steps) if r["found"] else max_steps for r in records],
                     dtype=np.float64)
    found = np.array([bool(r["found"]) for r in records])
    returns = np.array([r["discounted_return"] for r in records], dtype=np.float64)
    latencies = np.concatenate([np.asarray(r["latencies_ms"], dtype=np.float64) for r in records])
    decisions = latencies.size
    mean, mean_ci = mean_interval(steps)
    mean_return, return_ci = mean_interval(returns)
    return FieldSummary(
        scenario=scenario, policy=policy, episodes=len(records), max_steps=max_steps,
        mean_steps=mean, mean_steps_ci95=mean_ci,
        median_steps=float(np.percentile(steps, 50)),
        median_ci=bootstrap_interval(steps, 50, seed),
        p90_steps=float(np.percentile(steps, 90)),
        p90_ci=bootstrap_interval(steps, 90, seed + 1),
        found_share=float(found.mean()), censored=int((~found).sum()),
        mean_return=mean_return, return_ci95=return_ci,
        latency_p50_ms=float(np.percentile(latencies, 50)) if decisions else math.nan,
        latency_p99_ms=float(np.percentile(latencies, 99)) if decisions else math.nan,
        simulations_per_decision=sum(r["simulations"] for r in records) / decisions
        if decisions else math.nan)


def success_curve(records: Sequence[Mapping[str, Any]], max_steps: int) -> np.ndarray:
    """P(found by step t) for t = 0..max_steps (index t)."""
    curve = np.zeros(max_steps + 1)
    for r in records:
        if r["found"] and r["steps"] <= max_steps:
            curve[int(r["steps"]):] += 1.0
    return curve / max(len(records), 1)


def stored_records(store: ResultStore, setting: Setting, episodes: int) -> list[dict[str, Any]]:
    have = store.load(setting)
    return [have[i] for i in range(episodes) if i in have]
