"""Whole missions over REST against a real uvicorn: paper and field, every algorithm, abort."""

from __future__ import annotations

import json
import math

import pytest
from service_helpers import (
    FIELD,
    PAPER,
    create,
    create_ready,
    error_of,
    fly_rest,
    mission_body,
    world_for,
)


def test_paper_mission_with_pomcp_flies_until_found(api):
    mission = create_ready(api, mission_body(PAPER, start={"z": 4}))
    assert mission["state"] == "ready" and mission["next_seq"] == 0
    assert mission["token"] and mission["config"]["planner"]["time_ms"] is None
    world = world_for(mission, seed=11)
    decisions = fly_rest(api, mission["id"], world)

    assert world.done, "the service ended the mission before the simulated world did"
    assert decisions[-1] == {**decisions[-1], "action": None, "state": "found"}
    for decision in decisions[:-1]:
        assert decision["state"] == "flying"
        assert decision["action_index"] in range(7)
        assert decision["stats"]["simulations"] >= 1
        assert {"elapsed_ms", "value"} <= set(decision["stats"])

    detail = api.get(f"/api/v1/missions/{mission['id']}").json()
    assert detail["state"] == "found" and detail["ended_at"] is not None
    assert len(detail["history"]) == len(decisions)
    assert [s["action"] for s in detail["history"]] == [d["action"] for d in decisions]
    grid = detail["belief"]["grid"]
    assert len(grid) == 7 and all(len(row) == 7 for row in grid)
    assert math.isclose(sum(map(sum, grid)), 1.0, abs_tol=1e-9)


def test_field_mission_flies_until_found_and_belief_has_the_field_shape(api):
    start = {"x": 1, "y": 4, "z": 3}
    mission = create(api, mission_body(FIELD, start=start))
    belief = api.get(f"/api/v1/missions/{mission['id']}/belief").json()
    assert belief["n"] == 6 and len(belief["grid"]) == 6
    assert math.isclose(sum(map(sum, belief["grid"])), 1.0, abs_tol=1e-9)
    world = world_for(mission, seed=5, target=(4, 1))
    decisions = fly_rest(api, mission["id"], world)
    assert world.done and decisions[-1]["state"] == "found"
    final = api.get(f"/api/v1/missions/{mission['id']}/belief").json()
    assert final["seq"] == decisions[-1]["seq"]


@pytest.mark.parametrize("algorithm", ["heuristic", "random"])
@pytest.mark.parametrize("variant", ["paper", "field"])
def test_baseline_missions_run_until_found_or_exhausted(api, algorithm, variant):
    model, start = (PAPER, {"z": 3}) if variant == "paper" else (FIELD, {"x": 1, "y": 1, "z": 3})
    body = mission_body({**model, "max_steps": 40}, start=start, algorithm=algorithm)
    mission = create(api, body)
    world = world_for(mission, seed=3)
    decisions = fly_rest(api, mission["id"], world, max_steps=60)
    assert decisions[-1]["state"] in ("found", "exhausted")
    if decisions[-1]["state"] == "exhausted":
        assert len(decisions) == 41 and not world.done
    assert all(d["action"] is not None for d in decisions[:-1])


def test_time_budget_is_the_default_and_simulations_alone_is_deterministic(api):
    timed = create(api, {"model": PAPER, "planner": {"algorithm": "pomcp", "time_ms": 20}})
    assert timed["config"]["planner"]["time_ms"] == 20 and timed["config"]["planner"]["simulations"] is None
    default = create(api, {"model": PAPER})
    assert default["config"]["planner"]["time_ms"] == 100
    first = create(api, mission_body(PAPER, start={"z": 4}, seed=99))
    second = create(api, mission_body(PAPER, start={"z": 4}, seed=99))
    answers = []
    for mission in (first, second):
        response = api.post(f"/api/v1/missions/{mission['id']}/steps",
                            json={"seq": 0, "observation": {"z": 4}})
        answers.append(response.json())
    assert answers[0]["action"] == answers[1]["action"]
    assert answers[0]["stats"]["visit_counts"] == answers[1]["stats"]["visit_counts"]


def test_retried_seq_gets_the_same_answer_and_changes_nothing(api):
    mission = create(api, mission_body(PAPER, start={"z": 4}))
    url = f"/api/v1/missions/{mission['id']}/steps"
    first = api.post(url, json={"seq": 0, "observation": {"z": 4}})
    world = world_for(mission, seed=2)
    observation, _, _ = world.step(first.json()["action"])
    second = api.post(url, json={"seq": 1, "observation": observation})
    before = api.get(f"/api/v1/missions/{mission['id']}").json()

    again = api.post(url, json={"seq": 0, "observation": {"z": 4}})
    assert again.status_code == 200 and again.json() == first.json()
    # A retry is answered from the log even if its observation was garbled in transit.
    garbled = api.post(url, json={"seq": 1, "observation": {"z": 1, "detection": True}})
    assert garbled.status_code == 200 and garbled.json() == second.json()
    after = api.get(f"/api/v1/missions/{mission['id']}").json()
    assert after["history"] == before["history"] and after["next_seq"] == 2


