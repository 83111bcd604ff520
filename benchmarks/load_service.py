"""Load benchmark of the planner service: N drones flying at once over the websocket link.

Starts `uav-search serve` on 127.0.0.1 (or uses --url), creates N missions, and
flies each through a simulated world (planner.world.SearchWorld) over its own
drone link, mission after mission, until every drone has made --steps decisions
or --seconds have passed (whichever comes first: the run is bounded in count and
time). Each drone also drops its link once mid-mission, right after sending an
observation, and resends it on a new link, as a real agent would.

It prints decisions per second, the round trip (observation sent -> action
received) against the planning budget, the event loop's responsiveness
(/healthz while everyone plans), and checks the mission logs: no step lost or
doubled, every answer the drones got is the logged one.

    .venv/bin/python benchmarks/load_service.py --missions 20 --time-ms 50 --steps 40
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import websockets

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

from planner.config import ModelConfig  # noqa: E402
from planner.world import SearchWorld  # noqa: E402

TOKEN = "load-benchmark-operator-token"


@dataclass
class Drone:
    index: int
    round_trips_ms: list[float] = field(default_factory=list)
    answers: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # mission -> actions
    decisions: int = 0
    missions: int = 0
    reconnects: int = 0
    errors: list[str] = field(default_factory=list)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))
    return ordered[index]


async def fly(drone: Drone, http: httpx.AsyncClient, ws_url: str, args: argparse.Namespace,
              deadline: float) -> None:
    rng = random.Random(args.seed * 1000 + drone.index)
    model = {"variant": "paper", "n": args.n}
    planner = {"algorithm": args.algorithm, "time_ms": args.time_ms, "seed": drone.index}
    while drone.decisions < args.steps and time.monotonic() < deadline:
        created = await http.post("/api/v1/missions", json={
            "model": model, "planner": planner, "start": {"z": (args.n + 1) // 2}})
        created.raise_for_status()
        mission = created.json()
        drone.missions += 1
        world = SearchWorld(ModelConfig.from_dict(model), seed=rng.randrange(2**31),
                            start=mission["config"]["start"])
        link_url = f"{ws_url}/api/v1/missions/{mission['id']}/link?token={mission['token']}"
        answers = drone.answers.setdefault(mission["id"], [])
        observation: dict[str, Any] = world.start_observation()
        seq = 0
        drop_at = rng.randrange(1, 4) if drone.reconnects == 0 else -1
        ended = False
        while not ended:
            async with websockets.connect(link_url, max_size=2**20, open_timeout=30) as ws:
                hello = json.loads(await ws.recv())
                if hello["type"] != "hello" or hello["next_seq"] not in (seq, seq + 1):
                    drone.errors.append(f"bad hello {hello} at seq {seq}")
                while True:
                    sent = time.perf_counter()
                    await ws.send(json.dumps({"type": "observation", "seq": seq,
                                              "observation": observation}))
                    if seq == drop_at:
                        drop_at = -1
                        drone.reconnects += 1
                        break  # hang up before the answer; resend seq on a new link
                    frame = json.loads(await asyncio.wait_for(ws.recv(), timeout=120))
                    while frame["type"] == "status":  # the mission is preparing; as the agent
                        frame = json.loads(await asyncio.wait_for(ws.recv(), timeout=600))
                    if frame["type"] != "action" or frame["seq"] != seq:
                        drone.errors.append(f"unexpected frame {frame} for seq {seq}")
                        return
                    drone.round_trips_ms.append((time.perf_counter() - sent) * 1000.0)
                    answers.append(frame)
                    if frame["action"] is None:
                        ended = True
                        break
                    drone.decisions += 1
                    if drone.decisions >= args.steps or time.monotonic() >= deadline:
                        await http.post(f"/api/v1/missions/{mission['id']}/abort")
                        ended = True
                        break
                    observation, _reward, _done = world.step(frame["action"])
                    seq += 1


async def probe_health(http: httpx.AsyncClient, stop: asyncio.Event, samples: list[float]) -> None:
    while not stop.is_set():
        started = time.perf_counter()
        await http.get("/healthz")
        samples.append((time.perf_counter() - started) * 1000.0)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), timeout=0.1)


async def verify(http: httpx.AsyncClient, drones: list[Drone]) -> tuple[int, int, int]:
    """Compare every drone's answers with the mission log: (lost, doubled, mismatched)."""
    lost = doubled = mismatched = 0
    for drone in drones:
        for mission_id, answers in drone.answers.items():
            response = await http.get(f"/api/v1/missions/{mission_id}/log")
            steps = [json.loads(line) for line in response.text.splitlines()]
            steps = [s for s in steps if s["type"] == "step"]
            seqs = [s["seq"] for s in steps]
            doubled += len(seqs) - len(set(seqs))
            expected = list(range(len(answers)))
            lost += len(set(expected) - set(seqs))
            by_seq = {s["seq"]: s for s in steps}
            for answer in answers:
                logged = by_seq.get(answer["seq"])
                if logged is None or logged["action_name"] != answer["action"]:
                    mismatched += 1
    return lost, doubled, mismatched


