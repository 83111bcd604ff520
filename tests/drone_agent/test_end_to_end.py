"""The agent against the real service (`uav-search serve` on 127.0.0.1), PX4-free.

Whole missions until found, a link that keeps being cut (no step lost or
doubled), the operator's abort, and the `agent` and `demo` commands.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("numba")

from agent_fakes import fast_config, make_vehicle, wait_for  # noqa: E402

from drone_agent.agent import Agent  # noqa: E402
from drone_agent.detectors import SimulatedDetector  # noqa: E402
from drone_agent.link import LinkClient  # noqa: E402
from drone_agent.runner import MissionSpec  # noqa: E402
from simulation.demo import (  # noqa: E402
    DemoOptions,  # noqa: E402
    ServiceProcess,
    free_port,
    mission_body,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

OPERATOR_TOKEN = "agent-tests-operator-token-0123"


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    db = tmp_path_factory.mktemp("agent-e2e") / "missions.sqlite3"
    process = ServiceProcess(free_port(), OPERATOR_TOKEN, db)
    try:
        process.wait_ready(600.0)
        yield process
    finally:
        process.stop()


def create_mission(service, **options) -> tuple[dict, MissionSpec]:
    body = mission_body(DemoOptions(**{"n": 5, "simulations": 500, "max_steps": 200, **options}))
    status, created = service.request("POST", "/api/v1/missions", body)
    assert status == 201, created
    return created, MissionSpec.from_config(body)


def make_real_agent(service, created, spec, target, *, vehicle=None, service_url=None, **config) -> Agent:
    return Agent(
        vehicle=vehicle or make_vehicle(spec.grid, spec.p_move, seed=5),
        detector=SimulatedDetector(target, spec.obs_accuracy, seed=6),
        link=LinkClient(service_url or service.url, created["id"], created["token"], backoff_initial_s=0.05,
                        backoff_max_s=0.2, resend_interval_s=0.5),
        grid=spec.grid,
        start=spec.start,
        config=fast_config(**{"answer_timeout_s": 5.0, "link_lost_s": 20.0, **config}),
    )


def normalised(observation: dict) -> tuple:
    return tuple(observation.get(k) for k in ("x", "y", "z", "detection")) + (bool(observation.get("found")),)


def assert_agent_and_service_agree(service, mission_id, result):
    status, mission = service.request("GET", f"/api/v1/missions/{mission_id}")
    assert status == 200
    history = mission["history"]
    assert [step["seq"] for step in history] == list(range(len(history)))  # none lost, none doubled
    assert len(history) == len(result.steps)
    for step, record in zip(history, result.steps, strict=True):
        assert step["seq"] == record.seq
        assert step["action"] == record.action
        assert normalised(step["observation"]) == normalised(record.observation)
    return mission


def test_whole_mission_against_the_real_service_until_found(service):
    created, spec = create_mission(service, seed=2)
    target = (1, 3)

    async def main():
        vehicle = make_vehicle(spec.grid, spec.p_move, seed=5)
        agent = make_real_agent(service, created, spec, target, vehicle=vehicle)
        async with vehicle:
            return await agent.run(), vehicle

    result, vehicle = asyncio.run(main())
    assert result.outcome == "found", result.reason
    assert result.target is not None and (result.target.cell.x, result.target.cell.y) == target
    assert vehicle.mode == "hold"
    mission = assert_agent_and_service_agree(service, created["id"], result)
    assert mission["state"] == "found"
    assert mission["telemetry"], "the agent's telemetry reached the service"


class CuttingProxy:
    """A TCP proxy on 127.0.0.1 that cuts every connection through it every `period_s`."""

    def __init__(self, upstream_port: int, period_s: float) -> None:
        self.upstream_port = upstream_port
        self.period_s = period_s
        self.cuts = 0
        self._writers: set[asyncio.StreamWriter] = set()
        self.port = 0

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        with contextlib.suppress(ConnectionError, OSError):
            while data := await reader.read(65536):
                writer.write(data)
                await writer.drain()
        writer.close()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream_port)
        self._writers |= {writer, up_writer}
        try:
            async with asyncio.TaskGroup() as group:
                group.create_task(self._pipe(reader, up_writer))
                group.create_task(self._pipe(up_reader, writer))
        finally:
            self._writers -= {writer, up_writer}

    async def cut_forever(self) -> None:
        while True:
            await asyncio.sleep(self.period_s)
            if self._writers:
                self.cuts += 1
            for writer in list(self._writers):
                writer.transport.abort()

    async def serve(self) -> asyncio.Server:
        server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        self.port = server.sockets[0].getsockname()[1]
        return server


def test_a_link_cut_again_and_again_loses_and_doubles_no_step(service):
    created, spec = create_mission(service, seed=4)
    target = (4, 0)

    async def main():
        proxy = CuttingProxy(service.port, period_s=0.25)
        server = await proxy.serve()
        async with server, asyncio.TaskGroup() as group:
            cutter = group.create_task(proxy.cut_forever())
            vehicle = make_vehicle(spec.grid, spec.p_move, seed=5, speed_m_s=100.0)
            agent = make_real_agent(service, created, spec, target, vehicle=vehicle,
                                    service_url=f"http://127.0.0.1:{proxy.port}")
            async with vehicle:
                result = await agent.run()
            cutter.cancel()
            return result, agent, proxy

    result, agent, proxy = asyncio.run(main())
    assert result.outcome == "found", result.reason
    assert proxy.cuts >= 3 and agent.link.connects >= 3
    mission = assert_agent_and_service_agree(service, created["id"], result)
    assert mission["state"] == "found"


def test_operator_abort_through_the_service_returns_the_drone(service):
    created, spec = create_mission(service, seed=5)

    async def main():
        vehicle = make_vehicle(spec.grid, spec.p_move, seed=5, speed_m_s=30.0)  # slow: still flying
        agent = make_real_agent(service, created, spec, (0, 0), vehicle=vehicle, settle_timeout_s=20.0)
        async with vehicle:
            task = asyncio.create_task(agent.run())
            await wait_for(lambda: len(agent.result.steps) >= 2, timeout_s=30)
            status, _ = await asyncio.to_thread(service.request, "POST", f"/api/v1/missions/{created['id']}/abort")
            assert status == 200
            return await task, vehicle

    result, vehicle = asyncio.run(main())
    assert result.outcome == "aborted"
    assert result.end_action == "return"
    assert "return_to_launch" in vehicle.commands


def test_the_agent_command_flies_a_mission_from_its_config_file(service, tmp_path):
    created, spec = create_mission(service, seed=7)
    body = mission_body(DemoOptions(n=5, simulations=500, max_steps=200, seed=7))
    mission_file = tmp_path / "mission.json"
    mission_file.write_text(json.dumps(body))
    config_file = tmp_path / "agent.toml"
    config_file.write_text(
        f'service = "{service.url}"\nmission = "{created["id"]}"\ntoken = "{created["token"]}"\n'
        f'vehicle = "sim"\ndetector = "sim:2,4"\nseed = 3\nmission_config = "{mission_file}"\n'
        f'journal = "{tmp_path / "journal.jsonl"}"\n'
        "[agent]\nsettle_still_s = 0.1\non_found = \"land\"\n"
    )
    completed = subprocess.run(
        [sys.executable, "-m", "uav_search", "agent", "--config", str(config_file), "--log-level", "warning"],
        capture_output=True, text=True, timeout=300,
    )
    assert completed.returncode == 0, completed.stderr
    assert "found" in completed.stderr and "end action land" in completed.stderr
    status, mission = service.request("GET", f"/api/v1/missions/{created['id']}")
    assert mission["state"] == "found"
    from drone_agent.agent import StepJournal

    journaled = StepJournal(tmp_path / "journal.jsonl").load()
    history = mission["history"]
    assert sorted(journaled) == [step["seq"] for step in history]
    for step in history[:-1]:  # each decision journaled before it was flown
        assert journaled[step["seq"]]["action"] == step["action"]


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["agent"], "missing --service, --mission, --token"),
        (["agent", "--service", "http://127.0.0.1:9", "--mission", "m", "--token", "t"], "--mission-config"),
        (["agent", "--config", "/nonexistent/agent.toml"], "cannot read"),
        (["demo", "--target", "9,9"], "outside the 7x7 field"),
        (["demo", "--target", "north"], "expected X,Y"),
    ],
)
def test_commands_refuse_bad_input_with_a_clear_message(arguments, message, monkeypatch):
    monkeypatch.delenv("UAV_SEARCH_TOKEN", raising=False)
    monkeypatch.delenv("UAV_SEARCH_MISSION_TOKEN", raising=False)
    completed = subprocess.run([sys.executable, "-m", "uav_search", *arguments],
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2
    assert message in completed.stderr


def test_demo_finds_the_target_and_repeats_with_the_same_seed():
    def fly() -> list[str]:
        completed = subprocess.run(
            [sys.executable, "-m", "uav_search", "demo", "--target", "1,5", "--seed", "3", "--fast",
             "--simulations", "1000"],
            capture_output=True, text=True, timeout=600, cwd=Path(__file__).parents[2],
        )
        assert completed.returncode == 0, completed.stdout + completed.stderr
        lines = completed.stdout.splitlines()
        assert any(line.startswith("operator page: http://127.0.0.1:") and "?token=" in line for line in lines)
        assert any(line.startswith("found the target under cell x=1 y=5") for line in lines)
        return [line for line in lines if line.startswith("step ")]

    first = fly()
    assert len(first) >= 3
    assert first == fly()


def test_an_agent_restarted_mid_mission_takes_over_from_its_journal(service, tmp_path):
    from drone_agent.agent import StepJournal

    created, spec = create_mission(service, seed=9)
    target = (0, 4)
    journal = StepJournal(tmp_path / "journal.jsonl")

    async def main():
        vehicle = make_vehicle(spec.grid, spec.p_move, seed=5, speed_m_s=60.0)
        async with vehicle:
            first = make_real_agent(service, created, spec, target, vehicle=vehicle)
            first.journal = journal
            task = asyncio.create_task(first.run())
            await wait_for(lambda: len(first.result.steps) >= 3, timeout_s=60)
            task.cancel()  # the agent dies; the vehicle is left holding in the air
            with contextlib.suppress(asyncio.CancelledError):
                await task
            assert vehicle.mode == "hold" and vehicle.status().in_air
            second = make_real_agent(service, created, spec, target, vehicle=vehicle)
            second.journal = journal
            return first.result, await second.run()

    before, after = asyncio.run(main())
    assert after.outcome == "found", after.reason
    assert after.steps[0].seq >= 3
    status, mission = service.request("GET", f"/api/v1/missions/{created['id']}")
    history = mission["history"]
    assert mission["state"] == "found"
    assert [step["seq"] for step in history] == list(range(len(history)))
    # every decision the service made was answered once, by one agent or the other
    flown = {r.seq: r for r in before.steps} | {r.seq: r for r in after.steps}
    assert sorted(flown) == [step["seq"] for step in history]
    for step in history:
        assert normalised(step["observation"]) == normalised(flown[step["seq"]].observation)


def test_demo_through_mavsdk_and_the_px4_fake_finds_the_target():
    pytest.importorskip("mavsdk")
    pytest.importorskip("pymavlink")
    completed = subprocess.run(
        [sys.executable, "-m", "uav_search", "demo", "--mavlink", "--target", "1,5", "--seed", "3",
         "--fast", "--simulations", "1000"],
        capture_output=True, text=True, timeout=600, cwd=Path(__file__).parents[2],
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    assert "flying through MAVSDK against the PX4-like fake at udpin://127.0.0.1:" in completed.stdout
    assert "found the target under cell x=1 y=5" in completed.stdout


def _team_demo(*extra: str) -> list[str]:
    completed = subprocess.run(
        [sys.executable, "-m", "uav_search", "demo", "--drones", "2", "--target", "1,5", "--seed", "3", "--fast",
         "--simulations", "1000", *extra],
        capture_output=True, text=True, timeout=600, cwd=Path(__file__).parents[2],
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    return completed.stdout.splitlines()


def test_team_demo_flies_two_drones_at_once_to_the_target():
    lines = _team_demo()
    assert any(line.startswith("operator page: http://127.0.0.1:") for line in lines)
    assert any("2 drones (drone 0 at {'x': 3, 'y': 3, 'z': 7}, drone 1 at {'x': 3, 'y': 3, 'z': 6})" in line
               for line in lines), lines
    found = [line for line in lines if line.startswith("found the target under cell x=1 y=5 by drone ")]
    assert len(found) == 1, lines
    # both drones flew the mission, each its own steps from seq 0
    for drone in (0, 1):
        steps = [line for line in lines if line.startswith(f"drone {drone} step ")]
        assert steps and steps[0].startswith(f"drone {drone} step   0  at x=3 y=3 z={7 - drone}"), lines
    summary = [line for line in lines if line.startswith("drone 0: ")]
    assert len(summary) == 1 and "; drone 1: " in summary[0], lines
    assert any(line.startswith("moves held by the vehicles' collision avoidance: ") for line in lines)


def test_team_demo_through_mavsdk_gives_each_drone_its_own_px4_fake():
    pytest.importorskip("mavsdk")
    pytest.importorskip("pymavlink")
    lines = _team_demo("--mavlink")
    addresses = [line.rsplit(" ", 1)[-1] for line in lines
                 if "flying through MAVSDK against the PX4-like fake at udpin://127.0.0.1:" in line]
    assert len(addresses) == 2 and addresses[0] != addresses[1], lines
    assert any(line.startswith("found the target under cell x=1 y=5 by drone ") for line in lines), lines


def test_two_agents_fly_one_team_mission_and_no_two_drones_ever_share_a_cell(service):
    from simulation.airspace import Airspace

    body = mission_body(DemoOptions(n=5, simulations=500, max_steps=200, seed=4, drones=2))
    status, created = service.request("POST", "/api/v1/missions", body)
    assert status == 201, created
    assert len(created["tokens"]) == 2 and created["token"] == created["tokens"][0]
    # each agent reads its own start from the mission's config as the service shows it
    specs = [MissionSpec.from_config(created["config"], drone=i) for i in range(2)]
    assert [spec.start for spec in specs] == [MissionSpec.from_config(body, drone=i).start for i in range(2)]
    target = (0, 4)
    airspace = Airspace(specs[0].grid)

    async def main():
        vehicles = [make_vehicle(spec.grid, spec.p_move, seed=5 + i) for i, spec in enumerate(specs)]
        for i, vehicle in enumerate(vehicles):
            vehicle.noise.avoidance = airspace.member(i, lambda vehicle=vehicle: vehicle.position)
        agents = [Agent(vehicle=vehicles[i], detector=SimulatedDetector(target, spec.obs_accuracy, seed=6 + i),
                        link=LinkClient(service.url, created["id"], created["tokens"][i], drone=i,
                                        backoff_initial_s=0.05, backoff_max_s=0.2, resend_interval_s=0.5),
                        grid=spec.grid, start=spec.start,
                        config=fast_config(answer_timeout_s=5.0, link_lost_s=20.0, settle_timeout_s=2.0))
                  for i, spec in enumerate(specs)]
        async with vehicles[0], vehicles[1]:
            return await asyncio.gather(*(agent.run() for agent in agents))

    results = asyncio.run(main())
    finders = [i for i, r in enumerate(results) if r.target is not None]
    assert len(finders) == 1, [(r.outcome, r.reason) for r in results]
    assert (results[finders[0]].target.cell.x, results[finders[0]].target.cell.y) == target
    assert all(r.outcome == "found" for r in results), [(r.outcome, r.reason) for r in results]
    status, mission = service.request("GET", f"/api/v1/missions/{created['id']}")
    assert status == 200 and mission["state"] == "found" and mission["drones"] == 2
    history = mission["history"]
    for drone, result in enumerate(results):
        mine = [step for step in history if step["drone"] == drone]
        assert [step["seq"] for step in mine] == list(range(len(mine)))
        flown = result.steps
        if drone not in finders:
            # its last report came after the find: answered `done`, not logged
            assert flown[-1].action is None and flown[-1].seq == len(mine), flown[-1]
            flown = flown[:-1]
        assert [r.seq for r in flown] == [step["seq"] for step in mine]
        for step, record in zip(mine, flown, strict=True):
            assert step["action"] == record.action
            assert normalised(step["observation"]) == normalised(record.observation)
    # the steps in arrival order: after each, every drone's last reported cell differs
    cells: dict[int, tuple] = {}
    for step in history:
        observation = step["observation"]
        if not observation.get("found"):
            cells[step["drone"]] = (observation["x"], observation["y"], observation["z"])
        assert len(set(cells.values())) == len(cells), (step, cells)


def test_one_agent_command_per_drone_flies_a_team_mission_from_the_service_s_config(service, tmp_path):
    # p_move 1: two agents in two processes share no airspace, and noise could bring them together
    body = mission_body(DemoOptions(n=5, simulations=500, max_steps=200, seed=8, p_move=1.0, drones=2))
    status, created = service.request("POST", "/api/v1/missions", body)
    assert status == 201, created
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state"), "XDG_RUNTIME_DIR": str(tmp_path / "run"),
           "UAV_SEARCH_TOKEN": OPERATOR_TOKEN}
    env.pop("UAV_SEARCH_MISSION_TOKEN", None)
    agents = []
    for drone in (0, 1):
        config_file = tmp_path / f"agent-{drone}.toml"
        config_file.write_text("[agent]\nsettle_still_s = 0.1\npoll_s = 0.05\n")
        agents.append(subprocess.Popen(
            [sys.executable, "-m", "uav_search", "agent", "--config", str(config_file), "--service", service.url,
             "--mission", created["id"], "--drone", str(drone), "--token", created["tokens"][drone],
             "--vehicle", "sim", "--detector", "sim:4,0", "--seed", str(3 + drone), "--log-level", "warning"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        ))
    outputs = [agent.communicate(timeout=300) for agent in agents]
    assert [agent.returncode for agent in agents] == [0, 0], outputs
    summaries = [err.strip().splitlines()[-1] for _, err in outputs]
    assert all(s.startswith("uav-search agent: found: ") for s in summaries), summaries
    assert sum("; target " in s for s in summaries) == 1, summaries  # one drone found it, the other was told
    status, mission = service.request("GET", f"/api/v1/missions/{created['id']}")
    assert mission["state"] == "found"
    from drone_agent.agent import StepJournal

    for drone in (0, 1):
        journal = StepJournal(tmp_path / "state" / "uav-search" / f"agent-{created['id']}-drone{drone}.jsonl")
        logged = [step for step in mission["history"] if step["drone"] == drone]
        assert logged and sorted(journal.load())[:len(logged)] == [step["seq"] for step in logged]
