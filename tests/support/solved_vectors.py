"""The tests' paper model, solved once per test session and copied into a service's vector
folder before it starts.

Every service in the tests keeps its solved vectors beside its own mission log, so each one
that flies the paper model (7x7x7) solves it again: 14 s of CPU on a quiet 2-core machine,
over a minute under load, ten times a run. A service given these vectors finds them as it
would after its own earlier solve (the store's files are the service's own format, written
by its own solve function). Tests of the solve itself (preparing, the store, a kill during
a decision) start their services without them.
"""

from __future__ import annotations

import fcntl
import shutil
from pathlib import Path

SOLVED_MODELS = ({"variant": "paper", "n": 7},)


def solved_vector_folder(shared: Path) -> Path:
    """`shared/solved-vectors`, holding the vectors of `SOLVED_MODELS`; the first caller
    solves them while the others (other pytest workers) wait on a file lock."""
    from planner.config import ModelConfig
    from policy_io.vector_store import VectorStore
    from service.solves import SolveService, solve_model

    folder = shared / "solved-vectors"
    folder.mkdir(parents=True, exist_ok=True)
    store = VectorStore(folder)
    with (shared / "solved-vectors.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        for model in SOLVED_MODELS:
            key = SolveService.key_of(ModelConfig.from_dict(model))
            if store.load(key) is None:
                store.save(key, solve_model(model))
                if store.load(key) is None:
                    raise RuntimeError(f"the solved vectors of {model} could not be kept in {folder}")
    return folder


def copy_solved_vectors(source: Path, vector_folder: Path) -> None:
    """Copy the solved vectors into a service's vector folder, keeping any already there."""
    vector_folder.mkdir(parents=True, exist_ok=True)
    for path in source.glob("*.npz"):
        if not (vector_folder / path.name).exists():
            shutil.copy2(path, vector_folder / path.name)


def session_shared_folder(basetemp: Path, worker_id: str) -> Path:
    """A folder that every pytest worker of this session sees: the parent of a worker's
    base temp under xdist, the base temp itself in a plain run (whose parent holds the
    runs before it)."""
    return basetemp.parent if worker_id != "master" else basetemp
