"""Solved offline vectors kept on disk by the service: a model is solved once, a bad file is
solved again, a failed write loses nothing but the cache."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from service_helpers import create, mission_body

from planner.config import ModelConfig
from planner.point_based import solve_key
from planner.problem import SearchProblem
from service.vector_store import VectorStore

KEY = "0123456789abcdef0123456789abcdef"
SOLUTION = {"vectors": np.arange(24.0).reshape(2, 3, 4), "actions": np.ones((2, 3), dtype=np.int64),
            "counts": np.array([3, 1])}


def test_vectors_come_back_as_they_were_kept(tmp_path) -> None:
    store = VectorStore(tmp_path / "vectors")
    assert store.load(KEY) is None
    store.save(KEY, SOLUTION)
    loaded = store.load(KEY)
    assert set(loaded) == set(SOLUTION)
    for name, array in SOLUTION.items():
        assert loaded[name].dtype == array.dtype
        np.testing.assert_array_equal(loaded[name], array)
    assert [p.name for p in (tmp_path / "vectors").iterdir()] == [f"{KEY}.npz"]  # no temporaries


@pytest.mark.parametrize("key", ["../../etc/passwd", "ABC", "", "0123456789abcdeg"])
def test_a_key_that_is_not_a_solve_key_is_refused(tmp_path, key) -> None:
    store = VectorStore(tmp_path)
    with pytest.raises(ValueError, match="key"):
        store.load(key)
    with pytest.raises(ValueError, match="key"):
        store.save(key, SOLUTION)
    assert list(tmp_path.iterdir()) == []


def test_an_unreadable_file_is_no_vectors_and_a_warning(tmp_path, caplog) -> None:
    store = VectorStore(tmp_path)
    store.save(KEY, SOLUTION)
    path = store.path(KEY)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # torn by a crash
    with caplog.at_level(logging.WARNING, logger="service.vector_store"):
        assert store.load(KEY) is None
    assert "unreadable" in caplog.text
    with path.open("wb") as out:
        np.save(out, np.zeros(3))  # an array, not an archive of them
    with caplog.at_level(logging.WARNING, logger="service.vector_store"):
        assert store.load(KEY) is None
    assert "not an .npz archive" in caplog.text


def test_a_failed_write_is_logged_and_leaves_the_old_file(tmp_path, caplog, monkeypatch) -> None:
    store = VectorStore(tmp_path)
    store.save(KEY, SOLUTION)
    before = store.path(KEY).read_bytes()

    def full_disk(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", full_disk)
    with caplog.at_level(logging.WARNING, logger="service.vector_store"):
        store.save(KEY, {"vectors": np.zeros((1, 1, 1))})
    assert "could not keep" in caplog.text
    assert store.path(KEY).read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [f"{KEY}.npz"]
    # A folder that cannot be made (a file is in the way) is a warning, not a failure.
    blocked = VectorStore(tmp_path / f"{KEY}.npz" / "inside")
    monkeypatch.undo()
    blocked.save(KEY, SOLUTION)


def test_the_service_solves_a_model_once_and_keeps_it_across_restarts(make_service, tmp_path) -> None:
    body = mission_body({"variant": "paper", "n": 5, "p_move": 0.91}, start={"z": 3},
                        simulations=200)
    first = make_service().start()
    with first.client() as api:
        decisions = []
        for _ in range(2):
            mission = create(api, body)
            reply = api.post(f"/api/v1/missions/{mission['id']}/steps",
                             json={"seq": 0, "observation": {"z": 3}})
            assert reply.status_code == 200, reply.text
            decisions.append(reply.json())
    first.stop()
    # Beside the mission log, under the model's solve key (the warm-up's model has its own).
    key = solve_key(SearchProblem(ModelConfig.from_dict(body["model"])))
    kept = tmp_path / "vectors" / f"{key}.npz"
    assert kept.is_file()
    assert first.output().count(f"solved vectors kept in {kept}") == 1
    # Restarted: the vectors are loaded, not solved, and decide the same.
    second = make_service().start()
    with second.client() as api:
        mission = create(api, body)
        reply = api.post(f"/api/v1/missions/{mission['id']}/steps",
                         json={"seq": 0, "observation": {"z": 3}})
    second.stop()
    assert "solved vectors kept" not in second.output()
    assert reply.json()["action"] == decisions[0]["action"] == decisions[1]["action"]
    assert reply.json()["stats"]["vectors_action"] == decisions[0]["stats"]["vectors_action"]
    # A torn file is solved again and written over.
    kept.write_bytes(b"not a zip file")
    third = make_service().start()
    with third.client() as api:
        create(api, body)
    third.stop()
    assert f"solved vectors {kept} unreadable" in third.output()
    assert f"solved vectors kept in {kept}" in third.output()
    with np.load(kept) as archive:
        assert set(archive.files) == {"vectors", "actions", "counts"}
