"""Team missions against a real uvicorn: create, a token per drone, steps and links per
drone, stopping one drone, a lost link, a landing, the found end."""

from __future__ import annotations

import json
import time

import pytest
from geo_areas import area_block
from service_helpers import FIELD, error_of, frames, mission_body
from team_helpers import TEAM_MODEL, TeamFlight, TeamSim, post_step, team_body
from waits import WORK_TIMEOUT_S
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect


def create_team(api, body):
    response = api.post("/api/v1/missions", json=body)
    assert response.status_code == 201, response.text
    return response.json()


def starts_of(mission):
    return [[c["x"], c["y"], c["z"]] for c in mission["config"]["team"]["starts"]]


def link(service, mission, drone, token=None):
    token = token or mission["tokens"][drone]
    return connect(f"{service.ws_url}/api/v1/missions/{mission['id']}/drones/{drone}/link",
                   additional_headers={"Authorization": f"Bearer {token}"}, open_timeout=10)


def send_observation(ws, seq, observation):
    ws.send(json.dumps({"type": "observation", "seq": seq, "observation": observation}))


def team_of(api, mission_id):
    return api.get(f"/api/v1/missions/{mission_id}").json()["team"]


# ---------------------------------------------------------------------------- create


def test_a_team_is_created_with_a_token_per_drone_stacked_over_the_start(api):
    mission = create_team(api, team_body(3))
    assert len(mission["tokens"]) == 3 and len(set(mission["tokens"])) == 3
    assert mission["token"] == mission["tokens"][0]
    assert mission["algorithm"] == "team-search" and mission["drones"] == 3
    # The field's centre, at level top - i.
    assert starts_of(mission) == [[3, 3, 3], [3, 3, 2], [3, 3, 1]]
    assert "token_sha256" not in mission["config"]["team"]
    assert [d["state"] for d in mission["team"]] == ["flying"] * 3
    assert [d["cell"] for d in mission["team"]] == starts_of(mission)
    assert all(d["next_seq"] == 0 and d["reserved"] is None and d["link"] is False
               for d in mission["team"])
    lawnmower = create_team(api, team_body(2, algorithm="sector-lawnmower"))
    assert lawnmower["algorithm"] == "sector-lawnmower"
    given = create_team(api, team_body(2, starts=[{"x": 0, "y": 0, "z": 3},
                                                   {"x": 6, "y": 6, "z": 3}]))
    assert starts_of(given) == [[0, 0, 3], [6, 6, 3]]


def test_a_team_flies_an_area_from_home_or_from_its_own_starts(api):
    body = {"model": {"variant": "field"}, "planner": {"simulations": 50},
            "area": area_block(), "team": {"drones": 2}}
    stacked = create_team(api, body)
    home = stacked["config"]["start"]
    assert starts_of(stacked) == [[home["x"], home["y"], home["z"]],
                                  [home["x"], home["y"], home["z"] - 1]]
    own = create_team(api, {**body, "team": {"drones": 2, "starts": [
        {"x": 0, "y": 0, "z": 2}, {"x": 1, "y": 0, "z": 2}]}})
    assert starts_of(own) == [[0, 0, 2], [1, 0, 2]] and own["config"]["start"] is None
    both = api.post("/api/v1/missions", json={**body, "start": {"x": 0, "y": 0, "z": 2},
                                               "team": own["config"]["team"]})
    assert both.status_code == 422 and error_of(both)["field"] == "start"


def test_a_single_drone_mission_shows_no_team_keys(api):
    response = api.post("/api/v1/missions", json=mission_body(FIELD, algorithm="heuristic"))
    assert response.status_code == 201
    mission = response.json()
    assert not {"tokens", "drones", "team"} & set(mission)
    assert "team" not in mission["config"]
    step = api.post(f"/api/v1/missions/{mission['id']}/drones/0/steps",
                    json={"seq": 0, "observation": {}},
                    headers={"Authorization": f"Bearer {mission['token']}"})
    assert step.status_code == 200 and not {"drone", "reserved"} & set(step.json())
    again = api.post(f"/api/v1/missions/{mission['id']}/steps",
                     json={"seq": 0, "observation": {"x": 0}})
    assert again.json() == step.json()  # the same step: drone 0 is the mission's drone
    missing = api.post(f"/api/v1/missions/{mission['id']}/drones/1/steps",
                       json={"seq": 1, "observation": {}})
    assert missing.status_code == 404 and error_of(missing)["code"] == "no_drone"


