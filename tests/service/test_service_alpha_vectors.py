"""`alpha-vectors` missions: an offline SARSOP policy from the service's policy folder.

A mission names a file of the folder by its bare name; the service flies the same
decisions as the planner's own `AlphaVectorPolicy` on that file, records the file's
SHA-256, and after a SIGKILL flies on only if the file is the very same one.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import SecretStr
from service_helpers import create, error_of, world_for
from waits import WORK_TIMEOUT_S

from planner.alpha_vectors import AlphaVectorPolicy, AlphaVectors
from planner.config import ModelConfig, PlannerConfig
from policy_io.sarsop import load_policy, write_policy
from service.config import Settings
from service.errors import ApiError
from service.manager import MissionManager
from service.metrics import ServiceMetrics
from service.policies import PolicyLibrary, check_name
from service.store import MissionStore

REPO_ROOT = Path(__file__).resolve().parents[2]
MODEL = {"variant": "paper", "n": 3}
START = {"z": 2}


def random_vectors(seed: int, length: int = 28, count: int = 21) -> AlphaVectors:
    """Vectors of every action whose argmax moves around with the belief (not a good policy:
    one whose decisions depend on the belief in many ways, so that a wrong block shows)."""
    rng = np.random.default_rng(seed)
    return AlphaVectors(rng.normal(size=(count, length)), np.arange(count) % 7)


def body(policy_file: str | None = "search.policy", model: dict[str, Any] | None = None,
         **planner: Any) -> dict[str, Any]:
    planner = {"algorithm": "alpha-vectors", **planner}
    if policy_file is not None:
        planner["policy_file"] = policy_file
    return {"model": dict(model or MODEL), "planner": planner, "start": dict(START)}


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class Reference:
    """The planner's own policy on the same file, fed the same observations."""

    def __init__(self, path: Path, model: dict[str, Any] = MODEL) -> None:
        planner = PlannerConfig(algorithm="alpha-vectors", policy_file=str(path))
        self.policy = AlphaVectorPolicy(ModelConfig.from_dict(model), planner, start=START,
                                        vectors=load_policy(path))
        self.last: int | None = None

    def decide(self, seq: int, observation: dict[str, Any]) -> dict[str, Any]:
        if seq == 0:
            self.policy.reset(start=START)
        else:
            assert self.last is not None
            self.policy.update(self.last, observation)
        decision = self.policy.act()
        self.last = decision.action
        return {"action_index": decision.action, "vector": decision.stats["vector"],
                "value": decision.stats["value"]}


def same_as_reference(answer: dict[str, Any], expected: dict[str, Any]) -> None:
    assert answer["action_index"] == expected["action_index"], (answer, expected)
    assert answer["stats"]["vector"] == expected["vector"]
    assert answer["stats"]["value"] == pytest.approx(expected["value"], rel=1e-12, abs=1e-12)


def fly(api, mission_id: str, world, reference: Reference, seqs: range,
        observation: dict[str, Any]) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """Steps `seqs` over REST, each checked against the reference; (answers, next observation)."""
    answers = []
    for seq in seqs:
        response = api.post(f"/api/v1/missions/{mission_id}/steps",
                            json={"seq": seq, "observation": observation})
        assert response.status_code == 200, response.text
        answer = response.json()
        answers.append(answer)
        if answer["action"] is None:
            return answers, None
        same_as_reference(answer, reference.decide(seq, observation))
        observation, _, _ = world.step(answer["action"])
    return answers, observation


def logged_configs(db: Path) -> dict[str, dict[str, Any]]:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as connection:
        rows = connection.execute("SELECT id, config FROM missions").fetchall()
    return {mission_id: json.loads(config) for mission_id, config in rows}


