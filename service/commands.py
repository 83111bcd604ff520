"""`uav-search serve`: run the planner service under uvicorn."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Any


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "serve", help="run the planner service (HTTP API, websockets, operator page)",
        description="Run the planner service. Settings also come from UAV_SEARCH_* variables "
        "(UAV_SEARCH_TOKEN: the operator token; made and printed when unset).")
    parser.add_argument("--host", default=None, help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="port (default 8765)")
    parser.add_argument("--db", type=Path, default=None,
                        help="SQLite mission log (default: the user's data folder)")
    parser.add_argument("--policy-dir", type=Path, default=None,
                        help="folder of SARSOP .policy files that alpha-vectors missions may "
                        "name (bare file names); default: none, no alpha-vectors missions")
    parser.add_argument("--tiles-dir", type=Path, default=None,
                        help="folder of map tiles, {z}/{x}/{y}.png (XYZ), filled beforehand, "
                        "that the page draws under a search area; default: none")
    parser.add_argument("--vector-dir", type=Path, default=None,
                        help="folder where solved offline vectors are kept, so that a model is "
                        "solved once (default: 'vectors' beside the mission log)")
    parser.add_argument("--log-level", default="info",
                        choices=("critical", "error", "warning", "info", "debug"))
    parser.set_defaults(func=serve)
    warm = subparsers.add_parser(
        "warm-up", help="compile the planner's kernels into numba's cache, as the service's "
        "start does",
        description="Compile every planner algorithm's kernels (both variants) into numba's "
        "on-disk cache, so that the first start of the service, a test run or a flight does "
        "not spend its first minutes compiling. Run it once after an install or an upgrade.")
    warm.set_defaults(func=warm_up)


def warm_up(_args: argparse.Namespace) -> int:
    import time

    from service.planning import Planning
    from service.policies import PolicyLibrary

    started = time.perf_counter()
    planning = Planning(threads=1, policies=PolicyLibrary(None), max_decision_s=3600.0)
    try:
        planning.warm_up()
    finally:
        planning.pool.shutdown()
    print(f"compiled: {', '.join(sorted(planning.available_algorithms))} "
          f"in {time.perf_counter() - started:.1f} s")
    return 0


def serve(args: argparse.Namespace) -> int:
    try:
        import uvicorn
        from pydantic import SecretStr

        from service.auth import new_token
        from service.config import Settings
        from service.main import create_app
    except ModuleNotFoundError as error:
        print(f"uav-search serve needs the service extra: pip install 'uav-search[service]' "
              f"({error})", file=sys.stderr)
        return 2
    from pydantic import ValidationError

    overrides = {k: v for k, v in (("host", args.host), ("port", args.port), ("db", args.db),
                                   ("policy_dir", args.policy_dir),
                                   ("tiles_dir", args.tiles_dir),
                                   ("vector_dir", args.vector_dir))
                 if v is not None}
    try:
        settings = Settings(**overrides)
    except ValidationError as error:
        first = error.errors()[0]
        name = ".".join(str(part) for part in first.get("loc", ())) or "settings"
        print(f"uav-search serve: bad setting {name}: {first.get('msg')} "
              f"(input {first.get('input')!r})", file=sys.stderr)
        return 2
    from service.connections import guarded_protocol
    from service.memory import tune_malloc
    from service.store import MissionStore, StoreError

    # The log is opened once here so that a refusal (in use, unreadable) is one line, not
    # the traceback of a failed start-up; the app opens it again for good.
    try:
        MissionStore(settings.db).close()
    except StoreError as error:
        print(f"uav-search serve: {error}", file=sys.stderr)
        return 2
    if settings.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"uav-search serve: listening on {settings.host}: tokens and missions travel in "
              "clear HTTP; put a TLS proxy in front beyond a trusted network", file=sys.stderr)
    made_token = settings.token is None
    if made_token:
        settings = settings.model_copy(update={"token": SecretStr(new_token())})
    assert settings.token is not None
    shown_host = "127.0.0.1" if settings.host in ("0.0.0.0", "") else settings.host
    if ":" in shown_host:
        shown_host = f"[{shown_host}]"
    address = f"http://{shown_host}:{settings.port}/"
    token = settings.token.get_secret_value()

    def say_where() -> None:
        # Printed, not logged, as Jupyter does: log files and collectors never see the token.
        if made_token:
            print(f"uav-search: ready; the operator page is at {address}?token={token}",
                  file=sys.stderr, flush=True)
        else:
            print(f"uav-search: ready; the operator page is at {address} (token from "
                  f"UAV_SEARCH_TOKEN: open {address}?token=<token>)", file=sys.stderr, flush=True)

    # Our own records (warm-up, rebuilds, missions) beside uvicorn's; tokens are
    # filtered out of both by the app (service.auth.install_log_redaction).
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    app = create_app(settings, on_ready=say_where)
    config = uvicorn.Config(
        app, host=settings.host, port=settings.port, log_level=args.log_level,
        ws_max_size=settings.max_body_bytes, proxy_headers=False,
        timeout_graceful_shutdown=settings.drain_s + 1.0, lifespan="on",
        http=guarded_protocol(settings.header_timeout_s, settings.max_connections),
    )
    class Server(uvicorn.Server):
        def handle_exit(self, sig: int, frame: Any) -> None:
            # Decisions in flight get `drain_s`, then every search stops (manager.close).
            manager = getattr(app.state, "manager", None)
            if manager is not None and not self.should_exit:
                manager.shutdown_from_signal()
            super().handle_exit(sig, frame)

    server = Server(config)
    sys.setswitchinterval(settings.gil_switch_ms / 1000.0)  # process-wide: the CLI's to set
    tune_malloc()  # so is the allocator: mission churn gives its memory back
    os.environ.pop("UAV_SEARCH_TOKEN", None)  # no child process needs to inherit it
    server.run()
    return 0 if server.started else 1
