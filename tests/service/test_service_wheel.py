"""A wheel of the project, installed on its own, ships the operator's page and serves it.

The editable install of the development venv would find the page in the source tree
whatever the package data says; this builds the wheel, installs it alone in a fresh venv
(the development venv's site-packages behind it for the dependencies, without its editable
install), and asks the installed service for `/`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
STATIC = ROOT / "service" / "static"
# Only what the wheel is built from: the packages and the project's metadata.
NOT_BUILT_FROM = shutil.ignore_patterns(".git", ".venv", "tests", "docs", "benchmarks", "build",
                                        "*.egg-info", "__pycache__", ".*_cache", "*.sqlite3*")

# Run inside the fresh venv, from a folder with no source in it.
SERVE_THE_PAGE = """
import json, sys
from pathlib import Path
import service
from fastapi.testclient import TestClient
from service.config import Settings
from service.main import create_app

settings = Settings(db=Path(sys.argv[1]), token="wheel-test-token-0123456789", warmup=False)
client = TestClient(create_app(settings))  # no lifespan: the page needs no planner
index, script = client.get("/"), client.get("/js/main.js")
print(json.dumps({"package": service.__file__, "static_dir": str(settings.static_dir),
                  "index_status": index.status_code, "index": index.text,
                  "script_status": script.status_code,
                  "script_type": script.headers.get("content-type", "")}))
"""


def _run(command: list[str], cwd: Path, timeout_s: float = 120) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PIP_"))}
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout_s, check=False)


@pytest.mark.slow
def test_an_installed_wheel_ships_and_serves_the_page(tmp_path: Path) -> None:
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=NOT_BUILT_FROM)
    # No build isolation: the build needs no network, with the venv's setuptools and wheel.
    built = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                  "--no-index", "-w", str(tmp_path / "dist"), str(source)], tmp_path)
    if built.returncode != 0:
        pytest.skip("pip cannot build the wheel offline here (setuptools and wheel are "
                    f"needed in the venv): {built.stderr.strip()[-400:]}")
    (wheel,) = (tmp_path / "dist").glob("uav_search-*.whl")

    fresh = tmp_path / "fresh"
    venv.EnvBuilder(with_pip=False).create(fresh)
    python = fresh / "bin" / "python"
    purelib = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_path("
                         "'purelib'))"], tmp_path).stdout.strip())
    # The dependencies come from the development venv; its .pth files (the editable
    # install among them) are not read from a folder a .pth line adds.
    (purelib / "development-venv.pth").write_text(sysconfig.get_path("purelib") + "\n")
    installed = _run([sys.executable, "-m", "pip", "--python", str(python), "install",
                      "--no-deps", "--no-index", str(wheel)], tmp_path)
    assert installed.returncode == 0, installed.stderr

    package_static = purelib / "service" / "static"
    shipped = sorted(p.relative_to(package_static).as_posix()
                     for p in package_static.rglob("*") if p.is_file())
    expected = sorted(p.relative_to(STATIC).as_posix() for p in STATIC.rglob("*") if p.is_file())
    assert shipped == expected, "the wheel's package data misses some of the page's files"

    run = tmp_path / "run"
    run.mkdir()
    served = _run([str(python), "-c", SERVE_THE_PAGE, str(run / "missions.sqlite3")], run)
    assert served.returncode == 0, served.stderr
    answer = json.loads(served.stdout.strip().splitlines()[-1])
    assert Path(answer["package"]).is_relative_to(purelib), answer["package"]  # not the source
    assert Path(answer["static_dir"]) == package_static
    assert answer["index_status"] == 200
    assert answer["index"] == (package_static / "index.html").read_text()
    assert answer["script_status"] == 200 and "javascript" in answer["script_type"]