BAD_TEAMS = [
    ({"drones": 0}, {}, "team.drones"),
    ({"drones": 5}, {}, "team.drones"),
    ({"drones": True}, {}, "team.drones"),
    ({"drones": 2, "starts": [{"x": 0, "y": 0, "z": 3}]}, {}, "team.starts"),
    ({"drones": 2, "starts": [{"x": 0, "y": 0, "z": 3}, {"x": 7, "y": 0, "z": 3}]}, {},
     "team.starts[1]"),
    ({"drones": 2, "starts": [{"x": 0, "y": 0, "z": 3}, {"x": 1, "y": 0, "z": 4}]}, {},
     "team.starts[1]"),
    ({"drones": 2, "starts": [{"x": 2, "y": 2, "z": 3}, {"x": 2, "y": 2, "z": 3}]}, {},
     "team.starts[1]"),
    ({"drones": 4}, {}, "team.starts"),  # 3 levels for 4 stacked drones
    ({"drones": 2}, {"start": {"x": 1, "y": 1, "z": 1}}, "team.starts"),
    ({"drones": 2, "starts": [{"x": 0, "y": 0, "z": 3}, {"x": 1, "y": 0, "z": 3}]},
     {"start": {"x": 1, "y": 1, "z": 3}}, "start"),
    ({"drones": 2}, {"planner": {"algorithm": "field-search"}}, "planner.algorithm"),
    ({"drones": 2}, {"planner": {"algorithm": "pomcp"}}, "planner.algorithm"),
    ({"drones": 2}, {"model": {"variant": "paper", "n": 5}}, "team"),
    ({"drones": 2, "colour": "red"}, {}, "team.colour"),
]


@pytest.mark.parametrize(("team", "extra", "field"), BAD_TEAMS)
def test_a_bad_team_is_422_naming_the_field_and_creates_nothing(api, team, extra, field):
    before = len(api.get("/api/v1/missions").json()["missions"])
    body = {"model": dict(TEAM_MODEL), "planner": {"simulations": 50}, "team": team, **extra}
    response = api.post("/api/v1/missions", json=body)
    assert response.status_code == 422, response.text
    assert error_of(response)["field"] == field, response.text
    assert len(api.get("/api/v1/missions").json()["missions"]) == before


def test_a_team_algorithm_without_a_team_is_422(api):
    response = api.post("/api/v1/missions", json=mission_body(FIELD, algorithm="team-search"))
    assert response.status_code == 422 and error_of(response)["field"] == "planner.algorithm"


# ---------------------------------------------------------------------------- steps


def test_two_drones_fly_to_the_target_never_told_into_a_reserved_cell(service, api):
    mission = create_team(api, team_body(2, starts=[{"x": 0, "y": 0, "z": 3},
                                                     {"x": 6, "y": 0, "z": 3}]))
    sim = TeamSim(TEAM_MODEL, starts_of(mission), target=(5, 5), seed=1)
    with service.client(token=None) as drone_client, \
            connect(f"{service.ws_url}/api/v1/missions/{mission['id']}/events?token="
                    f"{service.token}", open_timeout=10) as watch:
        snapshot = json.loads(watch.recv(timeout=WORK_TIMEOUT_S))
        assert snapshot["type"] == "snapshot"
        assert [d["drone"] for d in snapshot["mission"]["team"]] == [0, 1]
        flight = TeamFlight(drone_client, mission, sim)
        flight.fly([0, 1, 1, 0], 400)  # drones at different paces
        stepped = frames(watch, "step")
        assert stepped[-1]["drone"] in (0, 1) and "reserved" in stepped[-1]
    assert all(flight.done)
    last = flight.decisions[-1]
    assert last["state"] == "found" and last["action"] is None
    assert "reported the target found" in last["stats"]["end_reason"]
    detail = api.get(f"/api/v1/missions/{mission['id']}").json()
    assert detail["state"] == "found" and detail["step"] == len(flight.decisions)
    assert detail["next_seq"] == flight.next_seq[0]
    assert [d["next_seq"] for d in detail["team"]] == flight.next_seq
    assert {s["drone"] for s in detail["history"]} == {0, 1}
    # The other drone is told the mission has ended.
    other = 1 - last["drone"]
    ended = post_step(api, mission["id"], other, flight.next_seq[other], {"x": 0, "y": 0, "z": 1})
    assert ended.status_code == 409 and error_of(ended)["code"] == "mission_ended"
    belief = api.get(f"/api/v1/missions/{mission['id']}/drones/1/steps/0/belief")
    assert belief.status_code == 200 and len(belief.json()["grid"]) == 7
    log = api.get(f"/api/v1/missions/{mission['id']}/log").text.splitlines()
    steps = [json.loads(line) for line in log if json.loads(line)["type"] == "step"]
    assert [(s["drone"], s["seq"]) for s in steps] == [(d["drone"], d["seq"])
                                                       for d in flight.decisions]