def test_seq_gap_is_409_with_the_expected_seq(api):
    mission = create(api, mission_body(PAPER, start={"z": 4}))
    url = f"/api/v1/missions/{mission['id']}/steps"
    response = api.post(url, json={"seq": 3, "observation": {"z": 4}})
    assert response.status_code == 409
    error = error_of(response)
    assert error["code"] == "seq_gap" and error["expected_seq"] == 0 and error["field"] == "seq"
    assert api.get(f"/api/v1/missions/{mission['id']}").json()["next_seq"] == 0


def test_abort_ends_the_mission_and_later_steps_are_refused(api):
    mission = create(api, mission_body(PAPER, start={"z": 4}))
    url = f"/api/v1/missions/{mission['id']}"
    first = api.post(f"{url}/steps", json={"seq": 0, "observation": {"z": 4}}).json()
    aborted = api.post(f"{url}/abort")
    assert aborted.status_code == 200 and aborted.json()["state"] == "aborted"
    assert api.post(f"{url}/abort").status_code == 200  # idempotent

    refused = api.post(f"{url}/steps", json={"seq": 1, "observation": {"z": 3}})
    assert refused.status_code == 409
    assert error_of(refused)["code"] == "mission_ended" and error_of(refused)["state"] == "aborted"
    # The decision the drone already has is still answered by seq.
    assert api.post(f"{url}/steps", json={"seq": 0, "observation": {"z": 4}}).json() == first
    detail = api.get(url).json()
    assert detail["state"] == "aborted" and len(detail["history"]) == 1
    assert detail["end_reason"] and detail["belief"] is not None


def test_abort_of_a_found_mission_is_409(api):
    mission = create(api, mission_body(PAPER, start={"z": 4}))
    url = f"/api/v1/missions/{mission['id']}"
    api.post(f"{url}/steps", json={"seq": 0, "observation": {"z": 4}})
    # The drone cannot reach the target (level 1) from level 4 in one step.
    impossible = api.post(f"{url}/steps", json={"seq": 1, "observation": {"found": True}})
    assert impossible.status_code == 422, impossible.text
    assert error_of(impossible)["field"].startswith("observation")
    decisions = fly_rest(api, mission["id"], world_for(mission, seed=8))  # seq 0 is a retry
    assert decisions[-1]["state"] == "found"
    response = api.post(f"{url}/abort")
    assert response.status_code == 409 and error_of(response)["state"] == "found"


def test_list_filters_by_state_and_log_is_json_lines(api):
    mission = create(api, mission_body(PAPER, start={"z": 4}))
    url = f"/api/v1/missions/{mission['id']}"
    decisions = fly_rest(api, mission["id"], world_for(mission, seed=21))
    listed = api.get("/api/v1/missions", params={"state": "found"}).json()["missions"]
    assert mission["id"] in [m["id"] for m in listed]
    assert all(m["state"] == "found" for m in listed)
    assert "token" not in json.dumps(listed)

    log = api.get(f"{url}/log")
    assert log.status_code == 200 and log.headers["content-type"].startswith("application/x-ndjson")
    lines = [json.loads(line) for line in log.text.splitlines()]
    assert lines[0]["type"] == "mission" and lines[0]["config"]["model"]["n"] == 7
    steps = [line for line in lines if line["type"] == "step"]
    assert [s["seq"] for s in steps] == list(range(len(decisions)))
    assert [s["action_name"] for s in steps] == [d["action"] for d in decisions]
    assert lines[-1] == {**lines[-1], "type": "end", "state": "found"}


def test_history_limit_returns_the_last_steps(api):
    mission = create(api, mission_body(PAPER, start={"z": 4}))
    decisions = fly_rest(api, mission["id"], world_for(mission, seed=4))
    detail = api.get(f"/api/v1/missions/{mission['id']}", params={"history_limit": 2}).json()
    assert [s["seq"] for s in detail["history"]] == [d["seq"] for d in decisions[-2:]]
    assert api.get(f"/api/v1/missions/{mission['id']}",
                   params={"history_limit": 0}).json()["history"] == []


