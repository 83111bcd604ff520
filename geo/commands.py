"""`uav-search search-report`: a mission's search summary (HTML or PDF) or map export from
its log.

The log is what `GET /api/v1/missions/{id}/log` downloads (JSON lines: the mission with its
config, its steps, its end), so a report can be made on any machine, after the fact,
without the service. The log has no belief: an export made from it leaves the belief out.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

OUTPUTS = ("html", "pdf", "geojson", "kml", "gpx")
# Without --format, the output file's suffix chooses; standard output gets HTML.
FORMAT_OF_SUFFIX = {".html": "html", ".htm": "html", ".pdf": "pdf", ".geojson": "geojson",
                    ".kml": "kml", ".gpx": "gpx"}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "search-report",
        help="a mission's search summary (HTML or PDF) or map export, from its log",
        description="Write a search summary (self-contained HTML, or PDF) or a "
        "GeoJSON, KML or GPX export of a mission created from an area, from its log (GET "
        "/api/v1/missions/{id}/log).")
    parser.add_argument("log", type=Path, help="the mission's log, JSON lines")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="file to write (without it: standard output)")
    parser.add_argument("--format", choices=OUTPUTS, default=None,
                        help="html or pdf (the summary), geojson, kml or gpx (default: from "
                        "the output's suffix, else html)")
    parser.set_defaults(func=run_search_report)


def read_log(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]], dict[str, Any] | None]:
    """(the mission line, the step lines, the end line or None); `ValueError` names the
    line at fault."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ValueError(f"{path}: cannot read ({error.strerror})") from None
    mission, steps, end = None, [], None
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as error:
            raise ValueError(f"{path}:{number}: not JSON ({error.msg})") from None
        if not isinstance(record, dict) or "type" not in record:
            raise ValueError(f"{path}:{number}: not a log record (no type)")
        if record["type"] == "mission":
            mission = record
        elif record["type"] == "step":
            steps.append(record)
        elif record["type"] == "end":
            end = record
    if mission is None or not isinstance(mission.get("config"), dict):
        raise ValueError(f"{path}: no mission line with its config: not a mission log")
    return mission, steps, end


def output_format(chosen: str | None, output: Path | None) -> str:
    """--format if given, else the one the output's suffix names, else html."""
    if chosen is not None:
        return chosen
    return FORMAT_OF_SUFFIX.get(output.suffix.lower(), "html") if output else "html"


def run_search_report(args: argparse.Namespace) -> int:
    kind = output_format(args.format, args.output)
    try:
        from geo.export import export
        from geo.report import render_report
        from geo.trace import MissionTrace
        if kind == "pdf":
            from geo.report_pdf import render_report_pdf
    except ModuleNotFoundError as error:
        print(f"uav-search search-report needs the geo extra: pip install 'uav-search[geo]' "
              f"({error})", file=sys.stderr)
        return 2
    try:
        mission, steps, end = read_log(args.log)
        state = end["state"] if end else ("flying" if steps else "ready")
        trace = MissionTrace(str(mission.get("id")), state, mission["config"], steps, None,
                             mission.get("created_at"), end.get("ended_at") if end else None)
        if kind == "html":
            body = render_report(trace).encode()
        elif kind == "pdf":
            body = render_report_pdf(trace)
        else:
            body = export(trace, kind)
    except (ValueError, KeyError, TypeError) as error:
        print(f"uav-search search-report: {args.log}: {error}", file=sys.stderr)
        return 2
    if args.output is None:
        sys.stdout.buffer.write(body)
        sys.stdout.flush()
        return 0
    try:
        args.output.write_bytes(body)
    except OSError as error:
        print(f"uav-search search-report: cannot write {args.output} ({error.strerror})",
              file=sys.stderr)
        return 2
    print(f"wrote {args.output} ({len(body)} bytes)", file=sys.stderr)
    return 0
