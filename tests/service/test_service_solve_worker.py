"""A service killed outright leaves no solve worker behind: the worker sees its parent gone
and ends (`service.solves`), instead of waiting on its task pipe for ever with the memory of
a solve."""

from __future__ import annotations

import os
import time
from pathlib import Path

from service_helpers import create
from waits import WORK_TIMEOUT_S

# A worker checks its parent every second (service.solves.PARENT_CHECK_S): this leaves
# ample room on a loaded machine and still fails in seconds, not at pytest's timeout.
GONE_WITHIN_S = 15.0


def children_of(pid: int) -> list[int]:
    """The live processes whose parent is `pid` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # gone meanwhile
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(entry.name))
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_sigkilled_service_leaves_no_solve_worker(make_service) -> None:
    service = make_service().start()
    assert service.process is not None
    with service.client() as api:
        # A paper model nobody has solved: its vectors solve in a worker process.
        body = {"model": {"variant": "paper", "n": 7, "p_move": 0.81, "obs_accuracy": 0.79},
                "planner": {"algorithm": "pomcp", "simulations": 100, "seed": 2},
                "start": {"z": 4}}
        created = create(api, body)
        assert created["state"] == "preparing", created["state"]
        deadline = time.monotonic() + WORK_TIMEOUT_S
        workers: list[int] = []
        while not workers and time.monotonic() < deadline:
            # The pool's worker and, with it, multiprocessing's resource tracker.
            workers = [pid for pid in children_of(service.process.pid)
                       if b"multiprocessing" in Path(f"/proc/{pid}/cmdline").read_bytes()
                       and b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()]
            time.sleep(0.1)
        assert workers, "no solve worker started"
    service.kill()
    deadline = time.monotonic() + GONE_WITHIN_S
    while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [pid for pid in workers if alive(pid)]
    for pid in left:  # not to leak it into the rest of the run when the check fails
        os.kill(pid, 9)
    assert not left, f"solve workers {left} outlived their service by {GONE_WITHIN_S:.0f} s"
