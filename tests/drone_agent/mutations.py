"""The mutation check: break each failsafe and rule of the agent in turn, and show a test fails.

For each mutation, the agent's and the simulation's sources are copied to a temporary
folder, one piece of source text is replaced there (the original must occur exactly
once, so a mutation that no longer applies is reported, never skipped), and the tests
named for that rule run against the copy. A mutation is *caught* when some test fails
within `LIMIT_S` seconds by an assertion or an error of its own, not by pytest-timeout's
per-test cut.

    python tests/drone_agent/mutations.py            # every mutation, a table, exit 1 if one survives
    python tests/drone_agent/mutations.py fence watchdog

`test_mutations.py` runs it as a slow test.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ElementTree
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LIMIT_S = 30.0
JOBS = 3
AGENT = "drone_agent/agent.py"
AUTHORITY = "tests/drone_agent/test_authority.py"
FAILSAFES = "tests/drone_agent/test_failsafes.py"
POSITIONS = "tests/drone_agent/test_positions.py"
TEAM = "tests/drone_agent/test_team_agent.py"


@dataclass(frozen=True)
class Mutation:
    name: str
    what: str
    path: str
    replacements: tuple[tuple[str, str], ...]
    tests: tuple[str, ...]


MUTATIONS = (
    Mutation(
        "fence", "no fence check in _set_setpoint", AGENT,
        (("        self._check_fence(setpoint)\n        self._require_flight()\n",
          "        self._require_flight()\n"),),
        (f"{AUTHORITY}::test_set_setpoint_refuses_a_point_outside_the_fence_before_anything_else",
         f"{AUTHORITY}::test_every_setpoint_is_fenced_the_climb_to_the_start_included"),
    ),
    Mutation(
        "takeover", "a mode the agent did not command is not a takeover", AGENT,
        (("        if self._taken_over is not None:\n            return\n        logger.warning(\"agent: takeover",
          "        return\n        logger.warning(\"agent: takeover"),),
        (f"{AUTHORITY}::test_rc_takeover_yields_until_released_then_the_mission_goes_on",),
    ),
    Mutation(
        "takeover-in-link-hold", "the mode is not watched during the link-loss hold", AGENT,
        (("        if commanded is None or not status.armed:\n            return\n        mode = status.flight_mode",
          "        if commanded in (None, \"hold\") or not status.armed:\n            return\n        mode = status.flight_mode"),),
        (f"{AUTHORITY}::test_a_takeover_during_the_link_loss_hold_is_kept_when_the_link_returns",),
    ),
    Mutation(
        "link-loss", "no hold when the service stops answering", AGENT,
        (("            await self._command_mode(\"hold\", self.vehicle.stop_offboard)\n\n    # -- the supervisor",
          "            pass\n\n    # -- the supervisor"),),
        (f"{FAILSAFES}::test_link_lost_for_good_returns_or_lands_after_the_configured_time",
         f"{FAILSAFES}::test_link_lost_holds_keeps_retrying_and_resumes_when_it_returns"),
    ),
    Mutation(
        "vehicle-lost", "telemetry age and the connection are not read", AGENT,
        (("        if not status.connected or stale:\n", "        if False:\n"),),
        (f"{AUTHORITY}::test_a_disconnected_vehicle_is_told_nothing_and_nothing_is_made_up",
         f"{AUTHORITY}::test_a_vehicle_silent_for_5_s_stops_the_mission_and_resumes_in_offboard_at_the_cell"),
    ),
    Mutation(
        "low-battery", "the battery is not watched", AGENT,
        (("        if status.battery_percent is not None and status.battery_percent < config.low_battery_percent:\n",
          "        if False:\n"),),
        (f"{FAILSAFES}::test_low_battery_returns_to_launch",),
    ),
    Mutation(
        "watchdog", "the watchdog never trips", AGENT,
        (("and time.monotonic() - self._last_kick > self.timeout_s:",
          "and False:"),),
        (f"{FAILSAFES}::test_watchdog_holds_the_vehicle_when_the_agent_loop_stalls",),
    ),
    Mutation(
        "offboard-ordering", "offboard started before the takeoff has finished", AGENT,
        (("                        await self._wait_airborne(takeoff_alt)\n",
          "                        pass\n"),),
        (f"{AUTHORITY}::test_offboard_starts_only_once_the_takeoff_has_reached_its_altitude",),
    ),
    Mutation(
        "offboard-timeout", "no timeout when the vehicle does not enter offboard", AGENT,
        (("        elif commanded == \"offboard\" and time.monotonic() - self._mode_commanded_at > self.config.offboard_confirm_s:",
          "        elif False:"),),
        (f"{AUTHORITY}::test_a_vehicle_that_never_enters_offboard_is_a_fault_in_time",),
    ),
    Mutation(
        "settle-tolerance", "a fixed 1 m settle tolerance", AGENT,
        (("        return min(tolerance, 0.45 * self.grid.field.cell_m)", "        return 1.0"),),
        (f"{POSITIONS}::test_a_vehicle_held_off_by_wind_still_settles_at_every_step",),
    ),
    Mutation(
        "reservation", "a move into a cell another drone holds or has reserved is flown", AGENT,
        (("        elif commanded in reserved:\n", "        elif False:\n"),),
        (f"{TEAM}::test_a_move_into_a_reserved_cell_is_refused_and_the_drone_stays",
         f"{TEAM}::test_a_restarted_drone_refuses_its_owed_move_into_a_journaled_reservation"),
    ),
    Mutation(
        "reserved-cells", "a malformed cell of `reserved` is skipped, not a fault", AGENT,
        (("            raise ValueError(f\"reserved[{i}]: {item!r:.80} is not an [x, y, z] cell of three integers\")",
          "            continue"),),
        (f"{TEAM}::test_a_malformed_reserved_is_a_fault_of_the_answer_and_nothing_is_flown",),
    ),
)


@dataclass
class Outcome:
    mutation: Mutation
    caught: bool
    seconds: float
    detail: str


def _copy_tree(destination: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache")
    for folder in ("drone_agent", "simulation", "tests/drone_agent"):
        shutil.copytree(ROOT / folder, destination / folder, ignore=ignore)
    shutil.copy2(ROOT / "pyproject.toml", destination / "pyproject.toml")


def _apply(mutation: Mutation, tree: Path) -> None:
    path = tree / mutation.path
    text = path.read_text()
    for old, new in mutation.replacements:
        count = text.count(old)
        if count != 1:
            raise ValueError(f"mutation {mutation.name}: the text to replace occurs {count} times in "
                             f"{mutation.path} (expected once): the source changed, update the mutation")
        text = text.replace(old, new)
    path.write_text(text)


def _pytest(tree: Path, tests: tuple[str, ...], report: Path) -> tuple[int, float]:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONDONTWRITEBYTECODE": "1"}
    # pytest-timeout's cut (just above LIMIT_S) is what a hang would show as.
    command = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "--timeout", str(LIMIT_S + 5),
               f"--junitxml={report}", *tests]
    started = time.monotonic()
    completed = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True, timeout=300)
    return completed.returncode, time.monotonic() - started


def _failure(report: Path) -> tuple[str, bool, float]:
    """The first failing test and its message; whether it failed by pytest-timeout's cut; its
    own time (setup, call and teardown, as the report gives it)."""
    if not report.exists():
        return "no report", False, 0.0
    for case in ElementTree.parse(report).iter("testcase"):
        for kind in ("failure", "error"):
            node = case.find(kind)
            if node is not None:
                message = (node.get("message") or "").splitlines()[0][:100] if node.get("message") else kind
                by_timeout = "Timeout (>" in (node.get("message") or "") + (node.text or "")
                return f"{case.get('name')}: {message}", by_timeout, float(case.get("time") or 0.0)
    return "no failure", False, 0.0


def check_imports_the_copy(tree: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    found = subprocess.run([sys.executable, "-c", "import drone_agent.agent as a; print(a.__file__)"],
                           cwd=tree, env=env, capture_output=True, text=True, timeout=60).stdout.strip()
    if not found.startswith(str(tree)):
        raise RuntimeError(f"the tests would import the agent from {found}, not from the mutated copy")


def _run_one(base: Path, index: int, mutation: Mutation) -> Outcome:
    tree = base / f"m{index}"
    _copy_tree(tree)
    _apply(mutation, tree)
    report = base / f"m{index}.xml"
    code, _ = _pytest(tree, mutation.tests, report)
    detail, by_timeout, seconds = _failure(report)
    # The failing test's own time, not the run's: pytest's start and the tests that passed
    # before it are not the failsafe's reaction, and they stretch on a loaded machine.
    caught = code != 0 and not by_timeout and seconds <= LIMIT_S
    if code == 0:
        detail = "every test passed"
    elif by_timeout:
        detail = f"only by pytest-timeout: {detail}"
    shutil.rmtree(tree)
    return Outcome(mutation, caught, seconds, detail)


def run(names: list[str] | None = None, out=print, jobs: int = JOBS) -> list[Outcome]:
    """Every chosen mutation's outcome, in `MUTATIONS`' order. The unmutated run and the
    mutated ones go `jobs` at a time: the tests mostly wait on simulated time (a third of a
    core each), and one at a time they took three minutes."""
    chosen = [m for m in MUTATIONS if not names or m.name in names]
    unknown = set(names or ()) - {m.name for m in MUTATIONS}
    if unknown:
        raise ValueError(f"unknown mutation(s) {sorted(unknown)}: expected some of {[m.name for m in MUTATIONS]}")
    if jobs < 1:
        raise ValueError(f"jobs: {jobs} must be at least 1")
    with tempfile.TemporaryDirectory(prefix="agent-mutations-") as folder:
        base = Path(folder)
        pristine = base / "pristine"
        _copy_tree(pristine)
        check_imports_the_copy(pristine)
        every_test = tuple(dict.fromkeys(t for m in chosen for t in m.tests))
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            unmutated = pool.submit(_pytest, pristine, every_test, base / "pristine.xml")
            futures = [pool.submit(_run_one, base, index, m) for index, m in enumerate(chosen)]
            code, seconds = unmutated.result()
            if code != 0:
                for future in futures:
                    future.cancel()
                raise RuntimeError(f"the unmutated tests fail ({_failure(base / 'pristine.xml')[0]}): fix them first")
            out(f"unmutated: {len(every_test)} tests pass in {seconds:.0f} s")
            outcomes = []
            for future in futures:
                outcome = future.result()
                outcomes.append(outcome)
                out(f"{'caught  ' if outcome.caught else 'SURVIVED'} {outcome.mutation.name:<22} "
                    f"{outcome.seconds:5.1f} s  {outcome.detail}")
    return outcomes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"mutations to run (default all): {[m.name for m in MUTATIONS]}")
    parser.add_argument("--jobs", type=int, default=JOBS, help=f"test runs at once (default {JOBS})")
    args = parser.parse_args(argv)
    outcomes = run(args.names, jobs=args.jobs)
    survived = [o.mutation.name for o in outcomes if not o.caught]
    print(f"{len(outcomes) - len(survived)} of {len(outcomes)} mutations caught" +
          (f"; survived: {', '.join(survived)}" if survived else ""))
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
