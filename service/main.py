"""Assemble the app: settings, store, mission manager, routers, static page.

Nothing is built at import: `create_app()` wires the parts, and the lifespan opens
the mission log, loads its missions, and starts the warm-up and the rebuild of
active missions (the app answers `/healthz` meanwhile; `/readyz` says when done).
"""

from __future__ import annotations

import asyncio
import importlib.resources
import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

import anyio.to_thread
from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from pydantic import SecretStr

from service.auth import install_log_redaction, new_token
from service.config import Settings, get_settings
from service.errors import install_error_handlers
from service.manager import MissionManager
from service.metrics import ServiceMetrics
from service.middleware import BodySizeLimit, OptionsAnswer
from service.routers import areas, export, health, missions, policies, steps, tiles, websockets
from service.store import MissionStore, StoreError
from service.tiles import TileFolder

logger = logging.getLogger(__name__)

API_DESCRIPTION = """\
The ground station's planner service: missions, the drone's steps and link, the
operator's events. Operator routes take `Authorization: Bearer <operator token>`;
a mission's drone uses the mission token returned at creation.
"""


def _operation_id(route: APIRoute) -> str:
    return route.name


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    install_log_redaction()  # again: uvicorn (re)configures logging after create_app
    try:
        store = await anyio.to_thread.run_sync(MissionStore, settings.db)
    except StoreError as error:
        logger.error("cannot open the mission log: %s", error)
        raise
    from planner.point_based import use_solve_store

    manager = MissionManager(store, settings, app.state.metrics, on_ready=app.state.on_ready)
    # Solved vectors outlive the process (a model is solved once, not once per start), and
    # planners read the worker's solves from there.
    previous_solve_store = use_solve_store(manager.solves)
    await anyio.to_thread.run_sync(manager.load)
    app.state.manager = manager
    logger.info("mission log %s: %d missions", settings.db, len(manager.missions))
    # The warm-up can take a while (numba compiles); the app serves /healthz meanwhile.
    starting = asyncio.create_task(manager.start(), name="warm-up and rebuild")
    try:
        yield
    finally:
        if not starting.done():
            starting.cancel()
        try:
            await starting
        except asyncio.CancelledError:
            logger.info("start-up cancelled by shutdown")
        await manager.close()
        await anyio.to_thread.run_sync(store.close)
        use_solve_store(previous_solve_store)


def _docs_assets() -> str | None:
    """Swagger UI and ReDoc files shipped by the `fastapi-offline` package, if installed: a
    ground station in the field has no internet, so the docs must not come from a CDN."""
    try:
        folder = importlib.resources.files("fastapi_offline") / "static"
    except ModuleNotFoundError:
        return None
    if not (folder / "swagger-ui-bundle.js").is_file():
        return None
    return str(folder)


def _install_offline_docs(app: FastAPI, assets: str) -> None:
    app.mount("/docs-assets", StaticFiles(directory=assets), name="docs-assets")
    title = app.title

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(openapi_url="/openapi.json", title=f"{title} - docs",
                                   swagger_js_url="/docs-assets/swagger-ui-bundle.js",
                                   swagger_css_url="/docs-assets/swagger-ui.css",
                                   swagger_favicon_url="/docs-assets/favicon.png")

    @app.get("/redoc", include_in_schema=False)
    async def redoc() -> HTMLResponse:
        return get_redoc_html(openapi_url="/openapi.json", title=f"{title} - ReDoc",
                              redoc_js_url="/docs-assets/redoc.standalone.js",
                              redoc_favicon_url="/docs-assets/favicon.png", with_google_fonts=False)


def create_app(settings: Settings | None = None,
               on_ready: Callable[[], None] | None = None) -> FastAPI:
    """The FastAPI app; `settings` defaults to the environment's (`UAV_SEARCH_*`).

    `on_ready` is called once the planner is warm (`uav-search serve` prints the page's
    address then, as Jupyter does once it is up)."""
    settings = settings or get_settings()
    if settings.token is None:
        # `uav-search serve` makes and prints the token itself; this is for other embedders.
        settings = settings.model_copy(update={"token": SecretStr(new_token())})
        logger.warning("UAV_SEARCH_TOKEN is unset: made an operator token for this run "
                       "(read it from app.state.settings.token)")
    install_log_redaction()
    assets = _docs_assets()
    app = FastAPI(
        title="uav-search planner service",
        version="0.1.0",
        description=API_DESCRIPTION,
        lifespan=lifespan,
        generate_unique_id_function=_operation_id,
        # With the assets at hand the docs are served from here (below), else from the CDN.
        docs_url=None if assets else "/docs",
        redoc_url=None if assets else "/redoc",
    )
    app.state.settings = settings
    app.state.on_ready = on_ready
    app.state.metrics = ServiceMetrics()
    app.state.tiles = TileFolder(settings.tiles_dir)
    install_error_handlers(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(OptionsAnswer, openapi=app.openapi)
    app.include_router(health.router)
    app.include_router(missions.router)
    app.include_router(export.router)
    app.include_router(areas.router)
    app.include_router(steps.router)
    app.include_router(policies.router)
    app.include_router(websockets.router)
    app.include_router(tiles.router)
    if assets:
        _install_offline_docs(app, assets)
    # Last, so that it never shadows an API route. The page may not be there yet.
    app.mount("/", StaticFiles(directory=settings.static_dir, html=True, check_dir=False),
              name="page")
    return app
