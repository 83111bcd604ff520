"""A mission on the map: its export (GeoJSON, KML, GPX) and its search summary (HTML, PDF).

Both need the mission to have been created from an `area` (`docs/geo.md`): a mission
given only a grid in local NED has no place on the globe, and is `409 no_area`.
"""

from __future__ import annotations

from typing import Annotated, Literal

import anyio.to_thread
from fastapi import APIRouter, Query
from fastapi.responses import HTMLResponse, Response

from geo.export import MEDIA_TYPES, export
from geo.report import render_report
from geo.trace import MissionTrace
from service.deps import ManagerDep, OperatorMissionDep, StrictQuery
from service.errors import ApiError
from service.manager import Mission, MissionManager
from service.schemas import error_responses

router = APIRouter(prefix="/api/v1/missions", tags=["missions"],
                   dependencies=[StrictQuery], responses=error_responses(401, 403, 404, 422))

NO_AREA = error_responses(409)
NO_AREA[409] = {**NO_AREA[409], "description": "`no_area`: the mission was not created from "
                "an area, so it has no place on the map"}


def _trace(manager: MissionManager, mission: Mission) -> MissionTrace:
    if not mission.config.get("area"):
        raise ApiError(409, "no_area", f"mission {mission.id} was not created from an area "
                       "(POST /api/v1/missions with `area`): it has no place on the map")
    steps = [step.to_json() for step in manager.store.steps(mission.id)]
    return MissionTrace(mission.id, mission.state, mission.config, steps, mission.belief,
                        mission.created_at, mission.ended_at)


@router.get("/{mission_id}/export", responses={
    **NO_AREA,
    200: {"content": {media: {} for media in MEDIA_TYPES.values()},
          "description": "the area, the path and its looks, the searched cells with their "
          "cumulative POD, the belief as polygons with `probability`, the find"},
})
async def export_mission(
    mission: OperatorMissionDep, manager: ManagerDep,
    format: Annotated[Literal["geojson", "kml", "gpx"],  # noqa: A002 - the query's name
                      Query(description="geojson, kml or gpx")] = "geojson",
) -> Response:
    """The mission on the map, for CalTopo, QGIS or Google Earth."""
    def build() -> bytes:
        return export(_trace(manager, mission), format)

    body = await anyio.to_thread.run_sync(build, limiter=manager.rendering)
    return Response(body, media_type=MEDIA_TYPES[format], headers={
        "Content-Disposition": f'attachment; filename="mission-{mission.id}.{format}"'})


# Not `response_class=HTMLResponse`: the errors stay documented as JSON, as they are.
@router.get("/{mission_id}/report", responses={
    **NO_AREA,
    200: {"content": {"text/html": {}, "application/pdf": {}},
          "description": "a self-contained HTML page, or a PDF of A4 pages"},
})
async def report_mission(
    mission: OperatorMissionDep, manager: ManagerDep,
    format: Annotated[Literal["html", "pdf"],  # noqa: A002 - the query's name
                      Query(description="html (a page to open) or pdf (a file to keep)")
                      ] = "html",
) -> Response:
    """The search summary: area, prior, path, time flown, probability of success over time,
    cumulative POD per segment. One HTML file with inline SVG to print, or a PDF to file."""
    if format == "pdf":
        def build_pdf() -> bytes:
            # Imported here, in the worker thread: matplotlib takes a second to load, which
            # a service that never writes a PDF need not spend, nor the event loop wait for.
            from geo.report_pdf import render_report_pdf

            return render_report_pdf(_trace(manager, mission))

        body = await anyio.to_thread.run_sync(build_pdf, limiter=manager.rendering)
        return Response(body, media_type="application/pdf", headers={
            "Content-Disposition": f'attachment; filename="mission-{mission.id}-report.pdf"'})

    def build() -> str:
        return render_report(_trace(manager, mission))

    page = await anyio.to_thread.run_sync(build, limiter=manager.rendering)
    return HTMLResponse(page, headers={
        "Content-Disposition": f'inline; filename="mission-{mission.id}-report.html"'})
