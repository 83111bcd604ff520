"""A restart in the middle of a team search replays every drone's steps (and landings) in
arrival order: the decisions after it are those of a run without the restart."""

from __future__ import annotations

import json
import time

from team_helpers import TEAM_MODEL, TeamFlight, TeamSim, team_body
from waits import WORK_TIMEOUT_S
from websockets.sync.client import connect

STARTS = [{"x": 0, "y": 0, "z": 3}, {"x": 6, "y": 0, "z": 3}, {"x": 3, "y": 6, "z": 3}]
ORDER = [0, 1, 2, 2, 0, 1, 0]  # drones at their own pace


def create(api, body):
    response = api.post("/api/v1/missions", json=body)
    assert response.status_code == 201, response.text
    return response.json()


def land(service, api, mission, drone):
    """Drone `drone`'s agent reports its end by landing, over its link."""
    url = f"{service.ws_url}/api/v1/missions/{mission['id']}/drones/{drone}/link"
    with connect(url, additional_headers={"Authorization": f"Bearer {mission['tokens'][drone]}"},
                 open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=WORK_TIMEOUT_S))["type"] == "hello"
        ws.send(json.dumps({"type": "telemetry", "event": "end", "end_action": "land",
                            "message": "landing"}))
        deadline = time.monotonic() + WORK_TIMEOUT_S
        while api.get(f"/api/v1/missions/{mission['id']}").json()["team"][drone]["state"] \
                != "landed" and time.monotonic() < deadline:
            time.sleep(0.05)


def fly(make_service, db, restart_after: int | None, land_after: int | None,
        steps: int) -> tuple[list[dict], dict]:
    """A 3-drone team flown `steps` drone steps; SIGKILLed and restarted after
    `restart_after`; drone 2 landing after `land_after`. Its decisions and last detail."""
    service = make_service(db).start()
    api = service.client()
    try:
        mission = create(api, team_body(3, starts=STARTS, simulations=150, seed=11))
        sim = TeamSim(TEAM_MODEL, [[s["x"], s["y"], s["z"]] for s in STARTS],
                      target=(5, 5), seed=7)
        flight = TeamFlight(api, mission, sim)
        taken = 0
        for stop_at, event in sorted((at, name) for at, name in
                                     ((restart_after, "restart"), (land_after, "land"))
                                     if at is not None):
            flight.fly(ORDER, stop_at - taken)
            taken = stop_at
            if event == "land":
                land(service, api, mission, 2)
                flight.done[2] = True
            else:
                service.kill()
                api.close()
                service = make_service(db).start()
                api = flight.client = service.client()
        flight.fly(ORDER, steps - taken)
        detail = api.get(f"/api/v1/missions/{mission['id']}").json()
    finally:
        api.close()
    service.stop()
    return flight.decisions, detail


def _actions(decisions):
    return [(d["drone"], d["seq"], d["action"], d["reserved"]) for d in decisions]


def test_a_restart_mid_team_search_decides_as_a_run_without_it(make_service, tmp_path):
    straight, straight_detail = fly(make_service, tmp_path / "a.sqlite3", None, None, 30)
    restarted, restarted_detail = fly(make_service, tmp_path / "b.sqlite3", 14, None, 30)
    assert len(straight) == 30
    assert _actions(restarted) == _actions(straight)
    assert restarted_detail["team"] == straight_detail["team"]
    assert restarted_detail["belief"]["grid"] == straight_detail["belief"]["grid"]


def test_a_restart_after_a_landing_replays_the_landing_where_it_was(make_service, tmp_path):
    straight, straight_detail = fly(make_service, tmp_path / "a.sqlite3", None, 9, 24)
    restarted, restarted_detail = fly(make_service, tmp_path / "b.sqlite3", 15, 9, 24)
    assert _actions(restarted) == _actions(straight)
    assert [d["state"] for d in restarted_detail["team"]] == ["flying", "flying", "landed"]
    assert restarted_detail["team"] == straight_detail["team"]
    # Before drone 2 landed a decision kept clear of two other drones (a cell and a
    # reservation each); after it, of one.
    assert max(len(d["reserved"]) for d in straight[:9]) > 2
    assert all(len(d["reserved"]) <= 2 for d in straight[9:])
