"""The import contract: layers depend one way only.

    planner  <-  policy_io  <-  research  <-  uav_search (the command line)
    planner  <-  policy_io  <-  service
    planner  <-  geo (search areas on the map)  <-  service, uav_search
    drone_agent, service  <-  simulation (the demo drives both)

The drone agent imports neither `geo` nor its libraries (pyproj, shapely, gpxpy, lxml), and
the agent's extra does not install them: the Pi gets its NED mapping from the mission.

Every import, at module level or inside a function, is read from the source with `ast`,
so a lazy import that crosses a layer upward fails here as well.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("planner", "policy_io", "research", "service", "drone_agent", "simulation",
            "uav_search", "geo")
# What each package may import of the project's own packages (besides itself).
ALLOWED: dict[str, set[str]] = {
    "planner": set(),
    "policy_io": {"planner"},
    "research": {"planner", "policy_io"},
    "service": {"planner", "policy_io", "geo"},
    "geo": {"planner"},
    # The Pi has no numba and no planner: the agent imports nothing of the ground station's.
    "drone_agent": {"simulation"},  # only lazily, for `uav-search agent` on a simulated vehicle
    "simulation": {"drone_agent", "service"},
    "uav_search": {"planner", "policy_io", "research", "service", "drone_agent", "simulation",
                   "geo"},
}
# Imports that must stay inside a function (never at module level).
LAZY_ONLY = {("drone_agent", "simulation")}
# The geo extra's libraries, which the Pi never installs.
GEO_LIBRARIES = {"pyproj", "shapely", "gpxpy", "lxml", "fastkml"}


def imports_of(path: Path) -> list[tuple[str, bool]]:
    """(top-level package, at module level?) for every import in one file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    top_level = {id(node) for node in tree.body}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        for name in names:
            found.append((name.split(".")[0], id(node) in top_level))
    return found


def crossings(package: str) -> list[str]:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for imported, module_level in imports_of(path):
            if imported == package or imported not in PACKAGES:
                continue
            if imported not in ALLOWED[package]:
                bad.append(f"{path.relative_to(ROOT)} imports {imported}")
            elif module_level and (package, imported) in LAZY_ONLY:
                bad.append(f"{path.relative_to(ROOT)} imports {imported} at module level")
    return bad


@pytest.mark.parametrize("package", PACKAGES)
def test_no_package_imports_upward(package):
    assert crossings(package) == []


def test_the_contract_sees_an_upward_import(tmp_path, monkeypatch):
    """The check itself can fail: a planner module that imports the command line is caught."""
    fake_root = tmp_path
    (fake_root / "planner").mkdir()
    (fake_root / "planner" / "leaky.py").write_text(
        "def f():\n    from uav_search.cli import main\n    return main\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", fake_root)
    assert crossings("planner") == ["planner/leaky.py imports uav_search"]


def extra_requirements(extras: dict[str, list[str]], extra: str) -> set[str]:
    """The distributions an extra installs, following `uav-search[...]` self-references."""
    names = set()
    for requirement in extras[extra]:
        name = requirement.split(";")[0].split("[")[0]
        name = name.split(">")[0].split("=")[0].split("<")[0].strip().lower()
        if name == "uav-search":
            inner = requirement.split("[", 1)[1].split("]", 1)[0]
            for part in inner.split(","):
                names |= extra_requirements(extras, part.strip())
        else:
            names.add(name)
    return names


def test_the_drone_agent_needs_no_geo_library():
    """Neither the agent's code nor the agent's extra brings in the map libraries."""
    imported = {name for path in sorted((ROOT / "drone_agent").rglob("*.py"))
                for name, _module_level in imports_of(path)}
    assert imported & GEO_LIBRARIES == set()
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert extra_requirements(extras, "agent") & GEO_LIBRARIES == set()
    assert GEO_LIBRARIES - {"fastkml"} <= extra_requirements(extras, "service")


def test_the_extras_check_sees_a_geo_library_brought_in_through_another_extra():
    extras = {"geo": ["shapely>=2.1,<3"], "agent": ["mavsdk==4.1.0", "uav-search[geo]"]}
    assert extra_requirements(extras, "agent") & GEO_LIBRARIES == {"shapely"}
