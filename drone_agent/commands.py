"""`uav-search agent`. Nothing heavy is imported until a command runs."""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
from typing import Any

from drone_agent.team import MAX_DRONES, check_drone

EXIT_OK, EXIT_FLIGHT_ENDED, EXIT_USAGE = 0, 1, 2


def register(subparsers: argparse._SubParsersAction) -> None:
    agent = subparsers.add_parser(
        "agent",
        help="fly a mission: the drone agent (on the drone's companion computer)",
        description="Connect to the vehicle (MAVSDK) and to the mission's link on the service, and fly "
        "the planner's actions until found, aborted or out of steps. Every option can also come from "
        "--config (JSON or TOML, same names with underscores, and an [agent] table of failsafe settings).",
    )
    agent.add_argument("--config", help="a JSON or TOML file with any of these options")
    agent.add_argument("--service", help="the service's address, e.g. http://10.0.0.2:8765")
    agent.add_argument("--mission", help="the mission id")
    agent.add_argument("--token", help="the mission token, on a team mission this drone's own "
                       "(tokens[I]) (or UAV_SEARCH_MISSION_TOKEN)")
    agent.add_argument("--drone", type=int, metavar="I",
                       help=f"this drone's index in a team mission, 0..{MAX_DRONES - 1}: the agent flies "
                       "its own drone's routes and start cell (without it: the single-drone routes, "
                       "which are drone 0's on a team mission)")
    agent.add_argument("--token-in", choices=("query", "header"), help="how the token is sent (default query)")
    agent.add_argument("--vehicle", help="MAVSDK address (default udpin://0.0.0.0:14540; serial:///dev/ttyAMA0:921600), "
                       "or 'sim' for the in-process simulated vehicle")
    agent.add_argument("--mission-config", help="the mission's JSON body (model, start, field); "
                       "else read from the service with --operator-token")
    agent.add_argument("--operator-token", help="operator token to read the mission's config (or UAV_SEARCH_TOKEN)")
    agent.add_argument("--detector", help="sim:X,Y | file:PATH | follow:PATH | camera:module:Class")
    agent.add_argument("--seed", type=int, help="seed of the simulated vehicle and detector")
    agent.add_argument("--journal", help="the agent's step journal, with which a restarted agent takes the "
                       "mission over in flight (default: $XDG_STATE_HOME/uav-search/agent-MISSION.jsonl, "
                       "agent-MISSION-droneI.jsonl with --drone)")
    agent.add_argument("--control", help="the local socket for operator commands from this computer "
                       "(default: $XDG_RUNTIME_DIR/uav-search/agent-MISSION.sock, agent-MISSION-droneI.sock with "
                       "--drone); see agent-command")
    agent.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))
    agent.set_defaults(func=run_agent)

    command = subparsers.add_parser(
        "agent-command",
        help="send an operator's command to the agent running on this computer",
        description="hold (pause the mission), resume, return (to launch), land (now), or release (give the "
        "vehicle back to the agent after a pilot or PX4 took it over). The agent answers on its link to the "
        "service with a command event; its log says what it did.",
    )
    command.add_argument("command", choices=("hold", "resume", "return", "land", "release"))
    command.add_argument("--mission", help="the mission id (finds the agent's default control socket)")
    command.add_argument("--drone", type=int, metavar="I",
                         help="with --mission: the agent of drone I of a team mission")
    command.add_argument("--control", help="the agent's control socket (instead of --mission)")
    command.add_argument("--by", help="who asks (default: the login name)")
    command.set_defaults(func=run_agent_command)


def run_agent_command(args: argparse.Namespace) -> int:
    from drone_agent.control import default_control_path, send_command

    if not args.control and not args.mission:
        return _fail("agent-command: give --mission or --control")
    try:
        check_drone(args.drone)
    except ValueError as error:
        return _fail(f"agent-command: --drone {args.drone}: {error}")
    name = args.mission if args.drone is None else f"{args.mission}-drone{args.drone}"
    path = args.control or default_control_path(name)
    try:
        send_command(path, args.command, args.by)
    except ValueError as error:
        return _fail(f"agent-command: {error}")
    print(f"uav-search agent-command: {args.command} sent to {path}", file=sys.stderr)
    return EXIT_OK


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _setup_logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper()), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def _fail(message: str) -> int:
    print(f"uav-search: {message}", file=sys.stderr)
    return EXIT_USAGE