def test_alpha_vectors_mission_flies_the_files_policy_and_survives_a_sigkill(make_service,
                                                                              tmp_path):
    folder = tmp_path / "policies"
    folder.mkdir()
    kept = write_policy(random_vectors(1), folder / "search.policy")
    bare = write_policy(random_vectors(2, length=27), folder / "no-start-state.policy")
    changes = write_policy(random_vectors(3), folder / "changes.policy")
    goes = write_policy(random_vectors(4), folder / "goes.policy")
    env = {"UAV_SEARCH_POLICY_DIR": str(folder)}
    db = tmp_path / "missions.sqlite3"

    first = make_service(db, env=env).start()
    with first.client() as api:
        for world_seed in range(30):  # a world where the target is not found in 8 steps
            mission = create(api, body())
            reference = Reference(kept)
            world = world_for(mission, seed=world_seed)
            answers, following = fly(api, mission["id"], world, reference, range(8),
                                     world.start_observation())
            if following is not None:
                break
        assert following is not None, "every world ended within 8 steps"
        assert len({a["action_index"] for a in answers}) > 1  # the belief steers the choice
        assert mission["algorithm"] == "alpha-vectors"
        assert mission["config"]["policy"] == {"file": "search.policy", "sha256": sha256_of(kept)}
        assert mission["config"]["planner"]["policy_file"] == "search.policy"

        # n^3 entries (no exported start state) fit too.
        other = create(api, body("no-start-state.policy"))
        fly(api, other["id"], world_for(other, seed=0), Reference(bare), range(3),
            {"z": START["z"]})
        doomed = {}
        for name, path in (("changes.policy", changes), ("goes.policy", goes)):
            created = create(api, body(name))
            fly(api, created["id"], world_for(created, seed=0), Reference(path), range(1),
                {"z": START["z"]})
            doomed[name] = created["id"]
    first.kill()

    # The log has each file's name and digest as it was at creation.
    configs = logged_configs(db)
    assert configs[mission["id"]]["policy"] == {"file": "search.policy", "sha256": sha256_of(kept)}
    assert configs[doomed["changes.policy"]]["policy"]["sha256"] == sha256_of(changes)

    write_policy(random_vectors(5), changes)  # same name, same size class, other vectors
    goes.unlink()

    second = make_service(db, env=env).start()
    with second.client() as api:
        for _ in range(300):  # the rebuilds run after /readyz
            missions = {m["id"]: m for m in api.get("/api/v1/missions").json()["missions"]}
            if not any(m["rebuilding"] for m in missions.values()):
                break
            time.sleep(0.1)
        assert missions[mission["id"]]["state"] == "flying"
        assert missions[other["id"]]["state"] == "flying"
        # The owed decision, and the ones after it, are the reference's.
        more, _ = fly(api, mission["id"], world, reference, range(8, 12), following)
        assert more
        for name, reason in (("changes.policy", "changed since the mission was created"),
                             ("goes.policy", "no policy file 'goes.policy'")):
            failed = missions[doomed[name]]
            assert failed["state"] == "failed", failed
            assert reason in failed["end_reason"], failed["end_reason"]
            response = api.post(f"/api/v1/missions/{doomed[name]}/steps",
                                json={"seq": 1, "observation": {"z": 2}})
            assert response.status_code == 409 and error_of(response)["code"] == "mission_ended"
        # A new mission flies the file as it is now.
        fresh = create(api, body("changes.policy"))
        assert fresh["config"]["policy"]["sha256"] == sha256_of(changes)