def test_health_ready_metrics_and_openapi(service, api):
    assert api.get("/healthz").json()["status"] == "ok"
    assert api.get("/readyz").json() == {"status": "ok"}
    mission = create(api, mission_body(PAPER, start={"z": 4}))
    api.post(f"/api/v1/missions/{mission['id']}/steps", json={"seq": 0, "observation": {"z": 4}})
    metrics = api.get("/metrics")
    assert metrics.headers["content-type"].startswith("text/plain")
    text = metrics.text
    for name in ("uav_search_decisions_total", "uav_search_decision_seconds_bucket",
                 "uav_search_simulations_per_decision_bucket", "uav_search_links_open",
                 'uav_search_missions{state="ready"}'):
        assert name in text, name
    openapi = api.get("/openapi.json").json()
    assert {"/api/v1/missions", "/api/v1/missions/{mission_id}/steps",
            "/api/v1/missions/{mission_id}/belief", "/api/v1/missions/{mission_id}/log"} <= set(openapi["paths"])
    operation = openapi["paths"]["/api/v1/missions"]["post"]
    assert operation["operationId"] == "create_mission" and "422" in operation["responses"]
    docs = api.get("/docs")
    assert docs.status_code == 200 and "cdn." not in docs.text  # no internet in the field
    assert api.get("/docs-assets/swagger-ui-bundle.js").status_code == 200
    redoc = api.get("/redoc")
    assert redoc.status_code == 200 and "cdn." not in redoc.text and "googleapis" not in redoc.text


def test_the_page_is_served_at_the_root(service, api):
    response = api.get("/")
    # Another part writes the page; until it exists the folder is served empty.
    assert response.status_code in (200, 404)
    if response.status_code == 200:
        assert "html" in response.headers["content-type"]
    else:
        assert error_of(response)["code"] == "not_found"


def test_integral_numbers_are_integers_as_json_schema_says(api):
    mission = create(api, {"model": {"variant": "paper", "n": 7.0},
                           "planner": {"algorithm": "heuristic", "seed": 2.0}})
    assert mission["config"]["model"]["n"] == 7 and mission["config"]["planner"]["seed"] == 2
    response = api.post(f"/api/v1/missions/{mission['id']}/steps",
                        json={"seq": 0.0, "observation": {"z": 4.0}})
    assert response.status_code == 200 and response.json()["seq"] == 0


def test_field_prior_and_field_block_are_kept(api):
    prior = [0.0] * 36
    prior[2 * 6 + 4] = 3.0  # x = 4, y = 2
    prior[5 * 6 + 0] = 1.0  # x = 0, y = 5
    block = {"origin_ned_m": [12.5, -4.0], "heading_deg": 90.0, "cell_m": 8.0,
             "altitudes_m": [6.0, 12.0, 18.0]}
    mission = create(api, {**mission_body({**FIELD, "prior": prior}, start={"x": 2, "y": 2, "z": 3}),
                           "field": block})
    assert mission["config"]["field"] == {**block, "camera_hfov_deg": 70.0, "min_alt_m": 5.0}
    grid = api.get(f"/api/v1/missions/{mission['id']}/belief").json()["grid"]
    assert math.isclose(grid[2][4], 0.75) and math.isclose(grid[5][0], 0.25)
    assert math.isclose(sum(map(sum, grid)), 1.0)


def test_particle_belief_missions_fly(api):
    body = mission_body({**PAPER, "max_steps": 15}, start={"z": 3}, belief="particle",
                        particles=500)
    mission = create(api, body)
    decisions = fly_rest(api, mission["id"], world_for(mission, seed=6), max_steps=20)
    assert decisions[-1]["state"] in ("found", "exhausted")


def test_the_start_observation_supplies_a_start_the_mission_left_open(api):
    mission = create(api, mission_body(PAPER))  # no start: the drone reports its level
    url = f"/api/v1/missions/{mission['id']}/steps"
    first = api.post(url, json={"seq": 0, "observation": {"z": 2}})
    assert first.status_code == 200
    # From level 2 the drone cannot be at level 4 one step later: the start was taken.
    response = api.post(url, json={"seq": 1, "observation": {"z": 4}})
    assert response.status_code == 422 and error_of(response)["field"].startswith("observation")


