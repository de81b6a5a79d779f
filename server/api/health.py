"""Liveness (``/healthz``, always open) and Prometheus metrics (``/metrics``, open unless
the ``metrics_token`` setting asks for the token: the app includes ``metrics_router``
with the token dependency then)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from pydantic import BaseModel

from server.api.deps import RuntimeDep

router = APIRouter(tags=["health"])
metrics_router = APIRouter(tags=["health"])


class Health(BaseModel):
    status: Literal["ok"]


@router.get("/healthz")
def healthz() -> Health:
    return Health(status="ok")


@metrics_router.get(
    "/metrics",
    response_class=PlainTextResponse,
    responses={200: {"description": "Prometheus text exposition format"}},
)
def metrics(runtime: RuntimeDep) -> PlainTextResponse:
    return PlainTextResponse(
        generate_latest(runtime.metrics.registry), media_type=CONTENT_TYPE_LATEST
    )