REFUSALS = [
    pytest.param(body("sub/search.policy"), "planner.policy_file", "is a path", id="separator"),
    pytest.param(body("..\\search.policy"), "planner.policy_file", "is a path", id="backslash"),
    pytest.param(body(".."), "planner.policy_file", "'..'", id="dotdot"),
    pytest.param(body("..search.policy"), "planner.policy_file", "'..'", id="dotdot-prefix"),
    pytest.param(None, "planner.policy_file", "is a path", id="absolute"),
    pytest.param(body("absent.policy"), "planner.policy_file", "no policy file", id="missing"),
    pytest.param(body("junk.policy"), "planner.policy_file", "not a valid SARSOP policy",
                 id="unparseable"),
    pytest.param(body("wrong-length.policy"), "planner.policy_file", "solved for another model",
                 id="wrong-length"),
    pytest.param(body("search.policy", model={"variant": "paper", "n": 5}),
                 "planner.policy_file", "needs 125 (or 126", id="other-n"),
    pytest.param(body("search.policy", model={"variant": "field", "n": 3, "levels": 3}),
                 "planner.algorithm", "paper variant only", id="field-variant"),
    pytest.param(body(None), "planner.policy_file", "alpha-vectors needs", id="no-file"),
    pytest.param(body("search.policy", algorithm="pomcp", simulations=10),
                 "planner.policy_file", "only alpha-vectors takes", id="file-for-pomcp"),
    pytest.param(body(""), "planner.policy_file", "", id="empty"),
]


@pytest.fixture(scope="module")
def policy_service(service, tmp_path_factory):
    """A service with a policy folder (`service`, the module's plain one, has none)."""
    folder = tmp_path_factory.mktemp("alpha")
    policies = folder / "policies"
    policies.mkdir()
    write_policy(random_vectors(1), policies / "search.policy")
    write_policy(random_vectors(1, length=10), policies / "wrong-length.policy")
    (policies / "junk.policy").write_text("<Policy><AlphaVector vectorLength='28'>")
    (policies / "sub").mkdir()
    write_policy(random_vectors(1), policies / "sub" / "search.policy")
    write_policy(random_vectors(1), folder / "search.policy")  # beside the folder: ../
    with_folder = type(service).started_in(folder, {"UAV_SEARCH_POLICY_DIR": str(policies)})
    with_folder.policies = policies
    yield with_folder
    with_folder.stop()


@pytest.mark.parametrize(("request_body", "field", "message"), REFUSALS)
def test_a_refused_policy_creates_nothing(policy_service, request_body, field, message):
    if request_body is None:
        request_body = body(str(policy_service.policies / "search.policy"))
    with policy_service.client() as api:
        before = api.get("/api/v1/missions").json()["missions"]
        response = api.post("/api/v1/missions", json=request_body)
        assert response.status_code == 422, response.text
        error = error_of(response)
        assert error["field"] == field and message in error["message"], error
        assert api.get("/api/v1/missions").json()["missions"] == before
    assert len(logged_configs(policy_service.db)) == len(before)


def test_the_policy_service_takes_a_good_file(policy_service):
    # The refusals above are refusals of their input, not of every alpha-vectors mission.
    with policy_service.client() as api:
        mission = create(api, body("search.policy"))
    assert mission["config"]["policy"]["file"] == "search.policy"
    assert mission["id"] in logged_configs(policy_service.db)


def test_without_a_policy_folder_alpha_vectors_is_refused(service, api):
    before = api.get("/api/v1/missions").json()["missions"]
    response = api.post("/api/v1/missions", json=body("search.policy"))
    assert response.status_code == 422, response.text
    error = error_of(response)
    assert error["field"] == "planner.policy_file"
    assert "no policy folder configured" in error["message"]
    assert api.get("/api/v1/missions").json()["missions"] == before
    assert len(logged_configs(service.db)) == len(before)


# ---------------------------------------------------------------------------- in-process

def _manager(tmp_path: Path, policy_dir: Path | None) -> MissionManager:
    settings = Settings(db=tmp_path / "m.sqlite3", token=SecretStr("op"), warmup=False,
                        prepare_wait_s=WORK_TIMEOUT_S,
                        policy_dir=policy_dir)
    return MissionManager(MissionStore(settings.db), settings, ServiceMetrics())