async def prepare_model(http: httpx.AsyncClient, args: argparse.Namespace) -> None:
    """Create one mission of the benchmark's model and wait while it is `preparing` (its
    offline vectors solving), so that the drones' round trips are the steady ones."""
    created = await http.post("/api/v1/missions", json={
        "model": {"variant": "paper", "n": args.n},
        "planner": {"algorithm": args.algorithm, "time_ms": args.time_ms, "seed": 0}})
    created.raise_for_status()
    mission = created.json()
    deadline = time.monotonic() + 600
    while mission["state"] == "preparing" and time.monotonic() < deadline:
        await asyncio.sleep(0.2)
        mission = (await http.get(f"/api/v1/missions/{mission['id']}")).json()
    await http.post(f"/api/v1/missions/{mission['id']}/abort")


async def run(args: argparse.Namespace, url: str) -> dict[str, Any]:
    load_before = round(os.getloadavg()[0], 2)
    headers = {"Authorization": f"Bearer {TOKEN if args.url is None else args.token}"}
    ws_url = url.replace("http://", "ws://")
    drones = [Drone(i) for i in range(args.missions)]
    health: list[float] = []
    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=120) as http:
        await prepare_model(http, args)
        stop = asyncio.Event()
        started = time.monotonic()
        deadline = started + args.seconds
        async with asyncio.TaskGroup() as group:
            prober = group.create_task(probe_health(http, stop, health))
            async with asyncio.TaskGroup() as flights:
                for drone in drones:
                    flights.create_task(fly(drone, http, ws_url, args, deadline))
            elapsed = time.monotonic() - started
            stop.set()
            await prober
        lost, doubled, mismatched = await verify(http, drones)
        metrics = (await http.get("/metrics")).text
    trips = [t for d in drones for t in d.round_trips_ms]
    planned = [a["stats"]["elapsed_ms"] for d in drones for answers in d.answers.values()
               for a in answers if a["action"] is not None and "elapsed_ms" in a["stats"]]
    decisions = sum(d.decisions for d in drones)
    cores = os.cpu_count() or 1
    bound = args.time_ms * (args.missions / cores) + 50.0
    return {
        "missions_at_once": args.missions, "cores": cores, "load_average_before": load_before, "budget_ms": args.time_ms,
        "algorithm": args.algorithm, "seconds": round(elapsed, 2), "decisions": decisions,
        "decisions_per_s": round(decisions / elapsed, 1),
        "round_trip_ms": {"p50": round(percentile(trips, 50), 1),
                          "p99": round(percentile(trips, 99), 1),
                          "max": round(max(trips, default=float("nan")), 1),
                          "mean": round(statistics.fmean(trips), 1) if trips else None},
        "planner_ms_mean": round(statistics.fmean(planned), 1) if planned else None,
        "bound_ms": round(bound, 1), "p99_within_bound": percentile(trips, 99) <= bound,
        "healthz_ms": {"p50": round(percentile(health, 50), 1),
                       "p99": round(percentile(health, 99), 1), "samples": len(health)},
        "fewest_decisions_of_a_drone": min(d.decisions for d in drones),
        "missions_flown": sum(d.missions for d in drones),
        "reconnects": sum(d.reconnects for d in drones),
        "steps_lost": lost, "steps_doubled": doubled, "answers_not_in_log": mismatched,
        "errors": [e for d in drones for e in d.errors][:10],
        "simulations_per_decision_mean": _mean_simulations(metrics),
    }


def _mean_simulations(metrics: str) -> float | None:
    total = count = 0.0
    for line in metrics.splitlines():
        if line.startswith("uav_search_simulations_per_decision_sum"):
            total += float(line.rsplit(" ", 1)[1])
        elif line.startswith("uav_search_simulations_per_decision_count"):
            count += float(line.rsplit(" ", 1)[1])
    return round(total / count, 1) if count else None


