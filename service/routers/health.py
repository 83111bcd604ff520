"""Liveness, readiness and Prometheus metrics (no token: they carry no mission data)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response

from service.deps import ManagerDep
from service.metrics import CONTENT_TYPE
from service.schemas import ErrorBody, Health

router = APIRouter(tags=["health"])  # probes may add cache-busting query strings: allowed


@router.get("/healthz", response_model=Health)
async def healthz() -> dict[str, str]:
    """The process answers (it may still be warming up)."""
    return {"status": "ok"}


@router.get("/readyz", response_model=Health, responses={503: {"model": ErrorBody}})
async def readyz(manager: ManagerDep) -> JSONResponse:
    """Ready once the planner is compiled (missions of the log may still be replaying:
    see `rebuilding` on each)."""
    if manager.ready:
        return JSONResponse({"status": "ok"})
    if manager.startup_error is not None:
        message = f"start-up failed: {manager.startup_error}"
    else:
        message = "warming up the planner"
    return JSONResponse({"error": {"code": "not_ready", "message": message, "field": None}},
                        status_code=503, headers={"Retry-After": "1"})


@router.get("/metrics", response_class=Response,
            responses={200: {"content": {CONTENT_TYPE: {}}, "description": "Prometheus text"}})
async def metrics(manager: ManagerDep) -> Response:
    """Decisions, decision latency, simulations per decision, open links, missions by state."""
    return Response(manager.metrics.render(), media_type=CONTENT_TYPE)