def _pick(args: argparse.Namespace, file: dict[str, Any], name: str, env: str | None = None,
          default: Any = None) -> Any:
    value = getattr(args, name, None)
    if value is None:
        value = file.get(name)
    if value is None and env is not None:
        value = os.environ.get(env)
    return default if value is None else value


def run_agent(args: argparse.Namespace) -> int:
    _setup_logging(args.log_level)
    try:
        check_drone(args.drone)
    except ValueError as error:
        return _fail(f"agent: --drone {args.drone}: {error}")
    try:
        import websockets  # noqa: F401
    except ModuleNotFoundError:
        return _fail("the agent needs its extra: pip install 'uav-search[agent]'")
    from drone_agent.agent import Agent, AgentConfig, StepJournal
    from drone_agent.link import LinkClient
    from drone_agent.runner import (
        MissionSpec,
        fetch_mission_config,
        load_config_file,
        make_detector,
    )

    try:
        file = load_config_file(args.config) if args.config else {}
        drone = check_drone(_pick(args, file, "drone"))
        service = _pick(args, file, "service")
        mission_id = _pick(args, file, "mission")
        token = _pick(args, file, "token", "UAV_SEARCH_MISSION_TOKEN")
        missing = [name for name, value in (("--service", service), ("--mission", mission_id), ("--token", token))
                   if not value]
        if missing:
            return _fail(f"agent: missing {', '.join(missing)}")
        mission_config = _pick(args, file, "mission_config")
        if isinstance(mission_config, str):
            mission_config = load_config_file(mission_config)
        if mission_config is None:
            operator = _pick(args, file, "operator_token", "UAV_SEARCH_TOKEN")
            if not operator:
                return _fail("agent: give --mission-config FILE (the mission's body) or --operator-token "
                             "to read it from the service")
            mission_config = fetch_mission_config(service, str(mission_id), operator)
        spec = MissionSpec.from_config(mission_config, file.get("field"), drone)
        config = AgentConfig.from_dict(file.get("agent"))
        seed = _pick(args, file, "seed")
        detector_spec = _pick(args, file, "detector")
        if not detector_spec:
            return _fail("agent: missing --detector (sim:X,Y, file:PATH, follow:PATH or camera:module:Class)")
        detector = make_detector(detector_spec, spec, seed)
        address = _pick(args, file, "vehicle", default="udpin://0.0.0.0:14540")
        link = LinkClient(service, str(mission_id), token, token_in=_pick(args, file, "token_in", default="query"),
                          drone=drone)
        # Two drones' agents on one computer (a bench, the demo) keep apart journals and sockets.
        name = str(mission_id) if drone is None else f"{mission_id}-drone{drone}"
        state_home = os.environ.get("XDG_STATE_HOME") or os.path.expanduser("~/.local/state")
        default_journal = os.path.join(state_home, "uav-search", f"agent-{mission_id}.jsonl")
        if drone is not None:
            default_journal = default_journal.removesuffix(".jsonl") + f"-drone{drone}.jsonl"
        journal = StepJournal(_pick(args, file, "journal", default=default_journal))
    except ValueError as error:
        return _fail(str(error))
    if address == "sim":
        from simulation.vehicle import SimulatedVehicle

        vehicle: Any = SimulatedVehicle(spec.grid, spec.p_move, seed=seed)
    else:
        try:
            from drone_agent.mavsdk_vehicle import MavsdkVehicle
        except ModuleNotFoundError as error:
            return _fail(f"the agent needs mavsdk 4.x: pip install 'uav-search[agent]' ({error})")
        vehicle = MavsdkVehicle(address, yaw_deg=spec.grid.field.heading_deg)
    agent = Agent(vehicle=vehicle, detector=detector, link=link, grid=spec.grid, start=spec.start, config=config,
                  journal=journal)

    from drone_agent.control import default_control_path, serve_control

    control = _pick(args, file, "control", default=str(default_control_path(name)))

    async def fly() -> Any:
        async with vehicle, asyncio.TaskGroup() as group:
            console = group.create_task(serve_control(control, link.commands), name="control")
            try:
                return await agent.run()
            finally:
                console.cancel()

    try:
        result = asyncio.run(fly())
    except KeyboardInterrupt:
        print("uav-search agent: interrupted; the vehicle was told to hold", file=sys.stderr)
        return EXIT_FLIGHT_ENDED
    summary = f"uav-search agent: {result.outcome}: {result.reason}; end action {result.end_action}"
    if result.target is not None:
        summary += f"; target {result.target.to_dict()}"
    print(summary, file=sys.stderr)
    return EXIT_OK if result.outcome == "found" else EXIT_FLIGHT_ENDED
