"""Offline solves (POMCP's point-based leaf) off the request path, in their own process.

A paper mission whose leaf is `point-based` needs alpha vectors solved for its model:
seconds to tens of seconds of one core. Solved inside a request, that pins a planning
thread (and the GIL between kernel calls) for as long, so this module runs them in a
worker process instead (`ProcessPoolExecutor`, spawn context, `solve_workers` of them,
niced so that planning threads win the cores):

- `SolveService.available(key, problem)`: whether the vectors are at hand (solved this
  run, or kept in the folder and fitting the model); cheap, a file read at most.
- `SolveService.prepare(key, model)`: solve them, one solve per key however many
  missions wait for it; the solution is kept in the folder and in memory.
- As the planner's `SolveStore` (`planner.point_based.use_solve_store`) it serves the
  planners built once a solve is done, so they never solve in-process.

The folder is bounded (`vector_max_bytes`): after each write the least recently used
files (by modification time, refreshed on every read) are removed until it fits.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
import os
import threading
from collections import OrderedDict
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np

from planner.config import ModelConfig, PlannerConfig
from policy_io.vector_store import VectorStore

logger = logging.getLogger(__name__)

# Solutions held in memory for the planners about to be built (a few MB each at n = 9).
MEMORY_KEEP = 8


class SolveFailed(RuntimeError):
    """The worker could not solve a model's vectors (the mission fails with this reason)."""


def needs_vectors(model: ModelConfig, planner: PlannerConfig) -> bool:
    """Whether this mission's planner searches over offline vectors (the point-based leaf)."""
    if planner.algorithm != "pomcp":
        return False
    from planner.policy import search_leaf_and_guard

    leaf, _guard = search_leaf_and_guard(model, planner)
    return leaf == "point-based"


# How often a solve worker checks that its service is still there.
PARENT_CHECK_S = 1.0


def _exit_with(parent_pid: int) -> None:
    """In a worker: end this process once the service that started it is gone. A service
    killed outright (SIGKILL, the OOM killer) cannot stop its workers, and a worker waits on
    its task pipe for ever (it holds that pipe's write end too): without this, every such
    end of the service would leave a solver holding its memory."""
    while True:
        threading.Event().wait(PARENT_CHECK_S)
        if os.getppid() != parent_pid:
            os._exit(0)


def _worker_init(parent_pid: int) -> None:
    # Planning threads of the service come first: the solve takes what they leave.
    with contextlib.suppress(OSError):
        os.nice(10)
    threading.Thread(target=_exit_with, args=(parent_pid,), name="parent-watch",
                     daemon=True).start()


def solve_model(model: dict[str, Any]) -> dict[str, np.ndarray]:
    """In the worker: the default solve of this model, as `PointBasedBound.solution()`."""
    from planner.point_based import DEFAULT_SOLVE, PointBasedBound
    from planner.problem import SearchProblem

    problem = SearchProblem(ModelConfig.from_dict(model))
    return PointBasedBound(problem, **DEFAULT_SOLVE).solution()


class BoundedVectorStore(VectorStore):
    """A `VectorStore` whose folder is kept under `max_bytes`, least recently used out first."""

    def __init__(self, folder: str | os.PathLike[str], max_bytes: int) -> None:
        super().__init__(folder)
        self.max_bytes = max_bytes
        self._lock = threading.Lock()

    def load(self, key: str) -> dict[str, np.ndarray] | None:
        solution = super().load(key)
        if solution is not None:
            with contextlib.suppress(OSError):
                os.utime(self.path(key))  # a read counts as a use
        return solution

    def save(self, key: str, solution: Mapping[str, np.ndarray]) -> None:
        with self._lock:
            super().save(key, solution)
            self.evict(keep=key)

    def files(self) -> list[tuple[float, int, Path]]:
        """(last use, size, path) of every kept solve, oldest use first."""
        out = []
        try:
            entries = list(self.folder.glob("*.npz"))
        except OSError:
            return []
        for path in entries:
            try:
                stat = path.stat()
            except OSError:
                continue
            out.append((stat.st_mtime, stat.st_size, path))
        return sorted(out)

    def total_bytes(self) -> int:
        return sum(size for _used, size, _path in self.files())

    def evict(self, keep: str | None = None) -> int:
        """Remove the least recently used files until the folder fits; return how many."""
        files = self.files()
        total = sum(size for _used, size, _path in files)
        removed = 0
        for _used, size, path in files:
            if total <= self.max_bytes:
                break
            if keep is not None and path.stem == keep:
                continue
            try:
                path.unlink()
            except OSError as error:
                logger.warning("cannot remove solved vectors %s (%s)", path, error)
                continue
            total -= size
            removed += 1
            logger.info("solved vectors %s removed: the folder is over %d bytes", path,
                        self.max_bytes)
        return removed


