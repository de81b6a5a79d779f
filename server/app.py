"""The controller server: ``create_app(settings)`` builds the FastAPI app."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from server.api import dashboard, errors, health, runs, ugvs, workspace, ws
from server.runtime import ServerRuntime
from server.settings import ServerSettings


def create_app(settings: ServerSettings) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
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
    for module in (health, workspace, ugvs, runs, ws, dashboard):
        app.include_router(module.router)
    app.mount("/static", dashboard.static_files(), name="static")
    return app