def test_tokens_authorize_only_their_own_drone(service, api):
    mission = create_team(api, team_body(2))
    other = create_team(api, team_body(2))
    tokens = mission["tokens"]
    with service.client(token=None) as client:
        for drone, token in ((0, tokens[1]), (1, tokens[0]), (1, other["tokens"][1])):
            response = post_step(client, mission["id"], drone, 0, {}, token)
            assert response.status_code == 403, (drone, response.text)
        old_route = client.post(f"/api/v1/missions/{mission['id']}/steps",
                                json={"seq": 0, "observation": {}},
                                headers={"Authorization": f"Bearer {tokens[1]}"})
        assert old_route.status_code == 403
        assert "drone 1's" in error_of(old_route)["message"]
        assert client.get("/api/v1/missions",
                          headers={"Authorization": f"Bearer {tokens[1]}"}).status_code == 403
        with pytest.raises(InvalidStatus) as refused:
            link(service, mission, 1, token=tokens[0])
        assert refused.value.response.status_code == 403
        ok = post_step(client, mission["id"], 1, 0, {}, tokens[1])
        assert ok.status_code == 200 and ok.json()["drone"] == 1
    assert [d["next_seq"] for d in team_of(api, mission["id"])] == [0, 1]


def test_a_drone_the_mission_does_not_have_is_404_and_changes_nothing(service, api):
    mission = create_team(api, team_body(2))
    post_step(api, mission["id"], 0, 0, {})
    before = api.get(f"/api/v1/missions/{mission['id']}").json()
    for response in (
        post_step(api, mission["id"], 2, 0, {}),
        post_step(api, mission["id"], 2, 0, {}, mission["tokens"][0]),
        api.post(f"/api/v1/missions/{mission['id']}/drones/7/abort"),
        api.get(f"/api/v1/missions/{mission['id']}/drones/2/steps/0/belief"),
    ):
        assert response.status_code == 404, response.text
        assert error_of(response)["code"] == "no_drone"
    with pytest.raises(InvalidStatus) as refused:
        link(service, mission, 2, token=mission["tokens"][0])
    assert refused.value.response.status_code == 404
    after = api.get(f"/api/v1/missions/{mission['id']}").json()
    assert after["team"] == before["team"] and after["step"] == before["step"] == 1


def test_seq_is_deduplicated_per_drone(api):
    mission = create_team(api, team_body(2))
    sim = TeamSim(TEAM_MODEL, starts_of(mission), target=(0, 6))
    first = post_step(api, mission["id"], 0, 0, sim.start(0)).json()
    first_1 = post_step(api, mission["id"], 1, 0, sim.start(1)).json()
    assert first["seq"] == first_1["seq"] == 0 and (first["drone"], first_1["drone"]) == (0, 1)
    again = post_step(api, mission["id"], 0, 0, {"x": 1, "y": 1, "z": 1})
    assert again.status_code == 200 and again.json() == first
    gap = post_step(api, mission["id"], 1, 2, sim.step(1, first_1["action"]))
    assert gap.status_code == 409 and error_of(gap)["expected_seq"] == 1
    path_seq = api.post(f"/api/v1/missions/{mission['id']}/drones/1/steps/0",
                        json={"seq": 0, "observation": {}})
    assert path_seq.status_code == 200 and path_seq.json() == first_1
    mismatch = api.post(f"/api/v1/missions/{mission['id']}/drones/1/steps/1",
                        json={"seq": 0, "observation": {}})
    assert mismatch.status_code == 422 and error_of(mismatch)["field"] == "seq"
    # An impossible report (a cell another drone holds) is 422 and changes nothing.
    clash = post_step(api, mission["id"], 1, 1, {**sim.start(0), "detection": None})
    assert clash.status_code == 422
    assert [d["next_seq"] for d in team_of(api, mission["id"])] == [1, 1]