class SolveService:
    """Solves in a worker process, one per key, and the store the planners read them from."""

    def __init__(self, folder: Path, max_bytes: int, workers: int = 1) -> None:
        self.store = BoundedVectorStore(folder, max_bytes)
        self.workers = workers
        self._memory: OrderedDict[str, dict[str, np.ndarray]] = OrderedDict()
        self._memory_lock = threading.Lock()
        self._pending: dict[str, asyncio.Future[None]] = {}
        self._tasks: set[asyncio.Task[None]] = set()
        self._pool: ProcessPoolExecutor | None = None
        self.solves_started = 0

    # -- the planner's SolveStore ---------------------------------------------------------

    def load(self, key: str) -> Mapping[str, np.ndarray] | None:
        with self._memory_lock:
            solution = self._memory.get(key)
            if solution is not None:
                self._memory.move_to_end(key)
                return solution
        return self.store.load(key)

    def save(self, key: str, solution: Mapping[str, np.ndarray]) -> None:
        self._remember(key, dict(solution))
        self.store.save(key, solution)

    def _remember(self, key: str, solution: dict[str, np.ndarray]) -> None:
        with self._memory_lock:
            self._memory[key] = solution
            self._memory.move_to_end(key)
            while len(self._memory) > MEMORY_KEEP:
                self._memory.popitem(last=False)

    # -- what the manager calls ------------------------------------------------------------

    @staticmethod
    def key_of(model: ModelConfig) -> str:
        from planner.point_based import solve_key
        from planner.problem import SearchProblem

        return solve_key(SearchProblem(model))

    def available(self, key: str, model: ModelConfig) -> bool:
        """In a thread: whether the vectors for `key` are at hand and fit the model (kept in
        memory then, so that the planner built next finds them even if the file goes)."""
        with self._memory_lock:
            if key in self._memory:
                self._memory.move_to_end(key)
                return True
        solution = self.store.load(key)
        if solution is None:
            return False
        from planner.point_based import PointBasedBound
        from planner.problem import SearchProblem

        try:
            PointBasedBound.from_solution(SearchProblem(model), solution)
        except ValueError as error:
            logger.warning("solved vectors %s do not fit the model (%s): solving again",
                           self.store.path(key), error)
            return False
        self._remember(key, solution)
        return True

    def solving(self, key: str) -> bool:
        return key in self._pending

    async def prepare(self, key: str, model: ModelConfig) -> None:
        """Solve `key` unless a solve of it is already under way; wait for it either way.
        `SolveFailed` with the reason when the worker fails."""
        future = self._pending.get(key)
        if future is None:
            future = asyncio.get_running_loop().create_future()
            self._pending[key] = future
            task = asyncio.create_task(self._solve(key, model, future), name=f"solve {key}")
            self._tasks.add(task)  # a reference, so that the task is not collected mid-solve
            task.add_done_callback(self._tasks.discard)
        await asyncio.shield(future)

    async def _solve(self, key: str, model: ModelConfig, future: asyncio.Future[None]) -> None:
        loop = asyncio.get_running_loop()
        try:
            self.solves_started += 1
            started = loop.time()
            try:
                solution = await asyncio.wrap_future(
                    self._executor().submit(solve_model, model.to_dict()))
            except BrokenProcessPool as error:
                self._pool = None  # the next solve gets a new worker
                raise SolveFailed(f"the solve worker died ({error})") from error
            except (ValueError, MemoryError) as error:
                raise SolveFailed(f"{type(error).__name__}: {error}") from error
            await asyncio.to_thread(self.save, key, solution)
            logger.info("solved vectors %s in %.1f s (worker process)", key,
                        loop.time() - started)
            future.set_result(None)
        except asyncio.CancelledError:
            future.cancel()
            raise
        except Exception as error:
            logger.error("solve %s failed: %s", key, error)
            future.set_exception(error if isinstance(error, SolveFailed)
                                 else SolveFailed(f"{type(error).__name__}: {error}"))
        finally:
            self._pending.pop(key, None)
            if future.done() and not future.cancelled():
                future.exception()  # retrieved: no "never retrieved" warning when nobody waits

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers,
                                             mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_worker_init,
                                             initargs=(os.getpid(),))
        return self._pool

    def close(self) -> None:
        """Stop the workers now: a solve under way is lost (it runs again when needed)."""
        for future in list(self._pending.values()):
            if not future.done():
                future.cancel()
        pool, self._pool = self._pool, None
        if pool is None:
            return
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            if process.is_alive():
                process.terminate()
        for process in processes:
            process.join(timeout=2.0)