@pytest.mark.parametrize("configured", [False, True])
def test_alpha_vectors_is_available_with_a_policy_folder_only(tmp_path, configured):
    async def scenario():
        manager = _manager(tmp_path, tmp_path if configured else None)
        await manager.start()
        assert ("alpha-vectors" in manager.available_algorithms) == configured
        assert {"pomcp", "heuristic", "random"} <= manager.available_algorithms

    asyncio.run(scenario())


def test_a_policy_file_is_parsed_once_per_content(tmp_path):
    path = write_policy(random_vectors(1), tmp_path / "p.policy")
    library = PolicyLibrary(tmp_path)
    model = ModelConfig.from_dict(MODEL)
    first = library.for_mission(model, "p.policy")
    again = library.for_mission(model, "p.policy")
    assert library.parses == 1 and again.vectors is first.vectors
    assert first.sha256 == sha256_of(path)
    write_policy(random_vectors(2), path)
    changed = library.for_mission(model, "p.policy")
    assert library.parses == 2 and changed.sha256 != first.sha256
    np.testing.assert_array_equal(changed.vectors.vectors, random_vectors(2).vectors)


@pytest.mark.parametrize("name", ["a/b", "a\\b", "/abs", "..", ".", "x..y", "a\x00b", "\ud800",
                                  "tab\there", ""],
                         ids=["slash", "backslash", "absolute", "dotdot", "dot", "inner-dotdot",
                              "nul", "surrogate", "control", "empty"])
def test_only_bare_names_pass(name):
    with pytest.raises(ApiError) as refused:
        check_name(name)
    assert refused.value.status == 422 and refused.value.field == "planner.policy_file"


def test_serve_refuses_a_policy_folder_that_does_not_exist(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "uav_search", "serve", "--policy-dir", str(tmp_path / "none"),
         "--db", str(tmp_path / "m.sqlite3"), "--port", "0"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
        env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)})
    assert result.returncode == 2, result.stderr
    assert "policy_dir" in result.stderr


def _create_body() -> Any:
    from service.schemas import MissionCreate

    return MissionCreate.model_validate(body("search.policy"))


def test_a_restart_without_the_policy_folder_fails_the_mission(tmp_path):
    folder = tmp_path / "policies"
    folder.mkdir()
    write_policy(random_vectors(1), folder / "search.policy")

    async def scenario():
        first = _manager(tmp_path, folder)
        await first.start()
        mission, _ = await first.create(_create_body())
        await first.step(mission, 0, {"z": 2})
        first.store.close()

        second = _manager(tmp_path, None)
        second.load()
        await second.start()
        rebuilt = second.missions[mission.id]
        assert rebuilt.state == "failed" and rebuilt.policy is None
        assert "no policy folder configured" in (rebuilt.end_reason or "")
        (stored,) = second.store.load_missions()
        assert stored.state == "failed" and stored.end_reason == rebuilt.end_reason

    asyncio.run(scenario())


def test_a_file_changed_under_a_flying_mission_ends_it_at_its_next_rebuild(tmp_path):
    folder = tmp_path / "policies"
    folder.mkdir()
    path = write_policy(random_vectors(1), folder / "search.policy")

    async def scenario():
        manager = _manager(tmp_path, folder)
        await manager.start()
        mission, _ = await manager.create(_create_body())
        first = await manager.step(mission, 0, {"z": 2})
        assert first.action is not None
        write_policy(random_vectors(2), path)
        # A planner that must be rebuilt from the log (as after a failed log write) reads the
        # file again and finds another one.
        mission.policy_stale = True
        observation = {"z": 2 + (first.action == 4) - (first.action == 5),
                       "detection": False if first.action == 6 else None}
        with pytest.raises(ApiError) as ended:
            await manager.step(mission, 1, observation)
        assert ended.value.status == 409 and ended.value.code == "mission_ended"
        assert mission.state == "failed" and "changed" in (mission.end_reason or "")
        (stored,) = manager.store.load_missions()
        assert stored.state == "failed" and len(stored.steps) == 1

    asyncio.run(scenario())