def test_one_drone_stopped_while_the_other_flies_on_its_cell_kept_reserved(service, api):
    mission = create_team(api, team_body(2, starts=[{"x": 0, "y": 0, "z": 3},
                                                     {"x": 6, "y": 6, "z": 3}]))
    sim = TeamSim(TEAM_MODEL, starts_of(mission), target=(3, 0), seed=4)
    flight = TeamFlight(api, mission, sim)
    flight.fly([0, 1], 4)
    stopped = api.post(f"/api/v1/missions/{mission['id']}/drones/1/abort")
    assert stopped.status_code == 200, stopped.text
    assert stopped.json()["team"][1]["state"] == "stopped"
    assert api.post(f"/api/v1/missions/{mission['id']}/drones/1/abort").status_code == 200
    done = flight.step(1)
    assert done["action"] is None and done["state"] == "flying"
    assert done["stats"]["drone_state"] == "stopped"
    held = sim.cells[1]
    for _ in range(3):
        decision = flight.step(0)
        if decision is None or decision["action"] is None:
            break
        assert list(held) in decision["reserved"]
    late = post_step(api, mission["id"], 1, flight.next_seq[1], {**sim.start(1), "detection": None})
    assert late.status_code == 409 and error_of(late)["code"] == "drone_ended"
    detail = api.get(f"/api/v1/missions/{mission['id']}").json()
    assert detail["state"] == "flying" and detail["team"][1]["state"] == "stopped"
    assert detail["team"][1]["cell"] == list(held)
    # Stopping the last drone that flies ends the mission.
    assert api.post(f"/api/v1/missions/{mission['id']}/drones/0/abort").status_code == 200
    assert api.get(f"/api/v1/missions/{mission['id']}").json()["state"] == "exhausted"


def test_a_lost_link_keeps_the_cell_reserved_and_a_landing_frees_it(service, api):
    mission = create_team(api, team_body(2, starts=[{"x": 0, "y": 0, "z": 3},
                                                     {"x": 1, "y": 0, "z": 3}]))
    sim = TeamSim(TEAM_MODEL, starts_of(mission), target=(6, 6), seed=2)
    with link(service, mission, 1) as ws:
        hello = json.loads(ws.recv(timeout=WORK_TIMEOUT_S))
        assert hello["type"] == "hello" and hello["drone"] == 1 and hello["next_seq"] == 0
        assert team_of(api, mission["id"])[1]["link"] is True
        send_observation(ws, 0, sim.start(1))
        action = frames(ws, "action")[-1]
        assert action["drone"] == 1 and action["seq"] == 0
    # Drone 1's link is gone: its cell and reservation stand in drone 0's decisions.
    drone_1 = team_of(api, mission["id"])[1]
    assert drone_1["link"] is False and drone_1["reserved"] is not None
    flight = TeamFlight(api, mission, sim)
    for _ in range(3):
        decision = flight.step(0)
        assert drone_1["cell"] in decision["reserved"]
        assert drone_1["reserved"] in decision["reserved"]
    with link(service, mission, 1) as ws:
        assert json.loads(ws.recv(timeout=WORK_TIMEOUT_S))["next_seq"] == 1
        ws.send(json.dumps({"type": "telemetry", "event": "end", "message": "landing",
                            "end_action": "land"}))
        deadline = time.monotonic() + WORK_TIMEOUT_S
        while team_of(api, mission["id"])[1]["state"] != "landed" \
                and time.monotonic() < deadline:
            time.sleep(0.05)
    landed = api.get(f"/api/v1/missions/{mission['id']}").json()["team"][1]
    assert landed["state"] == "landed" and landed["reserved"] is None
    assert landed["telemetry"]["drone"] == 1 and landed["telemetry"]["event"] == "end"
    decision = flight.step(0)
    assert drone_1["cell"] not in decision["reserved"] and decision["reserved"] == []


