"""Map tiles from the operator's tile folder (`service.tiles`), for the page's background."""

from __future__ import annotations

from typing import Annotated, Any

import anyio.to_thread
from fastapi import APIRouter, Depends, Request
from fastapi.responses import Response

from service.deps import OperatorDep, StrictQuery
from service.errors import ApiError
from service.schemas import ErrorBody, TileFolderInfo, error_responses
from service.tiles import MAX_ZOOM, TileFolder, tile_number


def get_tiles(request: Request) -> TileFolder:
    return request.app.state.tiles


TilesDep = Annotated[TileFolder, Depends(get_tiles)]

router = APIRouter(tags=["tiles"], dependencies=[StrictQuery],
                   responses=error_responses(401, 403, 422))


@router.get("/api/v1/tiles", response_model=TileFolderInfo, responses={
    503: {"model": ErrorBody, "description": "the tile folder cannot be read"}})
async def tile_folder(tiles: TilesDep, _operator: OperatorDep) -> dict[str, Any]:
    """Whether the service has a tile folder, and the zoom levels it holds tiles for."""
    try:
        zooms = await anyio.to_thread.run_sync(tiles.zooms)
    except OSError as error:
        raise ApiError(503, "tiles_dir_unreadable", "the service's tile folder cannot be "
                       f"read: {error.strerror or error}") from None
    return {"tiles_dir_configured": tiles.configured, "zooms": zooms,
            "scheme": "xyz", "format": "png"}


@router.get("/tiles/{z}/{x}/{y}.png", response_class=Response, responses={
    200: {"content": {"image/png": {}}, "description": "the tile, as the folder holds it"},
    404: {"model": ErrorBody, "description": "no such tile in the folder (`no_tile`), or no "
          "tile folder (`no_tile_folder`)"}})
async def tile(z: str, x: str, y: str, tiles: TilesDep, _operator: OperatorDep) -> Response:
    """Tile x, y of zoom z (XYZ: x from the west, y from the north) from the operator's tile
    folder, `{z}/{x}/{y}.png`; never fetched from elsewhere. Each coordinate is a whole
    number: anything else is a 422 naming it, so a request cannot name another file."""
    zoom = tile_number("z", z, MAX_ZOOM + 1)
    column = tile_number("x", x, 2**zoom)
    row = tile_number("y", y, 2**zoom)
    data = await anyio.to_thread.run_sync(tiles.read, zoom, column, row)
    # The folder changes only when the operator fills it: a tile may be kept a while.
    return Response(data, media_type="image/png",
                    headers={"Cache-Control": "private, max-age=3600"})
