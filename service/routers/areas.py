"""Search areas before any mission: how an area block would be laid out, to check it."""

from __future__ import annotations

from typing import Any

import anyio.to_thread
from fastapi import APIRouter
from fastapi.responses import JSONResponse

from geo.area import GeoInputError
from geo.export import preview_geojson
from geo.plan import plan_area
from service.deps import OperatorDep, StrictQuery
from service.errors import invalid
from service.geo_schemas import AreaPreviewIn
from service.schemas import error_responses

router = APIRouter(prefix="/api/v1/areas", tags=["areas"], dependencies=[StrictQuery],
                   responses=error_responses(401, 403, 413, 422))


@router.post("/preview", responses={200: {
    "content": {"application/geo+json": {}},
    "description": "GeoJSON: the area, home, the last known point and its rings, the "
    "layers, each cell of the area with its `prior`; the grid in `properties`"}})
async def preview_area(body: AreaPreviewIn, _operator: OperatorDep) -> JSONResponse:
    """The grid, prior and levels an `area` block would give a mission; nothing is created.
    The body is `{"area": {...}}`, as in a mission, and so are the 422s."""
    def build() -> dict[str, Any]:
        try:
            return preview_geojson(plan_area(body.area.model_dump()))
        except GeoInputError as error:
            raise invalid(str(error), error.field) from None

    collection = await anyio.to_thread.run_sync(build)
    return JSONResponse(collection, media_type="application/geo+json")