def test_a_drone_link_replaces_only_that_drones_older_link(service, api):
    mission = create_team(api, team_body(2))
    with link(service, mission, 0) as first, link(service, mission, 1) as second:
        assert json.loads(first.recv(timeout=WORK_TIMEOUT_S))["drone"] == 0
        assert json.loads(second.recv(timeout=WORK_TIMEOUT_S))["drone"] == 1
        assert [d["link"] for d in team_of(api, mission["id"])] == [True, True]
        with link(service, mission, 1) as newer:
            assert json.loads(newer.recv(timeout=WORK_TIMEOUT_S))["drone"] == 1
            assert [d["link"] for d in team_of(api, mission["id"])] == [True, True]
            send_observation(first, 0, {})
            assert frames(first, "action")[-1]["drone"] == 0
        assert api.get(f"/api/v1/missions/{mission['id']}").json()["link_connected"] is True


def test_a_drone_at_max_steps_is_done_and_the_last_one_ends_the_mission(api):
    model = {**TEAM_MODEL, "max_steps": 3}
    mission = create_team(api, team_body(2, starts=[{"x": 0, "y": 0, "z": 3},
                                                     {"x": 6, "y": 6, "z": 3}], model=model))
    sim = TeamSim(model, starts_of(mission), target=(3, 6), seed=5)
    flight = TeamFlight(api, mission, sim)
    flight.fly([0, 0, 0, 0, 1], 5)  # drone 0 reaches its max_steps first
    assert flight.decisions[3]["drone"] == 0 and flight.decisions[3]["action"] is None
    assert flight.decisions[3]["stats"]["drone_state"] == "exhausted"
    assert flight.decisions[3]["state"] == "flying"
    detail = api.get(f"/api/v1/missions/{mission['id']}").json()
    assert [d["state"] for d in detail["team"]] == ["exhausted", "flying"]
    assert detail["team"][0]["last_decision"]["stats"]["drone_state"] == "exhausted"
    flight.fly([1], 10)
    last = flight.decisions[-1]
    # Too far for either drone to find in 3 steps: drone 1's last step ends the mission.
    assert (last["drone"], last["seq"], last["state"]) == (1, 3, "exhausted")
    assert last["stats"]["end_reason"].startswith("every drone")
    assert api.get(f"/api/v1/missions/{mission['id']}").json()["state"] == "exhausted"


def test_an_operator_command_goes_to_one_drones_link(service, api):
    mission = create_team(api, team_body(2))
    url = f"/api/v1/missions/{mission['id']}/drones/1/commands"
    no_link = api.post(url, json={"command": "hold"})
    assert no_link.status_code == 503 and error_of(no_link)["code"] == "no_link"
    missing = api.post(f"/api/v1/missions/{mission['id']}/drones/2/commands",
                       json={"command": "hold"})
    assert missing.status_code == 404 and error_of(missing)["code"] == "no_drone"
    with link(service, mission, 0) as first, link(service, mission, 1) as second:
        assert json.loads(first.recv(timeout=WORK_TIMEOUT_S))["type"] == "hello"
        assert json.loads(second.recv(timeout=WORK_TIMEOUT_S))["type"] == "hello"
        sent = api.post(url, json={"command": "land", "by": "alice"})
        assert sent.status_code == 202, sent.text
        command = json.loads(second.recv(timeout=WORK_TIMEOUT_S))
        assert (command["type"], command["command"], command["id"]) == ("command", "land",
                                                                         sent.json()["id"])
        send_observation(first, 0, {})
        assert [f["type"] for f in frames(first, "action")] == ["action"]  # no command
    events = api.get(f"/api/v1/missions/{mission['id']}").json()["events"]
    assert [(e["event"], e["data"].get("drone")) for e in events] == [("command", 1)]
