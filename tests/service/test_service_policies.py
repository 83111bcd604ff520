"""`GET /api/v1/policies`: the policy folder's `.policy` files, for the page's policy field.

Only what a mission could name is listed: `.policy` files of the folder itself, by
name, never a subfolder's, never a symlink's target outside the folder.
"""

from __future__ import annotations

import os
from datetime import UTC, datetime
from pathlib import Path

import pytest
from service_helpers import create, error_of, mission_body
from test_service_alpha_vectors import body, random_vectors

from policy_io.sarsop import write_policy
from service.policies import PolicyLibrary

ROUTE = "/api/v1/policies"
# A fixed modification time, so that the ISO text can be checked exactly.
MTIME = datetime(2024, 5, 6, 7, 8, 9, 250_000, tzinfo=UTC)
LISTED = ["a.policy", "b.policy", "c.policy", "inside.policy", "linked-from-sub.policy"]


def policy_folder(root: Path) -> Path:
    """A folder with three good files, an inner link, and everything that must not be listed."""
    folder = root / "policies"
    folder.mkdir()
    for name, seed in (("c.policy", 3), ("a.policy", 1), ("b.policy", 2)):  # not made in order
        write_policy(random_vectors(seed), folder / name)
        os.utime(folder / name, (MTIME.timestamp(), MTIME.timestamp()))
    (folder / "inside.policy").symlink_to("a.policy")
    (folder / "sub").mkdir()
    write_policy(random_vectors(4), folder / "sub" / "deep.policy")
    (folder / "linked-from-sub.policy").symlink_to(Path("sub") / "deep.policy")
    (folder / "dir.policy").mkdir()  # a folder, whatever its name
    (folder / "notes.txt").write_text("not a policy")
    (folder / "b.policy.bak").write_text("a backup")
    (folder / ".policy").write_text("no name before the suffix")
    (folder / "x..y.policy").write_text("a name a mission could not give")
    os.mkfifo(folder / "pipe.policy")  # reading it would block: not a file
    write_policy(random_vectors(5), root / "secret.policy")  # beside the folder
    (folder / "outside.policy").symlink_to(root / "secret.policy")
    (folder / "relative-outside.policy").symlink_to(Path("..") / "secret.policy")
    (folder / "dangling.policy").symlink_to("gone.policy")
    (folder / "loop.policy").symlink_to("loop.policy")
    return folder


@pytest.fixture(scope="module")
def policies_service(service, tmp_path_factory):
    """A service with the folder above (`service`, the module's plain one, has none)."""
    root = tmp_path_factory.mktemp("policies")
    folder = policy_folder(root)
    with_folder = type(service).started_in(root, {"UAV_SEARCH_POLICY_DIR": str(folder)})
    with_folder.folder = folder
    yield with_folder
    with_folder.stop()


def test_lists_only_the_policy_files_of_the_folder_by_name(policies_service):
    with policies_service.client() as api:
        response = api.get(ROUTE)
    assert response.status_code == 200, response.text
    answer = response.json()
    assert answer["policy_dir_configured"] is True
    assert [p["name"] for p in answer["policies"]] == LISTED
    folder = policies_service.folder
    for entry in answer["policies"]:
        assert set(entry) == {"name", "size_bytes", "modified"}
        assert entry["size_bytes"] == (folder / entry["name"]).stat().st_size > 0
        modified = datetime.fromisoformat(entry["modified"])
        assert modified.utcoffset().total_seconds() == 0
        assert modified.timestamp() == pytest.approx((folder / entry["name"]).stat().st_mtime,
                                                     abs=1e-6)
    by_name = {p["name"]: p for p in answer["policies"]}
    assert by_name["a.policy"]["modified"] == "2024-05-06T07:08:09.250000Z"
    # A link inside the folder shows its target's size and time.
    assert by_name["inside.policy"]["size_bytes"] == by_name["a.policy"]["size_bytes"]
    assert by_name["inside.policy"]["modified"] == by_name["a.policy"]["modified"]


