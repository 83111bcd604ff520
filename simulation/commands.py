"""`uav-search demo`: the service, a simulated vehicle and an agent, flown until found."""

from __future__ import annotations

import argparse
import logging
import signal
import sys

# The agent's exit codes: a demo ends as a flight does.
from drone_agent.commands import EXIT_FLIGHT_ENDED, EXIT_OK, EXIT_USAGE
from drone_agent.team import MAX_DRONES


def register(subparsers: argparse._SubParsersAction) -> None:
    demo = subparsers.add_parser(
        "demo",
        help="start the service and fly a simulated search end to end, printing each step",
        description="Start the service on loopback, create a field mission, fly it with a simulated "
        "vehicle and detector over the real websocket until the target is found; with --drones, a team "
        "mission flown by one agent per drone. The operator page at the printed address shows it live.",
    )
    demo.add_argument("--target", help="the hidden target's cell X,Y (default: drawn from the seed)")
    demo.add_argument("--seed", type=int, default=1, help="seed of the planner, the vehicle and the detector")
    demo.add_argument("--n", type=int, default=7, help="cells a side (and levels), default 7")
    demo.add_argument("--p-move", type=float, default=0.88, help="probability a move goes as commanded")
    demo.add_argument("--obs-accuracy", type=float, default=0.88, help="the detector's accuracy base")
    demo.add_argument("--simulations", type=int, default=3000, help="POMCP simulations per decision")
    demo.add_argument("--speed", type=float, help="one speed for every motion of the vehicle, m/s "
                      "(default: PX4's takeoff, climb and cruise speeds: a flight takes minutes)")
    demo.add_argument("--fast", action="store_true", help="fly fast (20x PX4's speeds): for tests")
    demo.add_argument("--mavlink", action="store_true",
                      help="fly through MAVSDK against the PX4-like MAVLink fake instead of in process "
                      "(with --drones, one fake per drone, each on its own port)")
    demo.add_argument("--drones", type=int, metavar="K",
                      help=f"fly a team mission of K drones, 1..{MAX_DRONES}, one agent and one simulated "
                      "vehicle each, all at once (without it: a single-drone mission)")
    demo.add_argument("--port", type=int, help="the service's port (default: a free one)")
    demo.add_argument("--keep-serving", action="store_true", help="keep the service running afterwards")
    demo.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))
    demo.set_defaults(func=run_demo)


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _fail(message: str) -> int:
    print(f"uav-search: {message}", file=sys.stderr)
    return EXIT_USAGE


def run_demo(args: argparse.Namespace) -> int:
    if args.drones is not None and not 1 <= args.drones <= MAX_DRONES:
        return _fail(f"demo: --drones {args.drones}: expected 1..{MAX_DRONES} drones")
    logging.basicConfig(level=getattr(logging, args.log_level.upper()), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        import fastapi  # noqa: F401
        import websockets  # noqa: F401

        import service.main  # noqa: F401
    except ModuleNotFoundError as error:
        return _fail(f"the demo needs the service and the agent: pip install 'uav-search[all]' ({error.name})")
    from simulation.demo import DemoOptions, run_team_demo
    from simulation.demo import run_demo as fly_demo

    # A plain `kill` must still stop the service child: make SIGTERM unwind like Ctrl-C.
    signal.signal(signal.SIGTERM, _raise_interrupt)

    target = None
    if args.target:
        try:
            x, y = (int(v) for v in args.target.split(","))
        except ValueError:
            return _fail(f"demo: --target {args.target!r}: expected X,Y (two integers)")
        if not (0 <= x < args.n and 0 <= y < args.n):
            return _fail(f"demo: --target {x},{y} is outside the {args.n}x{args.n} field")
        target = (x, y)
    options = DemoOptions(n=args.n, p_move=args.p_move, obs_accuracy=args.obs_accuracy, target=target,
                          seed=args.seed, simulations=args.simulations, speed_m_s=args.speed, fast=args.fast,
                          mavlink=args.mavlink, port=args.port, keep_serving=args.keep_serving,
                          drones=args.drones)
    try:
        if options.drones is None:
            results = [fly_demo(options, lambda line: print(line, flush=True))]
        else:
            results = run_team_demo(options, lambda line: print(line, flush=True))
    except (RuntimeError, ValueError) as error:
        return _fail(f"demo: {error}")
    except KeyboardInterrupt:
        return EXIT_FLIGHT_ENDED
    return EXIT_OK if any(r.outcome == "found" and r.target is not None for r in results) else EXIT_FLIGHT_ENDED
