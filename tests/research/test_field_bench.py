"""`uav-search field-bench`: scenario files and their errors, the statistics, a seeded run."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from research.field_bench import (
    bootstrap_interval,
    load_scenarios,
    success_curve,
    summarise_field,
)
from uav_search.cli import main

SCENARIOS = Path(__file__).resolve().parents[2] / "research" / "scenarios" / "field.toml"


def _record(steps: int, found: bool = True, latencies: tuple = (1.0,), sims: int = 0) -> dict:
    return {"index": 0, "steps": steps, "found": found, "discounted_return": 0.95 ** steps,
            "latencies_ms": list(latencies), "simulations": sims, "looks": 0}


# --- the statistics on synthetic episodes -----------------------------------------------------

def test_summary_of_known_episodes() -> None:
    records = [_record(s, latencies=(float(s),), sims=10 * s) for s in range(1, 11)]
    summary = summarise_field("s", "p", records, max_steps=50, seed=3)
    steps = np.arange(1, 11, dtype=float)
    assert summary.mean_steps == pytest.approx(5.5)
    assert summary.mean_steps_ci95 == pytest.approx(1.96 * steps.std(ddof=1) / math.sqrt(10))
    assert summary.median_steps == pytest.approx(5.5)
    assert summary.p90_steps == pytest.approx(9.1)
    assert summary.found_share == 1.0 and summary.censored == 0
    assert summary.latency_p50_ms == pytest.approx(5.5)
    assert summary.simulations_per_decision == pytest.approx(10 * 55 / 10)
    low, high = summary.median_ci
    assert low <= 5.5 <= high and low >= 1 and high <= 10
    assert summary.median_ci == summarise_field("s", "p", records, 50, seed=3).median_ci


def test_unfound_episodes_count_at_the_budget() -> None:
    records = [_record(4), _record(6), _record(999, found=False), _record(50, found=False)]
    summary = summarise_field("s", "p", records, max_steps=20)
    assert summary.mean_steps == pytest.approx((4 + 6 + 20 + 20) / 4)
    assert summary.found_share == 0.5 and summary.censored == 2
    assert summary.median_steps == pytest.approx(13.0)


def test_bootstrap_interval_of_a_constant_is_the_constant_and_is_seeded() -> None:
    assert bootstrap_interval(np.full(30, 7.0), 90, seed=1) == (7.0, 7.0)
    values = np.random.default_rng(0).exponential(20.0, 200)
    first = bootstrap_interval(values, 50, seed=4)
    assert first == bootstrap_interval(values, 50, seed=4)
    assert first[0] < np.median(values) < first[1]
    # The median of an exponential(20) is 20 ln 2 = 13.9: the interval covers it here.
    assert first[0] < 13.9 < first[1]


def test_success_curve_is_the_share_found_by_each_step() -> None:
    records = [_record(2), _record(2), _record(5), _record(10, found=False)]
    curve = success_curve(records, max_steps=10)
    assert curve.shape == (11,)
    assert list(curve[:6]) == [0.0, 0.0, 0.5, 0.5, 0.5, 0.75]
    assert curve[-1] == 0.75


# --- scenario files ----------------------------------------------------------------------------

def test_the_shipped_scenarios_hold_what_the_benchmark_needs() -> None:
    scenarios = load_scenarios(SCENARIOS)
    shapes = {(s.model.n, s.model.n_levels, s.model.prior is None, s.model.p_target_move)
              for s in scenarios}
    assert (21, 5, True, 0.0) in shapes and (21, 5, False, 0.0) in shapes
    assert (41, 6, False, 0.0) in shapes and (41, 6, False, 0.05) in shapes
    assert (81, 8, False, 0.05) in shapes
    launches = {(s.start["x"], s.start["y"]) == (s.model.n // 2, s.model.n // 2) for s in scenarios}
    assert launches == {True, False}  # the centre and an edge
    for s in scenarios:
        assert s.model.p_move == 0.94 and s.model.obs_accuracy == 0.9
        assert s.model.max_steps == 300  # 25 minutes at 5 s a step
    assert [s.name for s in load_scenarios(SCENARIOS, ["21x21-dementia-edge"])] == \
        ["21x21-dementia-edge"]


def _write(tmp_path: Path, text: str, suffix: str = ".toml") -> Path:
    path = tmp_path / f"scenarios{suffix}"
    path.write_text(text, encoding="utf-8")
    return path


GOOD = """
[defaults]
p_move = 0.94
obs_accuracy = 0.9
battery_minutes = 25
step_seconds = 5
cell_m = 20

