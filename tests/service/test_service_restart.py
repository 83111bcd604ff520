"""A SIGKILL mid-mission loses nothing: the restarted service rebuilds flying missions from the
log and gives the drone the decision that a service that never died would have given."""

from __future__ import annotations

import json
import sqlite3
import threading
import time

import httpx
import pytest
from service_helpers import FIELD, PAPER, create, fly_rest, mission_body, world_for
from waits import WORK_TIMEOUT_S
from websockets.sync.client import connect


def _comparable(decision):
    """A decision without its timings (a rebuilt planner plans the same, not as fast)."""
    stats = {k: v for k, v in decision["stats"].items() if k != "elapsed_ms"}
    return {**decision, "stats": stats}


def _fly(api, mission_id, world, steps):
    """Fly `steps` decisions; return (observations sent, decisions, next observation)."""
    observations, decisions = [], []
    observation = world.start_observation()
    for seq in range(steps):
        response = api.post(f"/api/v1/missions/{mission_id}/steps",
                            json={"seq": seq, "observation": observation})
        assert response.status_code == 200, response.text
        decision = response.json()
        observations.append(observation)
        decisions.append(decision)
        if decision["action"] is None:
            return observations, decisions, None
        observation, _, _ = world.step(decision["action"])
    return observations, decisions, observation


def _reference(api, body, observations):
    """What an uninterrupted service answers: a new mission, the same config and observations."""
    mission = create(api, body)
    answers = []
    for seq, observation in enumerate(observations):
        response = api.post(f"/api/v1/missions/{mission['id']}/steps",
                            json={"seq": seq, "observation": observation})
        assert response.status_code == 200, response.text
        answers.append(response.json())
    return answers


@pytest.mark.parametrize(("model", "start", "target"), [
    pytest.param(PAPER, {"z": 4}, None, id="paper"),
    pytest.param(FIELD, {"x": 0, "y": 0, "z": 3}, (5, 5), id="field"),
])
def test_sigkill_mid_mission_then_the_next_decision_is_the_owed_one(make_service, model, start,
                                                                    target):
    body = mission_body(model, start=start, simulations=400, seed=5)
    first = make_service(solved=True).start()
    with first.client() as api:
        for world_seed in range(20):  # a world where the target is not found in 6 steps
            flying = create(api, body)
            world = world_for(flying, seed=world_seed, target=target)
            observations, decisions, following = _fly(api, flying["id"], world, 6)
            if following is not None:
                break
        assert following is not None, "every world ended within 6 steps"
        aborted = create(api, body)
        api.post(f"/api/v1/missions/{aborted['id']}/abort")
        waiting = create(api, body)
        found = create(api, body)
        found_decisions = fly_rest(api, found["id"], world_for(found, seed=3, target=target))
        found_belief = api.get(f"/api/v1/missions/{found['id']}/belief").json()
    first.kill()

    second = make_service().start()
    with second.client() as api:
        states = {m["id"]: m["state"] for m in api.get("/api/v1/missions").json()["missions"]}
        assert states[flying["id"]] == "flying"
        assert states[aborted["id"]] == "aborted" and states[waiting["id"]] == "ready"
        assert states[found["id"]] == "found"
        assert api.get(f"/api/v1/missions/{found['id']}/belief").json() == found_belief
        log = api.get(f"/api/v1/missions/{found['id']}/log").text.splitlines()
        assert len(log) == len(found_decisions) + 2 and json.loads(log[-1])["state"] == "found"
        detail = api.get(f"/api/v1/missions/{flying['id']}").json()
        assert len(detail["history"]) == len(decisions)
        for logged, answered in zip(detail["history"], decisions, strict=True):
            assert {k: logged[k] for k in answered} == answered
        # The last answer, asked again after the crash, is the logged one.
        retry = api.post(f"/api/v1/missions/{flying['id']}/steps",
                         json={"seq": 5, "observation": observations[5]})
        assert retry.json() == decisions[5]
        # The drone's token survived the restart; the link takes the next seq.
        with connect(f"{second.ws_url}/api/v1/missions/{flying['id']}/link?token={flying['token']}",
                     open_timeout=10) as ws:
            hello = json.loads(ws.recv(timeout=30))
            assert hello["next_seq"] == 6 and hello["last_decision"] == decisions[5]
            ws.send(json.dumps({"type": "observation", "seq": 6, "observation": following}))
            owed = json.loads(ws.recv(timeout=WORK_TIMEOUT_S))
        assert owed["type"] == "action" and owed["seq"] == 6
        reference = _reference(api, body, [*observations, following])
        assert [_comparable(r) for r in reference[:6]] == [_comparable(d) for d in decisions]
        assert _comparable(reference[6]) == _comparable({k: v for k, v in owed.items()
                                                         if k != "type"})
        metrics = api.get("/metrics").text
        assert "uav_search_replay_mismatches_total 1" not in metrics  # replay matched the log
        assert 'uav_search_missions{state="flying"} 2' in metrics  # the rebuilt one and the reference
    second.stop()
    # The log on disk is a WAL-mode SQLite file with every step.
    with sqlite3.connect(second.db) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        count = db.execute("SELECT COUNT(*) FROM steps WHERE mission_id = ?",
                           (flying["id"],)).fetchone()[0]
        assert count == 7


@pytest.mark.slow
def test_sigkill_while_a_decision_is_being_planned(make_service):
    """Killed between receiving seq k and answering it: the drone retries and gets decision k,
    the one an uninterrupted service gives."""
    body = mission_body(PAPER, start={"z": 4}, simulations=60_000, seed=9)
    first = make_service(solved=True).start()
    with first.client() as api:
        mission = create(api, body)
        world = world_for(mission, seed=1)
        observations, decisions, following = _fly(api, mission["id"], world, 1)
        assert following is not None
        outcome: dict[str, object] = {}

        def in_flight() -> None:
            try:
                outcome["response"] = api.post(f"/api/v1/missions/{mission['id']}/steps",
                                               json={"seq": 1, "observation": following})
            except httpx.TransportError as error:
                outcome["error"] = error

        sender = threading.Thread(target=in_flight)
        sender.start()
        time.sleep(0.3)  # the request is in; the planner thinks for about a second
        first.kill()
        sender.join(timeout=60)
    assert "error" in outcome, "the decision finished before the kill; raise the budget"
    second = make_service().start()
    with second.client() as api:
        assert api.get(f"/api/v1/missions/{mission['id']}").json()["next_seq"] == 1
        owed = api.post(f"/api/v1/missions/{mission['id']}/steps",
                        json={"seq": 1, "observation": following})
        assert owed.status_code == 200
        reference = _reference(api, body, [*observations, following])
        assert _comparable(reference[0]) == _comparable(decisions[0])
        assert _comparable(reference[1]) == _comparable(owed.json())
