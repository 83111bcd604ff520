"""`uav-search team-bench`: the team's episode, its rule checked every round, the command."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

import planner.team
from planner.config import EAST, LOOK, WEST, PlannerConfig
from research.episodes import run_episode
from research.field_bench import load_scenarios
from research.team_bench import DeconflictionError, parse_team_policy, run_team_episode, team_starts
from uav_search.cli import main

FIELD_SCENARIOS = Path(__file__).resolve().parents[2] / "research" / "scenarios" / "field.toml"

SMALL = """
[defaults]
p_move = 0.94
obs_accuracy = 0.9
max_steps = 60

[scenarios.small-walking]
n = 9
levels = 3
launch = "edge"
p_target_move = 0.05
prior = "uniform"
"""


@pytest.fixture
def scenario_file(tmp_path: Path) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


@pytest.fixture
def scenario(scenario_file: Path):
    return load_scenarios(scenario_file)[0]


def team_search(drones: int, seed: int = 1) -> dict:
    return {"algorithm": "team-search", "drones": drones, "seed": seed, "time_ms": 100.0,
            "coordination": "arrival"}


def test_a_team_of_one_flies_field_searchs_episode(scenario) -> None:
    planner = PlannerConfig.from_dict({"algorithm": "field-search", "seed": 1, "time_ms": 100.0})
    for index in range(3):
        single = run_episode(scenario.model, planner, index, start=scenario.start)
        team = run_team_episode(scenario, team_search(1), index)
        assert (team["steps"], team["found"], team["looks"]) == \
            (single.steps, single.found, single.looks)


@pytest.mark.parametrize("index", [21])
def test_a_team_of_one_flies_field_searchs_episode_on_a_tied_prior(index: int) -> None:
    """The ring prior leaves many cells of equal weight, whose order the single-drone planner
    reads: a team of one must hand it the very weights field-search's filter holds (a second
    normalisation moves them by an ulp, reorders ties, and turns the drone elsewhere)."""
    scenario = {s.name: s for s in load_scenarios(FIELD_SCENARIOS)}[
        "41x41-dementia-static-centre"]
    planner = PlannerConfig.from_dict({"algorithm": "field-search", "seed": 1, "time_ms": None})
    single = run_episode(scenario.model, planner, index, start=scenario.start)
    team = run_team_episode(scenario, {**team_search(1), "time_ms": None}, index)
    assert (team["steps"], team["found"], team["looks"]) == \
        (single.steps, single.found, single.looks)


def test_the_team_launches_side_by_side(scenario) -> None:
    assert team_starts(scenario, 4) == [(4, 0, 3), (5, 0, 3), (3, 0, 3), (6, 0, 3)]
    with pytest.raises(ValueError, match="^drones: 5"):
        team_starts(scenario, 5)


def test_a_planner_that_breaks_the_rule_stops_the_run(scenario, monkeypatch) -> None:
    """Drones 0 and 1 start side by side: a plan that sends them at each other is refused by
    the world, and the benchmark says so."""
    from planner.team_search import TeamSearch

    monkeypatch.setattr(TeamSearch, "plan", lambda self, *a, **k: ([EAST, WEST], {
        "simulations": 0, "refused": 0}))
    with pytest.raises(DeconflictionError, match=r"episode 0, round 1: the planner proposed an "
                                                 r"illegal round: actions\[0\]"):
        run_team_episode(scenario, team_search(2), 0)


def test_a_world_that_lets_two_drones_meet_stops_the_run(scenario, monkeypatch) -> None:
    """The benchmark's own check, independent of the world's: break the world's rule and two
    drones in one cell and level end the run."""
    from planner.team_search import TeamSearch

    monkeypatch.setattr(planner.team, "check_round", lambda n, levels, cells, actions: [
        None] * len(cells))
    monkeypatch.setattr(planner.team, "conflict", lambda *args: None)
    monkeypatch.setattr(TeamSearch, "plan", lambda self, belief, wheres, *a, **k: (
        [LOOK, WEST], {"simulations": 0, "refused": 0}))
    with pytest.raises(DeconflictionError, match="two drones share a cell and level"):
        run_team_episode(scenario, {**team_search(2), "seed": 3}, 0)


def test_bad_policies_are_named() -> None:
    assert parse_team_policy("team-search").coordination == "arrival"
    with pytest.raises(ValueError, match="--policies: 'joint'"):
        parse_team_policy("joint")
    with pytest.raises(ValueError, match="coordination is not one of"):
        parse_team_policy("team-search:joint")


def test_the_command_runs_resumes_and_reports(scenario_file: Path, tmp_path: Path,
                                             capsys) -> None:
    out = tmp_path / "out"
    argv = ["team-bench", "--scenarios", str(scenario_file), "--only", "small-walking",
            "--drones", "1,2", "--episodes", "2", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    report = (out / "team-results.md").read_text()
    assert "team-search[arrival]/k2" in report and "sector-lawnmower/k2" in report
    assert "vs 1 drone" in report and (out / "team-results" / "small-walking.png").exists()
    stored = sorted(p.name for p in (out / "episodes").iterdir())
    sizes = [len((out / "episodes" / name).read_text().splitlines()) for name in stored]
    assert len(stored) == 4 and sizes == [3, 3, 3, 3]  # header + 2 episodes each
    capsys.readouterr()
    assert main(argv) == 0  # nothing missing: nothing runs again
    assert [len((out / "episodes" / name).read_text().splitlines()) for name in stored] == sizes


@pytest.mark.parametrize(("flag", "value", "message"), [
    ("--drones", "0", "--drones: 0 is outside [1, 4]"),
    ("--drones", "1,5", "--drones: 5 is outside [1, 4]"),
    ("--drones", "two", "--drones: 'two' is not an integer"),
    ("--policies", "team-search:joint", "coordination is not one of"),
    ("--episodes", "0", "--episodes: must be at least 1"),
    ("--tour-horizon", "-1", "--tour-horizon: -1 is outside [0, 256]"),
    ("--commit-margin", "1.5", "--commit-margin: 1.5 is outside [0, 1)"),
    ("--sweeps", "9", "--sweeps: 9 is outside [0, 4]"),
    ("--yield-weight", "1.5", "--yield-weight: 1.5 is outside [0, 1]"),
    ("--spare-looks", "65", "--spare-looks: 65 is outside [0, 64]"),
    ("--balance", "-0.5", "--balance: -0.5 is outside [0, 1]"),
    ("--planning-temper", "0", "--planning-temper: 0.0 is outside (0, 1]"),
    ("--drone-tempers", "0.5,1.5", "--drone-tempers: (0.5, 1.5) is not a tuple of at most 4 powers"),
    ("--drone-tempers", "0.5,0.3", "--drone-tempers: 2 powers, one per drone, need --drones 2 alone"),
])
def test_bad_input_is_a_clear_error_and_runs_nothing(scenario_file: Path, tmp_path: Path,
                                                     capsys, flag, value, message) -> None:
    out = tmp_path / "out"
    argv = ["team-bench", "--scenarios", str(scenario_file), "--only", "small-walking",
            "--out", str(out), flag, value]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_the_ratios_to_one_drone_and_to_the_baseline() -> None:
    from research.field_bench import summarise_field
    from research.team_bench import ratio_rows

    def summary(policy: str, steps: int):
        record = {"index": 0, "steps": steps, "found": True, "discounted_return": 0.0,
                  "latencies_ms": [1.0], "simulations": 0}
        return summarise_field("s", policy, [record], 300)

    rows = ratio_rows([summary("team-search[macro]/k1", 200),
                       summary("team-search[arrival]/k2", 120),
                       summary("sector-lawnmower/k2", 240), summary("sector-lawnmower/k1", 280)])
    assert "| s | team-search[arrival] | 2 | 120.0 | 0.60x | 50% below |" in rows
    assert "| s | sector-lawnmower | 2 | 240.0 | 0.86x | n/a |" in rows


def test_a_coordinations_knob_keys_only_its_own_settings(scenario) -> None:
    """`arrival`'s stored episodes keep their key whatever another coordination's knob;
    `arrival-commit`'s margin and `arrival-sweep`'s sweeps are in theirs, and in the label
    when not the default."""
    from research.team_bench import TeamPolicy, team_setting

    def setting(coordination: str, **knobs):
        return team_setting(scenario, TeamPolicy("team-search", coordination), 2, time_ms=100.0,
                            seed=1, **knobs)

    arrival = setting("arrival")
    assert setting("arrival", commit_margin=0.5, sweeps=2).key == arrival.key
    assert "commit_margin" not in arrival.planner and "sweeps" not in arrival.planner
    commit = setting("arrival-commit")
    wider = setting("arrival-commit", commit_margin=0.3)
    assert commit.key != wider.key and wider.planner["commit_margin"] == 0.3
    assert wider.label == "small-walking/team-search[arrival-commit][commit-margin=0.3]/k2"
    assert setting("arrival-sweep", sweeps=2).planner["sweeps"] == 2
    assert setting("arrival-sweep", sweeps=2).key != setting("arrival-sweep").key
    record = run_team_episode(scenario, wider.planner, 0)
    assert record["steps"] >= 1


def test_the_yield_is_keyed_only_when_it_weighs_anything(scenario) -> None:
    """Episodes flown before `yield_weight` (all at 1) keep their key, and a planner dict
    that names no weight flies at 1; the default weight is in the key and the planner, not
    in the label."""
    from planner.team_search import TeamSearchSettings
    from research.team_bench import TeamPolicy, team_setting

    def setting(**knobs):
        return team_setting(scenario, TeamPolicy("team-search", "arrival"), 2, time_ms=None,
                            seed=1, **knobs)

    default, off = setting(), setting(yield_weight=1.0)
    assert default.planner["yield_weight"] == TeamSearchSettings().yield_weight < 1.0
    assert "yield_weight" not in off.planner
    assert "yield_weight" not in off.extra_key["search"]["settings"]
    assert off.label == "small-walking/team-search[arrival][yield=1]/k2"
    assert default.label == "small-walking/team-search[arrival]/k2"
    assert setting(yield_weight=0.25).key not in (default.key, off.key)
    # A coordination that does not read the weight: neither its key nor its label has it.
    macro = team_setting(scenario, TeamPolicy("team-search", "macro"), 2, time_ms=None, seed=1)
    assert "yield_weight" not in macro.planner and macro.label.endswith("[macro]/k2")
    assert macro.key == team_setting(scenario, TeamPolicy("team-search", "macro"), 2,
                                     time_ms=None, seed=1, yield_weight=0.25).key
    named = run_team_episode(scenario, {**off.planner, "yield_weight": 1.0}, 0)
    unnamed = run_team_episode(scenario, off.planner, 0)
    for record in (named, unnamed):
        record.pop("latencies_ms")
    assert named == unnamed


def test_the_later_knobs_are_keyed_only_when_set(scenario) -> None:
    """`spare_looks`, `balance` and `lead` at their defaults (off) leave the key and the planner
    dict as before them; set, they change the key and the label, and a planner dict that
    names none flies with all off; so does the drones' planning temper, at field-search's."""
    from research.team_bench import TeamPolicy, team_setting

    def setting(**knobs):
        return team_setting(scenario, TeamPolicy("team-search", "arrival"), 2, time_ms=None,
                            seed=1, **knobs)

    default = setting()
    assert "spare_looks" not in default.planner and "balance" not in default.planner
    assert "spare_looks" not in default.extra_key["search"]["settings"]
    assert "balance" not in default.extra_key["search"]["settings"]
    spared, balanced = setting(spare_looks=4), setting(balance=1.0)
    assert len({default.key, spared.key, balanced.key}) == 3
    assert spared.label.endswith("[arrival][spare=4]/k2")
    assert balanced.label.endswith("[arrival][balance=1]/k2")
    assert balanced.planner["balance"] == 1.0 and spared.planner["spare_looks"] == 4
    led = setting(lead=True)
    assert "lead" not in default.planner and "lead" not in default.extra_key["search"]["settings"]
    assert led.key not in (default.key, spared.key, balanced.key) and led.planner["lead"] is True
    assert led.label.endswith("[arrival][lead=1]/k2")
    alone = setting(alone_after_sighting=True)
    assert "alone_after_sighting" not in default.planner
    assert "alone_after_sighting" not in default.extra_key["search"]["settings"]
    assert alone.key not in (default.key, led.key) and alone.planner["alone_after_sighting"] is True
    assert alone.label.endswith("[arrival][alone=1]/k2")
    macro = team_setting(scenario, TeamPolicy("team-search", "macro"), 2, time_ms=None, seed=1)
    assert macro.key == team_setting(scenario, TeamPolicy("team-search", "macro"), 2,
                                     time_ms=None, seed=1, balance=1.0, spare_looks=4).key
    tempered = setting(planning_temper=0.35)
    assert tempered.key != default.key and tempered.planner["planning_temper"] == 0.35
    assert tempered.label.endswith("[arrival][temper=0.35]/k2")
    assert "planning_temper" not in default.planner
    # A field-search knob added after the team's episodes were stored: not in their key.
    assert "temper_horizon" not in default.extra_key["search"]["settings"]["field"]
    assert "drone_tempers" not in default.planner
    assert "drone_tempers" not in default.extra_key["search"]["settings"]
    hedged = setting(drone_tempers=(0.7, 0.3))
    assert hedged.key != default.key and hedged.planner["drone_tempers"] == [0.7, 0.3]
    assert hedged.label.endswith("[arrival][tempers=0.7/0.3]/k2")
    assert setting(drone_tempers=()).key == default.key
    keyed = setting(noise="keyed")
    assert "noise" not in default.planner and "noise" not in default.extra_key
    assert keyed.key != default.key and keyed.planner["noise"] == "keyed"
    assert keyed.label.endswith("[arrival][noise=keyed]/k2")
    assert setting(noise="stream").key == default.key
    with pytest.raises(ValueError, match="noise: 'shared' is not one of"):
        setting(noise="shared")
    # The episode flies the world's keyed noise: other draws, other searches.
    streamed = [run_team_episode(scenario, default.planner, i)["steps"] for i in range(4)]
    assert [run_team_episode(scenario, keyed.planner, i)["steps"] for i in range(4)] != streamed
    named = run_team_episode(scenario, {**default.planner, "spare_looks": 0, "balance": 0.0,
                                        "lead": False, "alone_after_sighting": False,
                                        "planning_temper": 0.5,
                                        "drone_tempers": [0.5, 0.5]}, 0)
    unnamed = run_team_episode(scenario, default.planner, 0)
    for record in (named, unnamed):
        record.pop("latencies_ms")
    assert named == unnamed


def test_a_flight_past_the_budget_decides_the_budgets_rounds_as_without_it(scenario) -> None:
    """`fly_past` (benchmarks/team_budget.py): a search found within the budget is the same
    search; one not found flies on, and may be found later; a `fly_past` below the budget
    is refused."""
    from dataclasses import replace

    short = replace(scenario, model=replace(scenario.model, max_steps=12))
    planner = {**team_search(2), "time_ms": None}
    within = past = 0
    for index in range(8):
        capped = run_team_episode(short, planner, index)
        longer = run_team_episode(short, planner, index, fly_past=400)
        if capped["found"]:
            within += 1
            assert longer["steps"] == capped["steps"] and longer["found_by"] == capped["found_by"]
        else:
            assert capped["steps"] == 12
            past += longer["found"] and longer["steps"] > 12
    assert within and past
    for bad in (11, 12.5, True):
        with pytest.raises(ValueError, match="^fly_past: "):
            run_team_episode(short, planner, 0, fly_past=bad)


def _team_budget_module():
    import importlib.util

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "team_budget.py"
    spec = importlib.util.spec_from_file_location("team_budget", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_budget_benchmark_flies_on_resumes_and_refuses_bad_flags(tmp_path, monkeypatch,
                                                                     capsys) -> None:
    """benchmarks/team_budget.py on a small field with a 16-round budget: each team's capped
    means, its ratio to one drone and the ideal split, from the stored searches; a rerun
    flies nothing; a bad flag is an error naming it that writes nothing."""
    budget = _team_budget_module()
    scenarios = tmp_path / "small.toml"
    scenarios.write_text(SMALL.replace("max_steps = 60", "max_steps = 16"))
    out = tmp_path / "out"
    argv = ["team_budget.py", "--scenarios", str(scenarios), "--only", "small-walking",
            "--drones", "1,2", "--episodes", "4", "--fly-past", "64", "--time-ms", "none",
            "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    assert budget.main() == 0
    table = capsys.readouterr().out
    one = {json.loads(line)["index"]: json.loads(line)["steps"]
           for line in (out / "small-walking_k1_past-64_time-none.jsonl").read_text().splitlines()}
    assert sorted(one) == [0, 1, 2, 3]
    capped = {b: sum(b if s is None else min(s, b) for s in one.values()) / 4 for b in (16, 32)}
    row = next(line for line in table.splitlines() if line.startswith("| 2 |"))
    two = {json.loads(line)["index"]: json.loads(line)["steps"]
           for line in (out / "small-walking_k2_past-64_time-none.jsonl").read_text().splitlines()}
    two_capped = sum(16 if s is None else min(s, 16) for s in two.values()) / 4
    assert row.startswith(f"| 2 | {two_capped:.1f} |")
    assert row.endswith(f"| {capped[32] / 2 / capped[16]:.3f} |")  # the ideal split
    assert budget.capped_mean({0: 5, 1: None, 2: 30}, 12, [0, 1, 2]) == (5 + 12 + 12) / 3
    # A rerun reads the stored searches and flies none.
    from research import team_bench
    monkeypatch.setattr(team_bench, "run_team_episode",
                        lambda *a, **k: pytest.fail("a stored search was flown again"))
    assert budget.main() == 0
    for flag, value, message in (("--fly-past", "6", "--fly-past: 6 is below"),
                                 ("--drones", "1,5", "--drones: '1,5'"),
                                 ("--only", "nowhere", "--only: no scenario 'nowhere'"),
                                 ("--time-ms", "soon", "--time-ms: 'soon'"),
                                 ("--time-ms", "0", "--time-ms: '0'")):
        bad = tmp_path / "bad"
        changed = [a if a != str(out) else str(bad) for a in argv]
        changed[changed.index(flag) + 1] = value
        monkeypatch.setattr(sys, "argv", changed)
        assert budget.main() == 2
        assert message in capsys.readouterr().err
        assert not bad.exists()
