"""Team benchmark of the planner service: one team mission, its k drones stepping at once.

Starts `uav-search serve` on 127.0.0.1 (or uses --url), creates a field team mission (n x n,
`levels`, `drones` stacked at the centre), and lets every drone report at its own pace over
its own steps route with its own token, each as soon as its last decision is answered
(asynchronous, as real drones answer), until each drone has made --steps decisions, the
target is found, or --seconds have passed (bounded in count and time). A move lands where
it was commanded; a look sees nothing unless its footprint holds the fixed target.

It prints the round trip (report sent -> decision back) and the planner's own time per
decision, and checks the log: every drone's steps are there once, in its order, and no two
drones ever reported one cell and level at once.

    .venv/bin/python benchmarks/team_service.py --drones 4 --n 41 --levels 6 --steps 60
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import httpx

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

from planner.config import ACTION_NAMES, MAX_DRONES  # noqa: E402
from planner.team import intended_cell  # noqa: E402

_spec = importlib.util.spec_from_file_location("load_service", Path(__file__).with_name(
    "load_service.py"))
assert _spec is not None and _spec.loader is not None
load_service = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("load_service", load_service)  # its dataclasses look it up
_spec.loader.exec_module(load_service)


async def fly_drone(http: httpx.AsyncClient, mission_id: str, drone: int, token: str,
                    start: tuple[int, int, int], target: tuple[int, int], args: argparse.Namespace,
                    deadline: float, trips: list[float], planned: list[float],
                    reports: list[tuple[int, tuple[int, int, int]]], ended: asyncio.Event) -> int:
    """One drone's reports until its steps, the mission's end or the deadline; its decisions."""
    cell, action, seq = start, None, 0
    while seq < args.steps and time.monotonic() < deadline and not ended.is_set():
        observation: dict[str, Any]
        if action is not None:
            cell = intended_cell(args.n, args.levels, cell, ACTION_NAMES.index(action))
        x, y, z = cell
        if z == 1 and (x, y) == target:
            observation = {"found": True, "x": x, "y": y, "z": 1}
        else:
            observation = {"x": x, "y": y, "z": z}
            if action == "look":
                observation["detection"] = abs(x - target[0]) <= z - 1 and abs(y - target[1]) <= z - 1
        began = time.perf_counter()
        response = await http.post(f"/api/v1/missions/{mission_id}/drones/{drone}/steps",
                                   json={"seq": seq, "observation": observation},
                                   headers={"Authorization": f"Bearer {token}"})
        if response.status_code == 409:  # another drone ended the mission
            ended.set()
            break
        response.raise_for_status()
        trips.append((time.perf_counter() - began) * 1000.0)
        reports.append((drone, cell))
        decision = response.json()
        seq += 1
        action = decision["action"]
        if action is None:
            if decision["state"] != "flying":
                ended.set()
            break
        if "elapsed_ms" in decision["stats"]:
            planned.append(float(decision["stats"]["elapsed_ms"]))
    return seq


async def run(args: argparse.Namespace, url: str) -> dict[str, Any]:
    load_before = round(os.getloadavg()[0], 2)
    headers = {"Authorization": f"Bearer {load_service.TOKEN if args.url is None else args.token}"}
    body = {"model": {"variant": "field", "n": args.n, "levels": args.levels, "p_move": 1.0,
                      "obs_accuracy": 0.9, "max_steps": max(args.steps + 1, 2)},
            "planner": {"algorithm": "team-search", "time_ms": args.time_ms, "seed": args.seed},
            "team": {"drones": args.drones}}
    target = (args.n - 2, 1)
    trips: list[float] = []
    planned: list[float] = []
    reports: list[tuple[int, tuple[int, int, int]]] = []
    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=120) as http:
        created = (await http.post("/api/v1/missions", json=body))
        created.raise_for_status()
        mission = created.json()
        starts = [(s["x"], s["y"], s["z"]) for s in mission["config"]["team"]["starts"]]
        ended = asyncio.Event()
        started = time.monotonic()
        deadline = started + args.seconds
        counts = await asyncio.gather(*(
            fly_drone(http, mission["id"], i, mission["tokens"][i], starts[i], target, args,
                      deadline, trips, planned, reports, ended) for i in range(args.drones)))
        elapsed = time.monotonic() - started
        log = (await http.get(f"/api/v1/missions/{mission['id']}/log")).text
    steps = [json.loads(line) for line in log.splitlines() if line.strip()]
    steps = [s for s in steps if s.get("type") == "step"]
    by_drone = {i: [s["seq"] for s in steps if (s.get("drone") or 0) == i] for i in range(args.drones)}
    in_order = all(seqs == list(range(len(seqs))) for seqs in by_drone.values())
    logged_all = all(len(by_drone[i]) == counts[i] for i in range(args.drones))
    # Each drone's last report at every moment: never two drones in one cell and level.
    latest: dict[int, tuple[int, int, int]] = {}
    shared = 0
    for drone, cell in reports:
        latest[drone] = cell
        shared += len(set(latest.values())) != len(latest)
    return {
        "drones": args.drones, "n": args.n, "levels": args.levels, "budget_ms": args.time_ms,
        "cores": os.cpu_count() or 1, "load_average_before": load_before,
        "seconds": round(elapsed, 2), "decisions": sum(counts), "per_drone": counts,
        "state": "found" if ended.is_set() else "flying",
        "round_trip_ms": {"p50": round(load_service.percentile(trips, 50), 1),
                          "p90": round(load_service.percentile(trips, 90), 1),
                          "p99": round(load_service.percentile(trips, 99), 1)},
        "planner_ms_median": round(statistics.median(planned), 1) if planned else None,
        "logged_in_order": in_order, "logged_every_step": logged_all,
        "moments_two_drones_shared_a_cell": shared,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--drones", type=int, default=2, help=f"1 to {MAX_DRONES}")
    parser.add_argument("--n", type=int, default=41, help="field size")
    parser.add_argument("--levels", type=int, default=6)
    parser.add_argument("--time-ms", type=float, default=100.0, help="planning budget per decision")
    parser.add_argument("--steps", type=int, default=60, help="decisions per drone")
    parser.add_argument("--seconds", type=float, default=120.0, help="time cap of the run")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--url", default=None, help="use a running service (loopback only)")
    parser.add_argument("--token", default=os.environ.get("UAV_SEARCH_TOKEN"),
                        help="operator token of --url")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON only")
    args = parser.parse_args(argv)
    if not 1 <= args.drones <= MAX_DRONES:
        parser.error(f"--drones: {args.drones} is outside [1, {MAX_DRONES}]")
    if args.steps < 1 or args.seconds <= 0 or args.levels < args.drones or args.n < 3:
        parser.error("--steps and --seconds must be positive, --n at least 3, and --levels "
                     "at least --drones (the drones start stacked)")
    if args.url is not None and not args.url.startswith(("http://127.0.0.1", "http://localhost")):
        parser.error("--url: loopback only")
    result = load_service.run_against_service(args, run, "uav-team-")
    if args.json:
        print(json.dumps(result))
    else:
        rt = result["round_trip_ms"]
        print(f"{result['drones']} drones, {result['n']}x{result['n']} with {result['levels']} "
              f"levels, team-search at {result['budget_ms']:g} ms, {result['cores']} cores, "
              f"load average before {result['load_average_before']}")
        print(f"  decisions   {result['decisions']} in {result['seconds']} s {result['per_drone']}, "
              f"mission {result['state']}")
        print(f"  round trip  p50 {rt['p50']} ms, p90 {rt['p90']} ms, p99 {rt['p99']} ms; "
              f"planner p50 {result['planner_ms_median']} ms")
        print(f"  log         every step {result['logged_every_step']}, in order "
              f"{result['logged_in_order']}; moments two drones shared a cell "
              f"{result['moments_two_drones_shared_a_cell']}")
    clean = result["logged_in_order"] and result["logged_every_step"] \
        and result["moments_two_drones_shared_a_cell"] == 0
    return 0 if clean else 1


if __name__ == "__main__":
    raise SystemExit(main())
