"""`uav-search export-pomdp` and `uav-search reproduce`: the article's offline model and experiment.

Nothing heavy is imported here: each handler imports its module when it runs.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

logger = logging.getLogger(__name__)

MODEL_FLAGS = (
    # (flag, field, type, help)
    ("--n", "n", int, "grid size: n x n offsets and n levels, odd (default 7)"),
    ("--p-move", "p_move", float, "probability that a move executes as commanded (default 0.88)"),
    ("--obs-accuracy", "obs_accuracy", float, "detector accuracy base O_A, 0.5..1 (default 0.88)"),
    ("--r-found", "r_found", float, "reward for reaching the target (default 10)"),
    ("--r-out", "r_out", float, "reward for a move that would leave the bounds (default -1)"),
    ("--discount", "discount", float, "discount gamma (default 0.95)"),
)


def _add_model_flags(parser: argparse.ArgumentParser) -> None:
    for flag, field, kind, text in MODEL_FLAGS:
        parser.add_argument(flag, dest=field, type=kind, default=None, help=text)
    parser.add_argument("--model", dest="model_json", default=None, metavar="JSON",
                        help='the model as the API\'s JSON object, e.g. \'{"n": 5}\' (flags override it)')


def _model_dict(args: argparse.Namespace) -> dict[str, Any]:
    data: dict[str, Any] = {}
    if args.model_json:
        try:
            data = json.loads(args.model_json)
        except json.JSONDecodeError as error:
            raise ValueError(f"--model: not JSON ({error.msg})") from None
        if not isinstance(data, dict):
            raise ValueError("--model: expected a JSON object")
    for _, field, _, _ in MODEL_FLAGS:
        value = getattr(args, field)
        if value is not None:
            data[field] = value
    data.setdefault("variant", "paper")
    return data


def _fail(message: str) -> int:
    print(f"uav-search: error: {message}", file=sys.stderr)
    return 2


# --- export-pomdp ----------------------------------------------------------------------------

def _export_pomdp(args: argparse.Namespace) -> int:
    from planner.config import ModelConfig
    from uav_search.pomdp_export import build_tables, pomdp_lines, write_pomdp

    try:
        model = ModelConfig.from_dict(_model_dict(args))
        tables = build_tables(model, args.start)
    except ValueError as error:
        return _fail(str(error))
    if args.output == "-":
        for line in pomdp_lines(tables):
            sys.stdout.write(line + "\n")
        return 0
    try:
        path = write_pomdp(tables, args.output)
    except OSError as error:
        return _fail(f"output: cannot write {args.output}: {error.strerror or error}")
    print(f"wrote {path}: {tables.n_states} states, 7 actions, "
          f"{len(tables.observation_names)} observations, start {tables.start_mode}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    export = subparsers.add_parser(
        "export-pomdp",
        help="write the paper model as a Cassandra .pomdp file (for SARSOP)",
        description="Write the paper variant of the search model, with any parameters, in the "
                    "Cassandra .pomdp format that SARSOP (pomdpsol) and other offline solvers "
                    "read. State i of the file is the planner's state i. The start: 'reveal' "
                    "(default) adds a state 'start' whose one step reveals the level, so the "
                    "policy is optimised for the agent's known start level; 'uniform' starts "
                    "uniform over all non-terminal states with the level unknown; a number k "
                    "starts uniform over the non-terminal offsets at level k.",
    )
    _add_model_flags(export)
    export.add_argument("--start", default="reveal", metavar="reveal|uniform|LEVEL",
                        help="how the known start level is modelled (default reveal)")
    export.add_argument("-o", "--output", required=True, metavar="PATH",
                        help="the .pomdp file to write ('-' for standard output)")
    export.set_defaults(func=_export_pomdp)
