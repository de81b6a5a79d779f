"""The one place where typed failures become HTTP status codes."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.runtime import GoalCancelled, NotReady, UnknownUGV, WorkspaceReplaced
from server.store import StoreUnavailable
from shared import errors as e
from shared.wire import WireError

STATUS: dict[type[e.IspaceError], int] = {
    e.BadImage: 400,
    WireError: 400,
    e.BadMap: 400,
    e.UnreadableInput: 400,
    e.InvalidParameter: 422,
    e.GoalOutOfBounds: 422,
    e.GoalOccupied: 422,
    e.StartOutOfBounds: 422,
    e.StartOccupied: 422,
    e.NoFreeSpace: 422,
    e.GoalUnreachable: 409,
    NotReady: 409,
    GoalCancelled: 409,
    WorkspaceReplaced: 409,
    UnknownUGV: 404,
    e.SolverFailed: 500,
    StoreUnavailable: 503,
}


HTTP_CODES = {
    401: "unauthorized",
    404: "not_found",
    405: "method_not_allowed",
    413: "too_large",
    415: "unsupported_media_type",
}


def status_of(err: e.IspaceError) -> int:
    for cls in type(err).__mro__:
        if cls in STATUS:
            return STATUS[cls]
    return 500 if err.fault == "local" else 400


def install(app: FastAPI) -> None:
    async def handle(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, e.IspaceError)
        return JSONResponse({"error": exc.code, "detail": str(exc)}, status_code=status_of(exc))

    async def invalid(request: Request, exc: Exception) -> JSONResponse:
        # Say what is wrong without echoing the input back: it may hold NaN, which is
        # not JSON, or be large.
        assert isinstance(exc, RequestValidationError)
        problems = [
            f"{'.'.join(str(p) for p in err.get('loc', ()) if p != 'body') or 'body'}: "
            f"{err.get('msg', 'invalid')}"
            for err in exc.errors()[:5]
        ]
        return JSONResponse(
            {"error": "invalid_request", "detail": "; ".join(problems)}, status_code=422
        )

    async def http_error(request: Request, exc: Exception) -> Response:
        # Every error body has the same shape: a code a program can test, and a detail.
        assert isinstance(exc, StarletteHTTPException)
        code = HTTP_CODES.get(exc.status_code, "http_error")
        return JSONResponse(
            {"error": code, "detail": exc.detail},
            status_code=exc.status_code,
            headers=getattr(exc, "headers", None),
        )

    app.add_exception_handler(e.IspaceError, handle)
    app.add_exception_handler(RequestValidationError, invalid)
    app.add_exception_handler(StarletteHTTPException, http_error)
