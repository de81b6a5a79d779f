"""The one place where typed failures become HTTP status codes."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import compile_path

from server.runtime import (
    GoalCancelled,
    NotReady,
    UnknownUGV,
    WorkspaceBusy,
    WorkspaceReplaced,
)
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
    WorkspaceBusy: 409,  # another upload is being processed: send it again after
    UnknownUGV: 404,
    e.SolverFailed: 500,
    StoreUnavailable: 503,
}


HTTP_CODES = {
    400: "bad_request",  # FastAPI's own: a body it cannot parse (not UTF-8, say)
    401: "unauthorized",
    404: "not_found",
    405: "method_not_allowed",
    413: "too_large",
    415: "unsupported_media_type",
}


class ErrorBody(BaseModel):
    """The body of every error response, whatever its status."""

    error: str = Field(
        description="a code a program can test: unauthorized, not_found, invalid_request, "
        "goal_occupied, ...",
        examples=["not_found"],
    )
    detail: str = Field(description="what is wrong, for a person", examples=["no run 7"])


# Why each status is returned, for the OpenAPI document.
WHY = {
    400: "The input cannot be used (an undecodable image, a body that is not text).",
    401: "No valid bearer token (`Authorization: Bearer $ISPACE_TOKEN`).",
    404: "Not there (yet): no such run or UGV, no workspace, no plan.",
    409: "Conflicts with the current state (not ready, unreachable, busy, cancelled).",
    413: "The upload is larger than the server accepts.",
    415: "The upload's content type is not one the route takes.",
    422: "A parameter or the body is invalid, or the goal is off the map or in an obstacle.",
    500: "The server failed (the numerical solver).",
    503: "The run store is unavailable.",
}


ERROR_BODY_REF = "#/components/schemas/ErrorBody"


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` for the error statuses a route really returns, each with ErrorBody.
    The content is spelled out (not ``model=``): FastAPI would file a model under the
    route's own media type, image/png on the image routes, but errors are always JSON."""
    content = {"application/json": {"schema": {"$ref": ERROR_BODY_REF}}}
    return {code: {"description": WHY[code], "content": content} for code in codes}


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
        headers = getattr(exc, "headers", None)
        allowed = allowed_methods(request) if exc.status_code == 405 else None
        if allowed:
            headers = {**(headers or {}), "Allow": ", ".join(allowed)}
        return JSONResponse(
            {"error": code, "detail": str(exc.detail)},
            status_code=exc.status_code,
            headers=headers,
        )

    app.add_exception_handler(e.IspaceError, handle)
    app.add_exception_handler(RequestValidationError, invalid)
    app.add_exception_handler(StarletteHTTPException, http_error)
    document_errors(app)


HTTP_METHODS = {"get", "put", "post", "delete", "options", "head", "patch", "trace"}


def allowed_methods(request: Request) -> list[str] | None:
    """Every method the OpenAPI document gives this path, or None for a path it does not
    list. Starlette's own 405 names only the methods of the first route whose path
    matches, but /api/workspace, for one, is two routes (GET and PUT)."""
    methods: set[str] = set()
    for template, operations in request.app.openapi().get("paths", {}).items():
        pattern, _, _ = compile_path(template)
        if pattern.match(request.url.path):
            methods |= {m.upper() for m in operations if m in HTTP_METHODS}
    return sorted(methods) or None


VALIDATION_SCHEMAS = ("HTTPValidationError", "ValidationError")


def document_errors(app: FastAPI) -> None:
    """Make the OpenAPI document show the 422 body that ``invalid`` really sends: FastAPI
    documents its own (an array of errors) on every route that takes parameters, and
    generated clients and fuzzers believe the document."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        # FastAPI caches the document and builds it anew when routes are added; the
        # edit is idempotent, so it is applied to whichever it returns.
        schema = generate()
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        # error_responses refers to it by name, so nothing else puts it there.
        components["ErrorBody"] = ErrorBody.model_json_schema()
        old = {f"#/components/schemas/{name}" for name in VALIDATION_SCHEMAS}
        _swap_refs(schema, old, ERROR_BODY_REF)
        for name in VALIDATION_SCHEMAS:
            components.pop(name, None)
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _swap_refs(node: Any, old: set[str], new: str) -> None:
    if isinstance(node, dict):
        if node.get("$ref") in old:
            node["$ref"] = new
        for value in node.values():
            _swap_refs(value, old, new)
    elif isinstance(node, list):
        for value in node:
            _swap_refs(value, old, new)