[scenarios.small]
n = 3
levels = 2
"""


@pytest.mark.parametrize(("extra", "message"), [
    ("colour = 3", r"^scenarios\.small\.colour: unknown field"),
    ("p_move = 1.5", r"^scenarios\.small\.p_move: 1\.5 is outside"),
    ("p_target_move = -0.1", r"^scenarios\.small\.p_target_move:"),
    ("launch = [3, 0]", r"^scenarios\.small\.launch: x = 3 is outside"),
    ("launch = \"roof\"", r"^scenarios\.small\.launch: expected"),
    ("prior = [1, 1, 1, -1, 1, 1, 1, 1, 1]", r"^scenarios\.small\.prior\[3\]: -1 is outside"),
    ("prior = [0, 0, 0, 0, 0, 0, 0, 0, 0]", r"^scenarios\.small\.prior: the weights sum to zero"),
    ("prior = [1, 1, 1]", r"^scenarios\.small\.prior: expected 9 weights"),
    ("prior = { category = \"yeti\", lkp = [1, 1] }", r"^scenarios\.small\.prior\.category:"),
    ("prior = { category = \"hiker\", lkp = [5, 1] }", r"^scenarios\.small\.prior\.lkp: x = 5"),
    ("prior = { category = \"hiker\", lkp = [1, 1], floor = 2.0 }", r"^scenarios\.small\.prior\.floor:"),
    ("max_steps = 2", r"^scenarios\.small\.max_steps: 2 steps cannot be flown: the farthest cell "
                      r"the prior allows is 3 steps"),
    ("battery_minutes = 0.1", r"^scenarios\.small\.max_steps: 1 steps \(0\.1 min at 5 s a step\) "
                              r"cannot be flown"),
    ("step_seconds = -5", r"^scenarios\.small\.step_seconds:"),
    ("n = 500", r"^scenarios\.small\.n: 500 is outside"),
])
def test_a_bad_scenario_names_its_field(tmp_path: Path, extra: str, message: str) -> None:
    key = extra.split(" =")[0]
    text = GOOD.replace(f"{key} = 3\n", "") if key == "n" else GOOD
    with pytest.raises(ValueError, match=message):
        load_scenarios(_write(tmp_path, text + extra + "\n"))


def test_a_scenario_prior_that_leaves_a_cell_out_needs_less_budget(tmp_path: Path) -> None:
    # Only the launch's own row is possible: one step away at most, plus the descent.
    text = GOOD + "max_steps = 3\nlaunch = [0, 0, 2]\nprior = [1, 1, 0, 0, 0, 0, 0, 0, 0]\n"
    (scenario,) = load_scenarios(_write(tmp_path, text))
    assert scenario.max_steps == 3 and scenario.start == {"x": 0, "y": 0, "z": 2}


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"^scenarios: .* is not valid toml"):
        load_scenarios(_write(tmp_path, "[scenarios.a\n"))
    with pytest.raises(ValueError, match=r"^scenarios: .* is not valid json"):
        load_scenarios(_write(tmp_path, "{", ".json"))
    with pytest.raises(ValueError, match=r"^scenarios: .* defines no \[scenarios.NAME\]"):
        load_scenarios(_write(tmp_path, "[defaults]\nn = 3\n"))
    with pytest.raises(ValueError, match=r"^scenarios: cannot read"):
        load_scenarios(tmp_path / "missing.toml")
    with pytest.raises(ValueError, match=r"^--only: no scenario 'b'"):
        load_scenarios(_write(tmp_path, GOOD), ["b"])
    # JSON, with a NaN weight.
    data = {"scenarios": {"j": {"n": 3, "levels": 2, "max_steps": 10,
                                "prior": [1, 1, 1, 1, float("nan"), 1, 1, 1, 1]}}}
    with pytest.raises(ValueError, match=r"^scenarios\.j\.prior\[4\]: nan is not a finite number"):
        load_scenarios(_write(tmp_path, json.dumps(data), ".json"))


# --- the command -------------------------------------------------------------------------------

TINY = """
[defaults]
p_move = 0.9
obs_accuracy = 0.9
max_steps = 60
cell_m = 20

[scenarios.tiny-uniform]
n = 7
levels = 3

