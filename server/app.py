"""The controller server: ``create_app(settings)`` builds the FastAPI app."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, FastAPI

from server.api import dashboard, errors, health, live, runs, ugvs, workspace, ws
from server.api.deps import AuthDep
from server.runtime import ServerRuntime
from server.settings import ServerSettings


def create_app(settings: ServerSettings) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if settings.live_world:
            from server.planning.live import compile_kernels

            await asyncio.to_thread(compile_kernels)  # before it is ready: see its docstring
        runtime = ServerRuntime(settings)
        app.state.runtime = runtime
        watchdog = asyncio.create_task(runtime.watch_links())
        try:
            yield
        finally:
            watchdog.cancel()
            runtime.close()

    app = FastAPI(
        title="ispace-nav controller server",
        description="Delay-tolerant UGV navigation with a harmonic potential field.",
        version="0.1.0",
        lifespan=lifespan,
    )
    errors.install(app)
    errors.amend_document(app, ugvs.goal_document(settings))
    errors.amend_document(app, workspace.upload_document(settings))
    # The auth rule: everything under /api needs the bearer token (it carries true poses
    # and drives the UGV), as the WebSockets do; /healthz stays open for probes; /metrics
    # is open unless the metrics_token setting closes it. One router holds every /api
    # route, so a route added under it cannot miss the check.
    api = APIRouter(prefix="/api", dependencies=[AuthDep], responses=errors.error_responses(401))
    for module in (workspace, ugvs, live, runs):
        api.include_router(module.router)
    app.include_router(health.router)
    if settings.metrics_token:
        app.include_router(
            health.metrics_router, dependencies=[AuthDep], responses=errors.error_responses(401)
        )
    else:
        app.include_router(health.metrics_router)
    app.include_router(api)
    app.include_router(ws.router)
    app.include_router(dashboard.router)
    app.mount("/static", dashboard.static_files(), name="static")
    return app