def test_every_listed_name_flies(policies_service):
    # The list offers names the service takes: each one makes an alpha-vectors mission.
    with policies_service.client() as api:
        names = [p["name"] for p in api.get(ROUTE).json()["policies"]]
        for name in names:
            mission = create(api, body(name))
            assert mission["config"]["policy"]["file"] == name


@pytest.mark.parametrize("name", ["outside.policy", "relative-outside.policy"])
def test_a_link_out_of_the_folder_is_neither_listed_nor_flown(policies_service, name):
    # Listing and loading follow one rule, so typing a hidden name does not get around it.
    with policies_service.client() as api:
        before = api.get("/api/v1/missions").json()
        response = api.post("/api/v1/missions", json=body(name))
        assert response.status_code == 422, response.text
        assert "leads out of" in error_of(response)["message"]
        assert api.get("/api/v1/missions").json() == before


def test_without_a_policy_folder_the_list_is_empty_not_an_error(api):
    response = api.get(ROUTE)
    assert response.status_code == 200, response.text
    assert response.json() == {"policies": [], "policy_dir_configured": False}


def test_the_list_takes_the_operator_token(policies_service):
    with policies_service.client() as operator:
        drone = create(operator, mission_body({"variant": "paper", "n": 3},
                                              algorithm="heuristic"))
    for token, status in ((None, 401), ("wrong-token", 401), (drone["token"], 403)):
        with policies_service.client(token) as client:
            response = client.get(ROUTE)
        assert response.status_code == status, (token, response.text)
        assert error_of(response)["code"] in ("unauthorized", "forbidden")
        assert "policy" not in response.text
    with policies_service.client() as operator:
        # As on the other routes, no token in the query string, nor any other parameter.
        response = operator.get(ROUTE, params={"token": policies_service.token})
        assert response.status_code == 422 and error_of(response)["field"] == "token"
        schema = operator.get("/openapi.json").json()
    operation = schema["paths"][ROUTE]["get"]
    assert operation["operationId"] == "list_policies"
    assert {"401", "403", "503"} <= set(operation["responses"])
    assert operation["security"] == [{"HTTPBearer": []}]


def test_a_folder_gone_since_the_start_is_503_and_comes_back(make_service, tmp_path):
    folder = tmp_path / "policies"
    folder.mkdir()
    write_policy(random_vectors(1), folder / "a.policy")
    service = make_service(env={"UAV_SEARCH_POLICY_DIR": str(folder)}).start()
    with service.client() as api:
        assert [p["name"] for p in api.get(ROUTE).json()["policies"]] == ["a.policy"]
        folder.rename(tmp_path / "moved")
        response = api.get(ROUTE)
        assert response.status_code == 503, response.text
        error = error_of(response)
        assert error["code"] == "policy_dir_unreadable" and "cannot be read" in error["message"]
        (tmp_path / "moved").rename(folder)
        assert [p["name"] for p in api.get(ROUTE).json()["policies"]] == ["a.policy"]


# ---------------------------------------------------------------------------- in-process

def test_the_library_lists_the_same_through_a_linked_folder(tmp_path):
    # The folder named by a symlink (/data/policies -> /mnt/disk/policies): its inner links
    # lead inside the real folder, and a link out of it is still left out.
    folder = policy_folder(tmp_path)
    alias = tmp_path / "alias"
    alias.symlink_to(folder, target_is_directory=True)
    assert [p.name for p in PolicyLibrary(alias).listing()] == LISTED
    assert [p.name for p in PolicyLibrary(folder).listing()] == LISTED


def test_the_library_without_a_folder_lists_nothing(tmp_path):
    assert PolicyLibrary(None).listing() == []
    with pytest.raises(OSError):
        PolicyLibrary(tmp_path / "absent").listing()
