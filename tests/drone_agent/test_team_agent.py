"""One drone of a team mission: its own routes and start, and the reservation rule as a refusal.

The rule is tested by breaking it: a decision that commands a move into a cell another
drone holds or has reserved must leave the drone where it is (the mutation `reservation`
of `mutations.py` removes the check and this file's tests must fail); a decision whose
`reserved` is malformed must not be flown at all.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

import pytest
from agent_fakes import (
    FakeLink,
    assert_steps_exact,
    bounded,
    homing,
    make_agent,
    make_vehicle,
    scripted,
    spy_on,
)

from drone_agent.agent import StepJournal, reserved_cells
from drone_agent.grid import Cell
from drone_agent.link import link_url
from drone_agent.runner import MissionSpec
from drone_agent.team import MAX_DRONES, check_drone

pytestmark = pytest.mark.timeout(45)

ROOT = Path(__file__).resolve().parents[2]
BELOW_START = [2, 2, 2]  # the cell under the start (2, 2, 3): where a stacked team's next drone flies


def team_frame(drone: int, reserved: object) -> dict:
    return {"drone": drone, "reserved": reserved}


@pytest.mark.parametrize(("link_drone", "decision_drone"), [
    (1, 1),  # drone 1 on its own route
    (None, 0),  # drone 0 on the single-drone route, which is its own on a team mission
])
def test_a_move_into_a_reserved_cell_is_refused_and_the_drone_stays(grid, link_drone, decision_drone):
    async def main():
        decide = scripted(["down", "east", "look", "down"])
        extra = lambda seq, observation: team_frame(decision_drone, [BELOW_START])  # noqa: E731
        async with FakeLink(decide, drone=link_drone, extra=extra) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, drone=link_drone)
            setpoints = spy_on(vehicle, "set_setpoint")
            async with vehicle:
                result = await bounded(agent.run())
            return link, vehicle, result, setpoints

    link, vehicle, result, setpoints = asyncio.run(main())
    assert result.outcome == "exhausted", result.reason
    observations = link.reported()
    # down from (2, 2, 3) into the reserved (2, 2, 2): refused, the drone reports where it stays
    assert observations[1] == {"x": 2, "y": 2, "z": 3, "detection": None}
    assert len(result.refusals) == 1 and "another drone" in result.refusals[0]
    refused = link.events("refused")
    assert len(refused) == 1
    assert refused[0]["action"] == "down" and refused[0]["cell"] == {"x": 2, "y": 2, "z": 3}
    # the moves whose cells are free are flown: east, then down from (3, 2, 3)
    assert [commanded for _, commanded, _ in vehicle.moves] == [Cell(3, 2, 3), Cell(3, 2, 2)]
    assert observations[2] == {"x": 3, "y": 2, "z": 3, "detection": None}
    assert grid.setpoint(Cell(*BELOW_START)) not in setpoints  # never even commanded
    assert_steps_exact(link)


MALFORMED = [
    pytest.param(team_frame(1, "2,2,2"), "reserved:", id="not-a-list"),
    pytest.param(team_frame(1, None), "reserved:", id="null"),
    pytest.param(team_frame(1, {"x": 2, "y": 2, "z": 2}), "reserved:", id="an-object"),
    pytest.param(team_frame(1, [[2, 2]]), "reserved[0]", id="two-numbers"),
    pytest.param(team_frame(1, [[3, 2, 3], [2, 2, 2, 1]]), "reserved[1]", id="four-numbers"),
    pytest.param(team_frame(1, [[2, 2, "2"]]), "reserved[0]", id="a-string"),
    pytest.param(team_frame(1, [[2.0, 2, 2]]), "reserved[0]", id="a-float"),
    pytest.param(team_frame(1, [[2, 2, True]]), "reserved[0]", id="a-boolean"),
    pytest.param(team_frame(1, [{"x": 2, "y": 2, "z": 2}]), "reserved[0]", id="a-cell-object"),
    pytest.param(team_frame(1, [[2, 2, 9]]), "outside the field", id="above-the-top-level"),
    pytest.param(team_frame(1, [[-1, 2, 3]]), "outside the field", id="outside-the-field"),
    pytest.param({"drone": 1}, "reserved: missing", id="team-decision-without-reserved"),
    pytest.param(team_frame(0, []), "for drone 0", id="another-drone's-decision"),
]


@pytest.mark.parametrize(("fields", "message"), MALFORMED)
def test_a_malformed_reserved_is_a_fault_of_the_answer_and_nothing_is_flown(grid, fields, message):
    async def main():
        async with FakeLink(scripted(["east", "east"]), drone=1, extra=lambda seq, obs: fields) as link:
            vehicle = make_vehicle(grid)
            agent = make_agent(grid, link.url, vehicle=vehicle, drone=1)
            async with vehicle:
                result = await bounded(agent.run())
            return link, vehicle, result

    link, vehicle, result = asyncio.run(main())
    assert result.outcome == "fault"
    assert "decision 0 is unusable, not flown" in result.reason and message in result.reason, result.reason
    assert vehicle.moves == []  # the decision was not flown, blind or otherwise
    assert result.end_action == "return"  # on_fault
    assert [seq for seq, _ in link.observations] == [0]  # and nothing more was reported


def test_a_single_drone_decision_reserves_nothing(grid):
    assert reserved_cells({"action": "east", "stats": {}}, grid, None) == frozenset()
    assert reserved_cells({"action": "east", "reserved": [[1, 1, 1], [1, 1, 1]]}, grid, None) == {Cell(1, 1, 1)}
    assert reserved_cells({"drone": 2, "reserved": []}, grid, 2) == frozenset()
    with pytest.raises(ValueError, match="for drone 2, this agent flies drone 0"):
        reserved_cells({"drone": 2, "reserved": []}, grid, None)


def test_a_restarted_drone_refuses_its_owed_move_into_a_journaled_reservation(grid, tmp_path):
    journal = StepJournal(tmp_path / "journal.jsonl")
    start = {"x": 2, "y": 2, "z": 3, "detection": None}

    async def main():
        async with FakeLink(homing((4, 2)), drone=1, extra=lambda seq, obs: team_frame(1, [])) as link:
            link.observations.append((0, start))
            link.decisions[0] = {"type": "action", "seq": 0, "action": "east", "state": "flying",
                                 **team_frame(1, [[3, 2, 3]])}
            journal.append({"seq": 0, "observation": start, "action": "east", "reserved": [[3, 2, 3]]})
            vehicle = make_vehicle(grid, start=grid.setpoint(Cell(2, 2, 3)))
            await vehicle.connect(1.0)
            await vehicle.arm()
            await vehicle.hold()
            agent = make_agent(grid, link.url, vehicle=vehicle, journal=journal, target=(4, 2), drone=1)
            async with vehicle:
                result = await bounded(agent.run())
            return link, vehicle, result

    link, vehicle, result = asyncio.run(main())
    assert result.outcome == "found", result.reason
    assert link.reported()[1] == start  # the owed east into the reserved cell was refused
    assert len(result.refusals) == 1
    assert vehicle.moves[0][1] == Cell(3, 2, 3)  # the next decision's east, its cell free by then
    assert_steps_exact(link)


def test_the_drone_s_link_and_the_single_drone_link():
    assert link_url("http://h:1", "m 1", "t") == "ws://h:1/api/v1/missions/m%201/link?token=t"
    assert link_url("https://h/base", "m", None, 3) == "wss://h/base/api/v1/missions/m/drones/3/link"
    with pytest.raises(ValueError, match="drone: 4"):
        link_url("http://h:1", "m", None, 4)


def test_the_agent_s_drone_limit_is_the_planner_s():
    planner_config = pytest.importorskip("planner.config")
    assert planner_config.MAX_DRONES == MAX_DRONES
    assert [check_drone(i) for i in range(MAX_DRONES)] == list(range(MAX_DRONES))
    for bad in (-1, MAX_DRONES, True, 1.0, "1"):
        with pytest.raises(ValueError, match="is not a drone index"):
            check_drone(bad)


FIELD_BODY = {
    "model": {"variant": "field", "n": 5},
    "start": {"x": 1, "y": 3, "z": 5},
    "field": {"cell_m": 10, "camera_hfov_deg": 70, "min_alt_m": 5},
}


def test_each_drone_starts_in_its_own_cell():
    team = {**FIELD_BODY, "team": {"drones": 3}}
    # by default stacked over the mission's start column, drone i at level top - i
    assert [MissionSpec.from_config(team, drone=i).start for i in range(3)] == [
        Cell(1, 3, 5), Cell(1, 3, 4), Cell(1, 3, 3)]
    assert MissionSpec.from_config(team).start == Cell(1, 3, 5)  # the single-drone routes: drone 0
    assert MissionSpec.from_config(team, drone=2).drones == 3
    starts = {**FIELD_BODY, "team": {"drones": 2, "starts": [{"x": 0, "y": 0, "z": 2}, {"x": 4, "y": 4, "z": 2}]}}
    starts.pop("start")
    assert MissionSpec.from_config(starts, drone=1).start == Cell(4, 4, 2)
    assert MissionSpec.from_config(FIELD_BODY).drones == 1


@pytest.mark.parametrize(("body", "drone", "message"), [
    ({**FIELD_BODY, "team": {"drones": 2}}, 2, "drone: 2: the mission has 2 drones"),
    (FIELD_BODY, 1, "the mission has no team block"),
    ({**FIELD_BODY, "team": {"drones": 5}}, 0, "mission.team.drones: 5"),
    ({**FIELD_BODY, "team": {"drones": 2, "starts": [{"x": 0, "y": 0, "z": 2}]}}, 1, "expected 2 cells"),
    ({**FIELD_BODY, "team": {"drones": 2}}, 7, "drone: 7 is not a drone index"),
    ({**FIELD_BODY, "model": {"variant": "field", "n": 5, "levels": 2}, "start": {"x": 1, "y": 3, "z": 2},
      "team": {"drones": 3}}, 2, "drone 2's start"),
])
def test_a_drone_the_mission_does_not_have_is_refused(body, drone, message):
    with pytest.raises(ValueError, match=message):
        MissionSpec.from_config(body, drone=drone)


@pytest.mark.parametrize(("arguments", "message"), [
    (["agent", "--drone", "4", "--service", "http://127.0.0.1:9", "--mission", "m", "--token", "t"],
     "agent: --drone 4: drone: 4 is not a drone index in 0..3"),
    (["agent", "--drone", "-1"], "agent: --drone -1: drone: -1 is not a drone index in 0..3"),
    (["agent-command", "hold", "--mission", "m", "--drone", "9"], "agent-command: --drone 9"),
    (["demo", "--drones", "0"], "demo: --drones 0: expected 1..4 drones"),
    (["demo", "--drones", "5", "--mavlink"], "demo: --drones 5: expected 1..4 drones"),
])
def test_a_drone_index_out_of_range_is_a_clear_cli_error(arguments, message):
    completed = subprocess.run([sys.executable, "-m", "uav_search", *arguments],
                               capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert completed.returncode == 2, completed.stderr
    assert message in completed.stderr


def test_the_team_demo_asks_for_a_team_mission_and_each_drone_its_own_start():
    from simulation.demo import DemoOptions, mission_body

    single = mission_body(DemoOptions(n=5))
    assert "team" not in single and single["planner"]["algorithm"] == "pomcp"
    team = mission_body(DemoOptions(n=5, drones=2, simulations=400, seed=4))
    assert team["team"] == {"drones": 2}
    # the team's planner is the service's default for a team mission; the budget is the demo's
    assert "algorithm" not in team["planner"]
    assert team["planner"] == {"time_ms": None, "simulations": 400, "seed": 4}
    assert [MissionSpec.from_config(team, drone=i).start for i in range(2)] == [Cell(2, 2, 5), Cell(2, 2, 4)]
    for bad in (0, MAX_DRONES + 1, True):
        with pytest.raises(ValueError, match="expected 1..4 drones"):
            DemoOptions(drones=bad)