[scenarios.tiny-walking]
n = 7
levels = 3
launch = "edge"
p_target_move = 0.1
prior = { category = "dementia", lkp = [2, 5], corridor = [[0, 5], [6, 3]], floor = 0.1 }
"""

STABLE = ("scenario", "policy", "episodes", "mean_steps", "median_steps", "median_ci_low",
          "median_ci_high", "p90_steps", "found_share", "mean_return", "simulations_per_decision")


def _table(out: Path) -> list[dict]:
    with open(out / "field-results.csv", encoding="utf-8") as handle:
        return [{k: row[k] for k in STABLE} for row in csv.DictReader(handle)]


def test_a_seeded_run_on_a_simulation_budget_is_the_same_twice_and_resumes(tmp_path: Path) -> None:
    scenarios = _write(tmp_path, TINY)
    common = ["field-bench", "--scenarios", str(scenarios), "--episodes", "4",
              "--policies", "prior-greedy,pos-greedy,lawnmower-look,pomcp", "--time-ms", "none",
              "--simulations", "40", "--workers", "1", "--no-progress", "--seed", "3"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert main([*common, "--out", str(tmp_path / "b")]) == 0
    first, second = _table(tmp_path / "a"), _table(tmp_path / "b")
    assert first == second
    policies = {row["policy"] for row in first}
    assert policies == {"oracle", "prior-greedy", "pos-greedy", "lawnmower-look", "pomcp@40sims"}
    assert all(row["episodes"] == "4" for row in first)
    assert (tmp_path / "a" / "field-results" / "tiny-walking.png").stat().st_size > 0
    report = (tmp_path / "a" / "field-results.md").read_text(encoding="utf-8")
    assert "| tiny-walking | oracle |" in report and "tiny-walking.png" in report
    # A rerun runs nothing: one logged run only.
    runs = (tmp_path / "a" / "runs.jsonl").read_text(encoding="utf-8").splitlines()
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert (tmp_path / "a" / "runs.jsonl").read_text(encoding="utf-8").splitlines() == runs
    # Raising --episodes runs only the new ones, the old ones are kept.
    assert main([*common[:4], "6", *common[5:], "--out", str(tmp_path / "a"),
                 "--only", "tiny-uniform"]) == 0
    rows = _table(tmp_path / "a")
    assert {row["episodes"] for row in rows} == {"6"}
    entry = json.loads((tmp_path / "a" / "runs.jsonl").read_text(encoding="utf-8").splitlines()[-1])
    assert entry["episodes_ran"] == 5 * 2


def test_the_command_refuses_bad_policies_and_files(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    scenarios = _write(tmp_path, TINY)
    base = ["field-bench", "--scenarios", str(scenarios), "--out", str(tmp_path / "o"),
            "--workers", "1", "--no-progress", "--episodes", "1"]
    assert main([*base, "--policies", "teleport"]) == 2
    assert "--policies: 'teleport' is not one of" in capsys.readouterr().err
    assert main([*base, "--policies", "alpha-vectors"]) == 2
    assert "policy_file" in capsys.readouterr().err
    assert main([*base, "--policies", "pomcp", "--time-ms", "none"]) == 2
    assert "--time-ms: a search needs a budget" in capsys.readouterr().err
    assert main([*base, "--policy", "pomcp:{bad"]) == 2
    assert "not JSON" in capsys.readouterr().err
    bad = _write(tmp_path, TINY.replace("n = 7\nlevels = 3\nlaunch", "n = 7\nlevels = 9\nlaunch"),
                 ".bad.toml")
    assert main(["field-bench", "--scenarios", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "scenarios.tiny-walking.levels: 9 is outside" in capsys.readouterr().err
    assert not (tmp_path / "o" / "episodes").exists()


def test_policies_by_name_with_planner_fields_and_their_labels(tmp_path: Path) -> None:
    from research.field_bench import build_settings, parse_policy

    (scenario,) = load_scenarios(_write(tmp_path, TINY), ["tiny-uniform"])
    specs = [parse_policy("pos-greedy"), parse_policy('pomcp:{"leaf": "rollout"}')]
    settings = build_settings([scenario], specs, time_ms=100.0, seed=5)
    labels = [s.label for s in settings]
    assert labels == ["tiny-uniform/oracle", "tiny-uniform/pos-greedy",
                      "tiny-uniform/pomcp@100ms[leaf=rollout]"]
    assert settings[1].planner["time_ms"] is None and settings[1].planner["seed"] == 5
    assert settings[2].planner["leaf"] == "rollout" and settings[2].planner["time_ms"] == 100.0
    assert settings[2].extra_key["start"] == scenario.start
    # Another launch is another setting: its episodes are not mixed with these.
    moved = build_settings([load_scenarios(_write(tmp_path, TINY.replace(
        "n = 7\nlevels = 3\n\n", "n = 7\nlevels = 3\nlaunch = \"edge\"\n\n", 1)),
        ["tiny-uniform"])[0]], specs[:1], seed=5)
    assert moved[1].key != settings[1].key
    with pytest.raises(ValueError, match=r"^--policies: pomcp on scenario tiny-uniform: leaf:"):
        build_settings([scenario], [parse_policy('pomcp:{"leaf": "oak"}')])


def test_field_search_episodes_are_keyed_by_its_settings_and_code_version(tmp_path: Path,
                                                                          monkeypatch) -> None:
    """Its knobs are not planner fields: episodes of older code must not be reused."""
    import planner.field_search as field_search
    from research.field_bench import build_settings, parse_policy

    (scenario,) = load_scenarios(_write(tmp_path, TINY), ["tiny-uniform"])
    specs = [parse_policy("field-search")]
    (_, before) = build_settings([scenario], specs, time_ms=100.0, seed=5)
    assert before.extra_key["search"]["version"] == field_search.FIELD_SEARCH_VERSION
    monkeypatch.setattr(field_search, "FIELD_SEARCH_VERSION", field_search.FIELD_SEARCH_VERSION + 1)
    (_, after) = build_settings([scenario], specs, time_ms=100.0, seed=5)
    assert after.key != before.key


def test_a_later_knob_is_keyed_only_when_set(tmp_path: Path) -> None:
    """A settings field added after episodes were stored leaves their key as it was."""
    from research.field_bench import KEYED_WHEN_SET, build_settings, parse_policy

    (scenario,) = load_scenarios(_write(tmp_path, TINY), ["tiny-uniform"])
    (_, default) = build_settings([scenario], [parse_policy("field-search")], time_ms=100.0, seed=5)
    (_, off) = build_settings([scenario], [parse_policy('field-search:{"settings": {"temper_horizon": 0}}')],
                              time_ms=100.0, seed=5)
    (_, on) = build_settings([scenario], [parse_policy('field-search:{"settings": {"temper_horizon": 150}}')],
                             time_ms=100.0, seed=5)
    assert "temper_horizon" in KEYED_WHEN_SET
    assert "temper_horizon" not in default.extra_key["search"]["settings"]
    assert off.key == default.key
    assert on.extra_key["search"]["settings"]["temper_horizon"] == 150 and on.key != default.key


def test_field_search_settings_are_flown_keyed_and_checked(tmp_path: Path) -> None:
    """`field-search:{"settings": {...}}` flies those FieldSearchSettings, under its own key."""
    from planner.config import PlannerConfig
    from planner.field_policy import FieldSearchPolicy
    from planner.field_search import FieldSearchSettings
    from research.episodes import run_episode
    from research.field_bench import build_settings, parse_policy, run_field_chunk

    (scenario,) = load_scenarios(_write(tmp_path, TINY), ["tiny-uniform"])
    specs = [parse_policy("field-search"),
             parse_policy('field-search:{"settings": {"tour_cells": 2, "repeats": 1}}')]
    (default, variant) = build_settings([scenario], specs, time_ms=None, simulations=5000,
                                        seed=5, oracle=False)
    assert variant.key != default.key
    assert "repeats=1" in variant.label and "tour_cells=2" in variant.label
    assert variant.extra_key["search"]["settings"]["tour_cells"] == 2
    assert "settings" not in variant.planner
    flown = run_field_chunk(variant, [0, 1, 2])
    planner = PlannerConfig.from_dict(variant.planner)
    policy = FieldSearchPolicy(scenario.model, planner, start=scenario.start,
                               settings=FieldSearchSettings(tour_cells=2, repeats=1))
    by_hand = [run_episode(scenario.model, planner, i, start=scenario.start, policy=policy)
               for i in range(3)]
    assert [(r["steps"], r["simulations"]) for r in flown] == \
        [(r.steps, r.simulations) for r in by_hand]
    # The default's repeated looks value more leaves: the variant's knobs were the ones flown.
    assert [r["simulations"] for r in run_field_chunk(default, [0, 1, 2])] != \
        [r["simulations"] for r in flown]
    with pytest.raises(ValueError, match=r"^--policies: field-search on scenario tiny-uniform: "
                                         r"settings: 'tour' is not one of"):
        build_settings([scenario], [parse_policy('field-search:{"settings": {"tour": 2}}')])
    with pytest.raises(ValueError, match=r"tour_cells: 0 is outside"):
        build_settings([scenario], [parse_policy('field-search:{"settings": {"tour_cells": 0}}')])