def test_a_logged_steps_belief_is_the_one_its_watchers_got(service, api):
    from websockets.sync.client import connect

    mission = create(api, mission_body({**FIELD, "p_target_move": 0.1}, start={"x": 2, "y": 2, "z": 3},
                                       simulations=100, seed=4))
    url = f"/api/v1/missions/{mission['id']}"
    assert error_of(api.get(f"{url}/steps/0/belief"))["code"] == "no_step"  # no step yet
    world = world_for(mission, seed=3, target=(5, 0))
    with connect(f"{service.ws_url}{url}/events?token={service.token}", open_timeout=10) as watch:
        assert json.loads(watch.recv(timeout=30))["type"] == "snapshot"
        decisions = fly_rest(api, mission["id"], world)
        live = {}
        while len(live) < len(decisions):
            frame = json.loads(watch.recv(timeout=30))
            if frame["type"] == "step":
                live[frame["seq"]] = frame["belief"]
    assert any(d["action"] == "look" for d in decisions)  # beliefs that a look has changed
    for seq, grid in live.items():
        response = api.get(f"{url}/steps/{seq}/belief")
        assert response.status_code == 200, response.text
        assert response.json() == {"n": 6, "variant": "field", "seq": seq, "grid": grid}
    assert len({json.dumps(g) for g in live.values()}) > 1  # not one belief served for all
    last = len(decisions) - 1
    assert api.get(f"{url}/belief").json()["grid"] == live[last]
    for seq, status, code in ((last + 1, 404, "no_step"), (10**9, 404, "no_step"),
                              (-1, 422, "invalid_input"), ("one", 422, "invalid_input"),
                              (1.5, 422, "invalid_input")):
        response = api.get(f"{url}/steps/{seq}/belief")
        assert response.status_code == status, (seq, response.text)
        assert error_of(response)["code"] == code and error_of(response)["field"] == "seq"
    assert error_of(api.get("/api/v1/missions/no-such-mission/steps/0/belief"))["code"] == "not_found"
    with service.client(token=mission["token"]) as drone:
        assert drone.get(f"{url}/steps/0/belief").status_code == 403  # an operator read


def test_field_steps_report_the_probability_of_success_and_of_the_searched_area(api):
    """Each field step's stats carry both figures of `planner.search_effort`, as a filter fed
    the same reports computes them; the paper variant has neither."""
    from planner.config import ModelConfig
    from planner.search_effort import SearchEffort

    model = {**FIELD, "n": 7, "levels": 3, "p_target_move": 0.1,
             "prior": [1.0 + (i % 7) for i in range(49)]}
    mission = create(api, mission_body(model, start={"x": 1, "y": 1, "z": 3},
                                       algorithm="heuristic"))
    world = world_for(mission, seed=3, target=(6, 6))
    decisions = fly_rest(api, mission["id"], world)
    reference = SearchEffort(ModelConfig.from_dict(mission["config"]["model"]))
    history = api.get(f"/api/v1/missions/{mission['id']}/log").text.splitlines()
    steps = [json.loads(line) for line in history if json.loads(line).get("type") == "step"]
    assert len(steps) == len(decisions) > 5
    previous_action, previous = None, 0.0
    for step, decision in zip(steps, decisions, strict=True):
        cell = step["observation"]
        if step["seq"] == 0:
            cell = {**cell, "x": 1, "y": 1, "z": 3}
        if "x" in cell:
            reference.record(cell["x"], cell["y"], cell["z"], previous_action == "look")
        stats = decision["stats"]
        assert stats["p_success"] == pytest.approx(reference.p_success, abs=1e-12)
        assert stats["p_in_searched_area"] == pytest.approx(reference.p_in_searched_area, abs=1e-12)
        assert stats["p_success"] >= previous - 1e-12
        previous, previous_action = stats["p_success"], decision["action"]
    assert 0.0 < decisions[-2]["stats"]["p_success"] <= 1.0

    paper = create(api, mission_body(PAPER, start={"z": 4}, algorithm="heuristic"))
    first = api.post(f"/api/v1/missions/{paper['id']}/steps",
                     json={"seq": 0, "observation": {"z": 4}}).json()
    assert "p_success" not in first["stats"]


def test_a_flight_budget_sets_max_steps_and_a_flyable_one_is_kept(api):
    budget = {"battery_minutes": 25, "step_seconds": 5}
    set_by_budget = create(api, {**mission_body(FIELD, algorithm="heuristic"), "budget": budget})
    assert set_by_budget["config"]["model"]["max_steps"] == 300
    assert set_by_budget["config"]["budget"] == budget
    within = create(api, {**mission_body({**FIELD, "max_steps": 120}, algorithm="heuristic"),
                          "budget": budget})
    assert within["config"]["model"]["max_steps"] == 120
    refused = api.post("/api/v1/missions", json={
        **mission_body({**FIELD, "max_steps": 301}, algorithm="heuristic"), "budget": budget})
    assert refused.status_code == 422
    assert "cannot be flown: a 25-minute battery at 5 s a step flies 300 steps" in \
        error_of(refused)["message"]


def test_a_mission_naming_no_algorithm_flies_its_variants_default(api):
    from planner.config import DEFAULT_ALGORITHMS

    field = create(api, {"model": FIELD})
    paper = create(api, {"model": PAPER})
    assert field["config"]["planner"]["algorithm"] == DEFAULT_ALGORITHMS["field"] == "field-search"
    assert paper["config"]["planner"]["algorithm"] == DEFAULT_ALGORITHMS["paper"] == "pomcp"
    named = create(api, {"model": FIELD, "planner": {"algorithm": "pomcp", "simulations": 20}})
    assert named["config"]["planner"]["algorithm"] == "pomcp"
