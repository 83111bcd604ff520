"""File-driven and camera detectors; the link client's rules; the agent's install footprint."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from agent_fakes import FakeLink, scripted

from drone_agent.agent import AgentConfig
from drone_agent.detectors import CameraDetector, DetectorError, FileDetector
from drone_agent.grid import Cell
from drone_agent.link import LinkClient, LinkRejected, link_url

HERE = Cell(1, 2, 3)


def test_file_detector_reads_one_detection_per_look_in_order(tmp_path):
    path = tmp_path / "detections.txt"
    path.write_text("# the article's flight\ntrue\n0\n\n{\"detection\": false}\nyes\n")
    detector = FileDetector(path)

    async def looks():
        return [await detector.detect(HERE) for _ in range(4)]

    assert asyncio.run(looks()) == [True, False, False, True]
    with pytest.raises(DetectorError, match="run out"):
        asyncio.run(detector.detect(HERE))


def test_file_detector_per_cell_lines_answer_for_their_cell(tmp_path):
    path = tmp_path / "detections.jsonl"
    lines = [{"x": 1, "y": 2, "z": 3, "detection": True}, {"x": 0, "y": 0, "z": 2, "detection": False}]
    path.write_text("\n".join(json.dumps(line) for line in lines) + "\n")
    detector = FileDetector(path)
    assert asyncio.run(detector.detect(HERE)) is True
    assert asyncio.run(detector.detect(Cell(0, 0, 2))) is False
    with pytest.raises(DetectorError, match="no detection"):
        asyncio.run(detector.detect(Cell(4, 4, 1)))


def test_file_detector_follows_lines_appended_by_another_process(tmp_path):
    path = tmp_path / "live.txt"
    path.write_text("")
    detector = FileDetector(path, follow=True, timeout_s=5.0, poll_s=0.01)

    async def main():
        look = asyncio.create_task(detector.detect(HERE))
        await asyncio.sleep(0.1)
        assert not look.done()
        with path.open("a") as handle:
            handle.write("tru")  # half a line: not read yet
            handle.flush()
            await asyncio.sleep(0.05)
            assert not look.done()
            handle.write("e\n")
        return await look

    assert asyncio.run(main()) is True


@pytest.mark.parametrize("line", ["maybe", "{\"detection\": \"yes\"}", "{\"x\": 1, \"detection\": true}"])
def test_file_detector_bad_lines_are_clear_errors(tmp_path, line):
    path = tmp_path / "bad.txt"
    path.write_text(line + "\n")
    with pytest.raises(DetectorError, match="bad.txt:1"):
        asyncio.run(FileDetector(path).detect(HERE))


def test_file_detector_missing_file_is_refused_at_once(tmp_path):
    with pytest.raises(FileNotFoundError):
        FileDetector(tmp_path / "nope.txt")


def test_camera_hook_runs_the_model_off_the_loop_and_thresholds_it():
    threads = []

    class Camera(CameraDetector):
        def capture(self):
            threads.append(threading.current_thread())
            return "frame"

        def score(self, frame):
            return 0.7 if frame == "frame" else 0.0

    assert asyncio.run(Camera(threshold=0.6).detect(HERE)) is True
    assert asyncio.run(Camera(threshold=0.8).detect(HERE)) is False
    assert threads[0] is not threading.main_thread()


def test_camera_hook_faults_become_detector_errors():
    class Broken(CameraDetector):
        def capture(self):
            raise OSError("no camera on /dev/video0")

    class Slow(CameraDetector):
        delay_s = 0.5

        def capture(self):
            threading.Event().wait(self.delay_s)
            return None

        def score(self, frame):
            return 1.0

    with pytest.raises(DetectorError, match="no camera"):
        asyncio.run(Broken().detect(HERE))
    async def twice(camera):
        with pytest.raises(DetectorError, match="within 0.1 s"):
            await camera.detect(HERE)
        with pytest.raises(DetectorError, match="previous look has not finished"):
            await camera.detect(HERE)
        await asyncio.sleep(0.6)
        camera.delay_s = 0.0
        return await camera.detect(HERE)  # the hung call has ended: the camera works again

    assert asyncio.run(twice(Slow(timeout_s=0.1))) is True
    with pytest.raises(NotImplementedError, match="subclass"):
        asyncio.run(CameraDetector().detect(HERE))


def test_link_url_from_the_service_address():
    assert link_url("http://10.0.0.2:8765/", "abc") == "ws://10.0.0.2:8765/api/v1/missions/abc/link"
    assert link_url("https://gs.example/uav", "a b", "t&k") == (
        "wss://gs.example/uav/api/v1/missions/a%20b/link?token=t%26k")
    with pytest.raises(ValueError, match="service"):
        link_url("10.0.0.2:8765", "abc")


@pytest.mark.parametrize("token_in", ["query", "header"])
def test_link_exchanges_by_seq_and_drops_stale_answers(token_in):
    async def main():
        async with FakeLink(scripted(["down", "look"])) as link:
            client = LinkClient(link.url, link.mission_id, link.token, token_in=token_in)
            runner = asyncio.create_task(client.run())
            try:
                await client.wait_connected(5.0)
                first = await client.exchange(0, {"x": 1, "y": 1, "z": 2, "detection": None})
                # an answer nobody awaits (a late duplicate) is dropped
                client._on_frame(json.dumps({"type": "action", "seq": 0, "action": "up"}))
                second = await client.exchange(1, {"x": 1, "y": 1, "z": 1, "detection": None})
                return first, second, client.duplicates_dropped
            finally:
                runner.cancel()
                await asyncio.gather(runner, return_exceptions=True)

    first, second, dropped = asyncio.run(main())
    assert (first["seq"], first["action"]) == (0, "down")
    assert (second["seq"], second["action"]) == (1, "look")
    assert dropped == 1


@pytest.mark.parametrize(("status", "token"), [(401, "wrong"), (404, "mission-token")])
def test_link_refused_for_good_stops_retrying(status, token):
    async def main():
        async with FakeLink(scripted([])) as link:
            mission = "m1" if status == 401 else "other"
            client = LinkClient(link.url, mission, token, backoff_initial_s=0.01)
            async with asyncio.timeout(5):
                await client.run()  # returns: no retry loop
            with pytest.raises(LinkRejected):
                await client.wait_connected(1.0)
            return client.rejected

    rejected = asyncio.run(main())
    assert str(status) in str(rejected)


def test_agent_config_rejects_bad_settings():
    with pytest.raises(ValueError, match="agent.on_abort"):
        AgentConfig(on_abort="hold")
    with pytest.raises(ValueError, match="agent.answer_timeout_s"):
        AgentConfig(answer_timeout_s=-1)
    with pytest.raises(ValueError, match="agent.watchdog_s"):
        AgentConfig(watchdog_s=0.1, poll_s=0.1)
    with pytest.raises(ValueError, match="agent.colour: unknown"):
        AgentConfig.from_dict({"colour": "red"})


def test_the_agent_needs_neither_numba_nor_numpy_nor_the_planner():
    """What runs on the Pi: import every agent module with those made unimportable."""
    code = """
import sys
BLOCKED = ('numba', 'numpy', 'fastapi', 'uvicorn', 'pydantic', 'starlette')
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in BLOCKED:
            raise ModuleNotFoundError('not installed on the Pi: ' + name, name=name)
sys.meta_path.insert(0, Block())
import drone_agent.agent, drone_agent.runner, drone_agent.commands, drone_agent.link
import drone_agent.vehicle, drone_agent.detectors, drone_agent.grid
import drone_agent.mavsdk_vehicle
assert not [m for m in sys.modules if m.split('.')[0] in ('planner', 'service') + BLOCKED], sorted(sys.modules)
from uav_search.cli import build_parser
parser = build_parser()
assert parser.parse_args(['agent', '--vehicle', 'sim']).func.__name__ == 'run_agent'
print('ok')
"""
    completed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                               cwd=Path(__file__).parents[2])
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip() == "ok"


def test_only_one_module_imports_mavsdk():
    package = Path(__file__).parents[2] / "drone_agent"
    importers = sorted(
        path.name for path in package.glob("*.py")
        if any(line.lstrip().startswith(("import mavsdk", "from mavsdk")) for line in path.read_text().splitlines())
    )
    assert importers == ["mavsdk_vehicle.py"]
