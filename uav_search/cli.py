"""Assemble the `uav-search` command line from the parts that are installed."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# Each module has `register(subparsers)`; it adds subcommands whose handler is
# stored as `func` in the parsed namespace and returns an exit code.
COMMAND_MODULES = ("uav_search.commands", "service.commands", "drone_agent.commands",
                   "simulation.commands", "uav_search.research_commands", "geo.commands")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uav-search",
        description="Find a lost person with one drone: plan, serve, fly, evaluate.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as error:
            # A part whose own package is missing is simply not offered; a part
            # whose dependency is missing says so when its command is run.
            if error.name == name.split(".")[0] or error.name == name:
                continue
            raise
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    return int(args.func(args) or 0)
