"""Bad input on purpose: every kind gets a clear 4xx in the one error shape, and changes nothing."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest
from service_helpers import FIELD, OPERATOR_TOKEN, PAPER, create, error_of, mission_body, world_for

MISSIONS = "/api/v1/missions"


def _paper(**model: Any) -> dict[str, Any]:
    return {"model": {**PAPER, **model}, "planner": {"algorithm": "heuristic"}}


def _planner(**planner: Any) -> dict[str, Any]:
    return {"model": dict(PAPER), "planner": {"algorithm": "pomcp", "simulations": 100, **planner}}


def _field_model(**model: Any) -> dict[str, Any]:
    return {"model": {**FIELD, **model}, "planner": {"algorithm": "heuristic"}}


def _field_block(**block: Any) -> dict[str, Any]:
    return {"model": dict(FIELD), "planner": {"algorithm": "heuristic"}, "field": block}


BAD_CREATES = [
    pytest.param({}, "model", id="no-model"),
    pytest.param({"model": "paper"}, "model", id="model-not-object"),
    pytest.param({"model": PAPER, "colour": "red"}, "colour", id="unknown-top-level-key"),
    pytest.param(_paper(colour=1), "model.colour", id="unknown-model-key"),
    pytest.param(_paper(variant="moon"), "model.variant", id="variant"),
    pytest.param(_paper(n="7"), "model.n", id="n-string"),
    pytest.param(_paper(n=7.5), "model.n", id="n-float"),
    pytest.param(_paper(n=True), "model.n", id="n-bool"),
    pytest.param(_paper(n=8), "model.n", id="n-even-paper"),
    pytest.param(_paper(n=1), "model.n", id="n-too-small"),
    pytest.param(_paper(n=10_001), "model.n", id="n-too-large"),
    pytest.param(_paper(p_move=0.0), "model.p_move", id="p_move-zero"),
    pytest.param(_paper(p_move=1.5), "model.p_move", id="p_move-above-one"),
    pytest.param(_paper(p_move="high"), "model.p_move", id="p_move-string"),
    pytest.param(_paper(obs_accuracy=0.3), "model.obs_accuracy", id="obs_accuracy"),
    pytest.param(_paper(r_found=0), "model.r_found", id="r_found"),
    pytest.param(_paper(r_out=2), "model.r_out", id="r_out"),
    pytest.param(_paper(discount=0), "model.discount", id="discount-zero"),
    pytest.param(_paper(discount=1.01), "model.discount", id="discount-above-one"),
    pytest.param(_paper(max_steps=0), "model.max_steps", id="max_steps"),
    pytest.param({**_field_model(max_steps=301), "budget": {"battery_minutes": 25, "step_seconds": 5}},
                 "model.max_steps", id="max_steps-past-the-battery"),
    pytest.param({**_field_model(), "budget": {"battery_minutes": 0.01, "step_seconds": 5}},
                 "budget.battery_minutes", id="budget-not-one-step"),
    pytest.param({**_field_model(), "budget": {"battery_minutes": -1, "step_seconds": 5}},
                 "budget.battery_minutes", id="budget-negative"),
    pytest.param({**_field_model(), "budget": {"battery_minutes": 25}},
                 "budget.step_seconds", id="budget-no-step-time"),
    pytest.param(_paper(levels=3), "model.levels", id="levels-in-paper"),
    pytest.param(_paper(prior=[1.0] * 49), "model.prior", id="prior-in-paper"),
    pytest.param(_field_model(prior=[1.0] * 5), "model.prior", id="prior-length"),
    pytest.param(_field_model(prior=[1.0, -1.0] + [1.0] * 34), "model.prior[1]", id="prior-negative"),
    pytest.param(_field_model(prior=[0.0] * 36), "model.prior", id="prior-all-zero"),
    pytest.param(_field_model(levels=9), "model.levels", id="levels-above-n"),
    pytest.param(_field_model(p_target_move=2.0), "model.p_target_move", id="p_target_move"),
    pytest.param(_planner(algorithm="sarsop"), "planner.algorithm", id="algorithm"),
    pytest.param(_planner(time_ms=0), "planner.time_ms", id="time_ms-zero"),
    pytest.param(_planner(time_ms=-5), "planner.time_ms", id="time_ms-negative"),
    pytest.param(_planner(time_ms="fast"), "planner.time_ms", id="time_ms-string"),
    pytest.param(_planner(simulations=0), "planner.simulations", id="simulations-zero"),
    pytest.param(_planner(simulations=10**9), "planner.simulations", id="simulations-over-cap"),
    pytest.param(_planner(time_ms=10**8), "planner.time_ms", id="time_ms-over-cap"),
    pytest.param(_planner(simulations=None, time_ms=None), "planner.time_ms", id="no-budget"),
    pytest.param(_planner(seed=-1), "planner.seed", id="seed-negative"),
    pytest.param(_planner(seed=1.5), "planner.seed", id="seed-float"),
    pytest.param(_planner(max_nodes=3), "planner.max_nodes", id="max_nodes"),
    pytest.param(_planner(max_nodes=2_000_000), "planner.max_nodes", id="max_nodes-over-cap"),
    pytest.param(_planner(max_depth=0), "planner.max_depth", id="max_depth"),
    pytest.param(_planner(exploration=-1), "planner.exploration", id="exploration"),
    pytest.param(_planner(leaf="oracle"), "planner.leaf", id="leaf"),
    pytest.param(_planner(belief="quantum"), "planner.belief", id="belief"),
    pytest.param(_planner(guard=-1), "planner.guard", id="guard-negative"),
    pytest.param(_planner(leaf="belief", guard=2), "planner.guard", id="guard-without-vectors"),
    pytest.param({"model": dict(FIELD), "planner": {"algorithm": "pomcp", "simulations": 100,
                                                    "guard": 2}},
                 "planner.guard", id="guard-on-the-field-variant"),
    pytest.param(_planner(particles=1), "planner.particles", id="particles"),
    pytest.param(_planner(reuse_tree="yes"), "planner.reuse_tree", id="reuse_tree"),
    pytest.param(_planner(colour=1), "planner.colour", id="unknown-planner-key"),
    pytest.param({**_paper(), "start": {"x": 1, "z": 3}}, "start.x", id="start-x-in-paper"),
    pytest.param({**_paper(), "start": {"z": 9}}, "start.z", id="start-z-too-high"),
    pytest.param({**_paper(), "start": {"z": "4"}}, "start.z", id="start-z-string"),
    pytest.param({**_field_model(), "start": {"x": 6, "y": 0, "z": 1}}, "start.x", id="start-off-field"),
    pytest.param(_field_block(cell_m=0), "field.cell_m", id="field-cell_m"),
    pytest.param(_field_block(camera_hfov_deg=180), "field.camera_hfov_deg", id="field-hfov"),
    pytest.param(_field_block(min_alt_m=-1), "field.min_alt_m", id="field-min-alt"),
    pytest.param(_field_block(origin_ned_m=[0, 0, 0]), "field.origin_ned_m", id="field-origin"),
    pytest.param(_field_block(altitudes_m=[5, 10]), "field.altitudes_m", id="field-altitudes-count"),
    pytest.param(_field_block(altitudes_m=[5, 20, 10]), "field.altitudes_m", id="field-altitudes-order"),
    pytest.param(_field_block(heading_deg=1e9), "field.heading_deg", id="field-heading"),
]


def _mission_ids(api: httpx.Client) -> list[str]:
    return [m["id"] for m in api.get(MISSIONS).json()["missions"]]


@pytest.mark.parametrize(("body", "field"), BAD_CREATES)
def test_bad_create_is_422_naming_the_field_and_creates_nothing(api, body, field):
    before = _mission_ids(api)
    response = api.post(MISSIONS, json=body)
    assert response.status_code == 422, response.text
    error = error_of(response)
    assert error["code"] == "invalid_input"
    assert error["field"] == field, error
    assert field.split("[")[0] in error["message"], error
    assert _mission_ids(api) == before


@pytest.mark.parametrize(("raw", "content_type"), [
    pytest.param(b'{"model": ', "application/json", id="truncated-json"),
    pytest.param(b"model=paper", "application/json", id="not-json"),
    pytest.param(b'{"model": {"variant": "paper", "p_move": NaN}}', "application/json", id="nan"),
    pytest.param(b"[1, 2]", "application/json", id="array"),
    pytest.param(b"", "application/json", id="empty"),
    pytest.param(b'{"model": "\xff\xfe"}', "application/json", id="not-utf8"),
    pytest.param(b'{"model": {"variant": "paper"}}', "text/plain", id="text-plain"),
])
def test_malformed_create_bodies_are_422(api, raw, content_type):
    before = _mission_ids(api)
    response = api.post(MISSIONS, content=raw, headers={"Content-Type": content_type})
    assert response.status_code == 422, response.text
    assert error_of(response)["code"] == "invalid_input"
    assert _mission_ids(api) == before


def test_huge_bodies_are_413_declared_or_streamed(api):
    before = _mission_ids(api)
    huge = json.dumps({"model": {"variant": "field", "n": 7, "prior": [1.0] * 400_000}})
    response = api.post(MISSIONS, content=huge, headers={"Content-Type": "application/json"})
    assert response.status_code == 413
    assert error_of(response)["code"] == "body_too_large"

    def chunks():  # no Content-Length: the cap must hold on the bytes as they come
        for _ in range(40):
            yield b" " * 65536
        yield b"{}"

    streamed = api.post(MISSIONS, content=chunks(), headers={"Content-Type": "application/json"})
    assert streamed.status_code == 413
    assert _mission_ids(api) == before


@pytest.fixture
def flying(api):
    """A paper mission after decision 0, with what a bad step must leave untouched."""
    mission = create(api, mission_body(PAPER, start={"z": 4}))
    first = api.post(f"{MISSIONS}/{mission['id']}/steps", json={"seq": 0, "observation": {"z": 4}})
    assert first.status_code == 200
    return mission, first.json()


def _bad_steps(decision: dict[str, Any]) -> list[tuple[Any, str | None]]:
    action = decision["action"]
    z_after = {"up": 5, "down": 3}.get(action, 4)
    wrong_detection = {"z": 4} if action == "look" else {"z": z_after, "detection": True}
    return [
        ({"seq": "1", "observation": {"z": 4}}, "seq"),
        ({"seq": 1.5, "observation": {"z": 4}}, "seq"),
        ({"seq": -1, "observation": {"z": 4}}, "seq"),
        ({"observation": {"z": 4}}, "seq"),
        ({"seq": 1, "observation": {"z": "4"}}, "observation.z"),
        ({"seq": 1, "observation": {"z": 4, "detection": 1}}, "observation.detection"),
        ({"seq": 1, "observation": {"z": 4, "colour": "red"}}, "observation.colour"),
        ({"seq": 1, "observation": {"x": 1, "y": 1, "z": 4}}, "observation.x"),
        ({"seq": 1, "observation": {"detection": None}}, "observation.z"),
        ({"seq": 1, "observation": {"z": 0}}, "observation.z"),
        ({"seq": 1, "observation": {"z": 99}}, "observation.z"),
        ({"seq": 1, "observation": "z=4"}, "observation"),
        ({"seq": 1, "observation": {"z": 4}, "extra": 1}, "extra"),
        # Cannot happen under the model: two levels in one step, a detection that does
        # not fit the action, the target reached from level 4.
        ({"seq": 1, "observation": {"z": 1 if z_after >= 3 else 4}}, None),
        ({"seq": 1, "observation": wrong_detection}, None),
        ({"seq": 1, "observation": {"found": True}}, None),
    ]


def test_bad_steps_are_422_naming_the_field_and_change_nothing(api, flying):
    mission, decision = flying
    url = f"{MISSIONS}/{mission['id']}"
    before = api.get(url).json()
    for body, field in _bad_steps(decision):
        response = api.post(f"{url}/steps", json=body)
        assert response.status_code == 422, (body, response.text)
        error = error_of(response)
        if field is not None:
            assert error["field"] == field, (body, error)
        else:
            assert (error["field"] or "").startswith("observation"), (body, error)
        assert api.get(url).json() == before, body
    for raw in (b'{"seq": 1, "observation": ', b"null", b"[]"):
        response = api.post(f"{url}/steps", content=raw, headers={"Content-Type": "application/json"})
        assert response.status_code == 422 and error_of(response)["code"] == "invalid_input"
    assert api.get(url).json() == before
    # And the mission goes on as if nothing had happened.
    world = world_for(mission, seed=1)
    world.drone[2] = 4
    observation, _, _ = world.step(decision["action"])
    good = api.post(f"{url}/steps", json={"seq": 1, "observation": observation})
    assert good.status_code == 200 and good.json()["seq"] == 1


def test_field_step_needs_the_whole_cell(api):
    mission = create(api, mission_body(FIELD, start={"x": 2, "y": 2, "z": 3}))
    url = f"{MISSIONS}/{mission['id']}/steps"
    decision = api.post(url, json={"seq": 0, "observation": {"x": 2, "y": 2, "z": 3}}).json()
    mismatch = api.post(url, json={"seq": 0, "observation": {"x": 1, "y": 2, "z": 3}})
    assert mismatch.status_code == 200 and mismatch.json() == decision  # a retry by seq
    for observation, field in (({"z": 3}, "observation.x"), ({"x": 2, "z": 3}, "observation.y"),
                               ({"x": 9, "y": 2, "z": 3}, "observation.x"),
                               ({"x": 5, "y": 5, "z": 3}, None)):
        response = api.post(url, json={"seq": 1, "observation": observation})
        assert response.status_code == 422, response.text
        error = error_of(response)
        assert error["field"] == field if field else error["field"].startswith("observation")


def test_start_observation_must_match_the_mission_start(api):
    mission = create(api, mission_body(PAPER, start={"z": 4}))
    url = f"{MISSIONS}/{mission['id']}/steps"
    for observation in ({"z": 3}, {"z": 4, "detection": True}):
        response = api.post(url, json={"seq": 0, "observation": observation})
        assert response.status_code == 422
        assert error_of(response)["field"].startswith("observation")
    assert api.get(f"{MISSIONS}/{mission['id']}").json()["next_seq"] == 0


def test_unknown_mission_is_404_everywhere(api):
    for method, path in (("GET", ""), ("POST", "/abort"), ("GET", "/belief"), ("GET", "/log"),
                         ("GET", "/steps/0/belief")):
        response = api.request(method, f"{MISSIONS}/no-such-mission{path}")
        assert response.status_code == 404, path
        assert error_of(response)["code"] == "not_found"
    response = api.post(f"{MISSIONS}/no-such-mission/steps", json={"seq": 0, "observation": {}})
    assert response.status_code == 404


def test_tokens(service, api):
    mission = create(api, mission_body(PAPER, start={"z": 4}))
    other = create(api, mission_body(PAPER, start={"z": 4}))
    url = f"{MISSIONS}/{mission['id']}"
    step = {"seq": 0, "observation": {"z": 4}}
    with service.client(token=None) as anonymous:
        for method, path in (("GET", MISSIONS), ("POST", MISSIONS), ("GET", url),
                             ("POST", f"{url}/abort"), ("GET", f"{url}/belief"),
                             ("GET", f"{url}/log"), ("POST", f"{url}/steps"),
                             ("GET", f"{url}/steps/0/belief")):
            response = anonymous.request(method, path, json=step if "steps" in path else {})
            assert response.status_code == 401, (method, path)
            assert response.headers["www-authenticate"] == "Bearer"
            assert error_of(response)["code"] == "unauthorized"
    for header in ("Bearer wrong", f"Basic {OPERATOR_TOKEN}", f"Bearer {OPERATOR_TOKEN}x",
                   ("Bearer " + "é" * 10).encode()):
        response = api.get(MISSIONS, headers={"Authorization": header})
        assert response.status_code == 401, header
    with service.client(token=mission["token"]) as drone:
        assert drone.get(url).status_code == 403  # a mission token is not the operator's
        assert drone.post(f"{url}/abort").status_code == 403
        assert drone.post(MISSIONS, json=mission_body()).status_code == 403
        assert drone.post(f"{MISSIONS}/{other['id']}/steps", json=step).status_code == 403
        assert api.get(f"{MISSIONS}/{other['id']}").json()["next_seq"] == 0
        response = drone.post(f"{url}/steps", json=step)
        assert response.status_code == 200
    with service.client(token=other["token"]) as other_drone:
        assert other_drone.post(f"{url}/steps", json={**step, "seq": 1}).status_code == 403
    assert api.get(url).json()["next_seq"] == 1
    failures = [line for line in api.get("/metrics").text.splitlines()
                if line.startswith("uav_search_auth_failures_total")]
    counts = {line.split('"')[1]: float(line.rsplit(" ", 1)[1]) for line in failures}
    assert counts["401"] >= 11 and counts["403"] >= 5, counts


def test_unknown_routes_methods_and_queries_use_the_error_shape(api):
    response = api.get("/api/v1/nothing-here")
    assert response.status_code == 404 and error_of(response)["code"] == "not_found"
    response = api.delete(MISSIONS)
    assert response.status_code == 405 and error_of(response)["code"] == "method_not_allowed"
    mission = create(api, mission_body(PAPER))
    response = api.get(f"{MISSIONS}/{mission['id']}", params={"history_limit": -1})
    assert response.status_code == 422 and error_of(response)["field"] == "history_limit"