def start_service(folder: Path, threads: int | None) -> tuple[subprocess.Popen[bytes], str]:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("UAV_SEARCH_")}
    env["UAV_SEARCH_TOKEN"] = TOKEN
    env["UAV_SEARCH_MAX_ACTIVE_MISSIONS"] = "1000"
    if threads is not None:
        env["UAV_SEARCH_PLANNING_THREADS"] = str(threads)
    with (folder / "service.log").open("wb") as log:  # the child keeps its own descriptor
        process = subprocess.Popen(
            [sys.executable, "-m", "uav_search", "serve", "--host", "127.0.0.1", "--port",
             str(port), "--db", str(folder / "missions.sqlite3"), "--log-level", "warning"],
            cwd=REPO_ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit(f"the service exited: see {folder / 'service.log'}")
        try:
            if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                return process, url
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    process.kill()
    raise SystemExit("the service did not get ready in 180 s")


def run_against_service(args: argparse.Namespace, run: Any, prefix: str,
                        threads: int | None = None) -> dict[str, Any]:
    """`run(args, url)` against `args.url`, or a service started for it in a temporary
    folder and stopped after."""
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        process = None
        url = args.url
        if url is None:
            process, url = start_service(Path(tmp), threads)
        try:
            return asyncio.run(run(args, url))
        finally:
            if process is not None:
                process.terminate()
                process.wait(timeout=30)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--missions", type=int, default=20, help="drones flying at once")
    parser.add_argument("--time-ms", type=float, default=50.0, help="planning budget per decision")
    parser.add_argument("--steps", type=int, default=40, help="decisions per drone")
    parser.add_argument("--seconds", type=float, default=120.0, help="time cap of the run")
    parser.add_argument("--algorithm", default="pomcp", choices=("pomcp", "heuristic", "random"))
    parser.add_argument("--n", type=int, default=7, help="grid size (paper variant)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--threads", type=int, default=None,
                        help="UAV_SEARCH_PLANNING_THREADS of the started service")
    parser.add_argument("--url", default=None, help="use a running service (loopback only)")
    parser.add_argument("--token", default=os.environ.get("UAV_SEARCH_TOKEN"),
                        help="operator token of --url")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON only")
    args = parser.parse_args(argv)
    if args.missions < 1 or args.steps < 1 or args.seconds <= 0:
        parser.error("--missions, --steps and --seconds must be positive")
    if args.url is not None and not args.url.startswith(("http://127.0.0.1", "http://localhost")):
        parser.error("--url: loopback only")
    result = run_against_service(args, run, "uav-load-", args.threads)
    if args.json:
        print(json.dumps(result))
    else:
        rt, hz = result["round_trip_ms"], result["healthz_ms"]
        budget = (f"{result['budget_ms']:g} ms per decision" if args.algorithm == "pomcp"
                  else "no search budget")
        print(f"{result['missions_at_once']} drones at once, {result['algorithm']} {budget}, "
              f"{result['cores']} cores, {result['seconds']} s, load average before "
              f"{result['load_average_before']}")
        print(f"  decisions          {result['decisions']} ({result['decisions_per_s']}/s), "
              f"fewest by one drone {result['fewest_decisions_of_a_drone']}, "
              f"simulations/decision {result['simulations_per_decision_mean']}, "
              f"planner time/decision {result['planner_ms_mean']} ms")
        print(f"  round trip         p50 {rt['p50']} ms, p99 {rt['p99']} ms, max {rt['max']} ms "
              f"(bound {result['bound_ms']} ms: {'ok' if result['p99_within_bound'] else 'OVER'})")
        print(f"  /healthz meanwhile p50 {hz['p50']} ms, p99 {hz['p99']} ms ({hz['samples']} probes)")
        print(f"  missions {result['missions_flown']}, reconnects {result['reconnects']}, "
              f"steps lost {result['steps_lost']}, doubled {result['steps_doubled']}, "
              f"answers not in the log {result['answers_not_in_log']}")
        for error in result["errors"]:
            print(f"  error: {error}")
    clean = not (result["steps_lost"] or result["steps_doubled"] or result["answers_not_in_log"]
                 or result["errors"])
    return 0 if clean and result["fewest_decisions_of_a_drone"] > 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
