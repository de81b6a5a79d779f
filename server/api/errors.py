"""The one place where typed failures become HTTP status codes and WebSocket close codes.

:data:`STATUS` maps every class of the hierarchy (:mod:`shared.errors`,
:mod:`server.errors`) to both; a test walks the hierarchy and fails on a class that is
not in it. The wire's error messages carry the class's own ``code``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import compile_path

from server import errors as s
from server.api.deps import BEARER, require_token
from server.vision.localize import UGVNotFound
from shared import errors as e
from shared.startup import TOKEN_REFUSED

# WebSocket close codes (RFC 6455 section 7.4.1, and 1013 from the IANA registry).
WS_UNSUPPORTED_DATA = 1003  # data the endpoint cannot take: fix what you send
WS_POLICY_VIOLATION = 1008  # refused by a rule (the token, the id, one connection per UGV)
WS_INTERNAL_ERROR = 1011  # the server failed
WS_TRY_AGAIN_LATER = 1013  # a passing condition: the same thing may work later
# Ours (4000-4999 are the application's): the token is not valid; the UGV and the
# camera stop on it, where a 1008 (an id in use, say) is retried.
WS_TOKEN_REFUSED = TOKEN_REFUSED  # 4401


class Codes(NamedTuple):
    http: int
    ws_close: int


BAD_INPUT = Codes(400, WS_UNSUPPORTED_DATA)
INVALID = Codes(422, WS_POLICY_VIOLATION)
CONFLICT = Codes(409, WS_POLICY_VIOLATION)
NOT_YET = Codes(409, WS_TRY_AGAIN_LATER)
UNAVAILABLE = Codes(503, WS_TRY_AGAIN_LATER)
OUR_FAULT = Codes(500, WS_INTERNAL_ERROR)

STATUS: dict[type[e.IspaceError], Codes] = {
    # input that cannot be used at all
    e.BadImage: BAD_INPUT,
    e.WireError: BAD_INPUT,
    e.BadMap: BAD_INPUT,
    e.UnreadableInput: BAD_INPUT,
    # well-formed, but a value out of its range
    e.InvalidParameter: INVALID,
    e.InvalidUGVId: INVALID,
    e.GoalOutOfBounds: INVALID,
    e.GoalOccupied: INVALID,
    e.StartOutOfBounds: INVALID,
    e.StartOccupied: INVALID,
    e.NoFreeSpace: INVALID,
    # refused by the current state
    e.GoalUnreachable: CONFLICT,
    s.GoalCancelled: CONFLICT,
    s.WorkspaceReplaced: CONFLICT,
    # the UGV client reads 1008 as "refused: retry slowly"
    s.UGVBusy: CONFLICT,
    # ... for now: send it again shortly
    s.NotReady: NOT_YET,
    s.WorkspaceBusy: NOT_YET,  # another upload is being processed
    s.ExportBusy: NOT_YET,  # another MCAP export is being made
    s.GoalRateLimited: Codes(429, WS_TRY_AGAIN_LATER),  # with Retry-After
    UGVNotFound: NOT_YET,  # not in the camera's view (yet)
    s.UnknownUGV: Codes(404, WS_POLICY_VIOLATION),
    s.NotFound: Codes(404, WS_POLICY_VIOLATION),
    s.NoRun: Codes(404, WS_POLICY_VIOLATION),
    s.NoPlan: Codes(404, WS_POLICY_VIOLATION),
    s.NoWorkspace: Codes(404, WS_POLICY_VIOLATION),
    s.NoLiveView: Codes(404, WS_POLICY_VIOLATION),
    # the request itself
    s.Unauthorized: Codes(401, WS_TOKEN_REFUSED),
    s.UploadTooLarge: Codes(413, WS_UNSUPPORTED_DATA),
    s.UnsupportedMediaType: Codes(415, WS_UNSUPPORTED_DATA),
    # the UGV cannot be driven now: its link is down or too slow
    s.UGVLinkDown: UNAVAILABLE,
    s.LinkTooSlow: UNAVAILABLE,
    s.PoseJumped: UNAVAILABLE,  # the camera shows it where it cannot be
    # the server's own failures
    s.StoreUnavailable: Codes(503, WS_INTERNAL_ERROR),
    e.SolverFailed: OUR_FAULT,
    e.ProcessNotReady: OUR_FAULT,
    s.InvalidTransition: OUR_FAULT,
}


def codes_of(err: e.IspaceError) -> Codes:
    """The entry of the nearest class in ``err``'s ancestry; a class missing from the
    table (the test forbids it) is treated by whose fault it is."""
    for cls in type(err).__mro__:
        if cls in STATUS:
            return STATUS[cls]
    return OUR_FAULT if err.fault == "local" else Codes(400, WS_POLICY_VIOLATION)


def status_of(err: e.IspaceError) -> int:
    return codes_of(err).http


def close_code_of(err: e.IspaceError) -> int:
    """The code to close a WebSocket with when ``err`` is why it is closed."""
    return codes_of(err).ws_close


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
    429: "Too many goals for this UGV just now: send it again after `Retry-After` seconds.",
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


def install(app: FastAPI) -> None:
    async def handle(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, e.IspaceError)
        # RFC 9110 section 11.6.1: a 401 names the scheme that would be accepted.
        headers = {"WWW-Authenticate": "Bearer"} if isinstance(exc, s.Unauthorized) else None
        if isinstance(exc, s.GoalRateLimited):  # RFC 6585 section 4: when to try again
            headers = {"Retry-After": str(max(1, math.ceil(exc.retry_after_s)))}
        return JSONResponse(
            {"error": exc.code, "detail": str(exc)}, status_code=status_of(exc), headers=headers
        )

    async def invalid(request: Request, exc: Exception) -> Response:
        # Say what is wrong without echoing the input back: it may hold NaN, which is
        # not JSON, or be large.
        assert isinstance(exc, RequestValidationError)
        refused = await token_refusal(request)
        if refused is not None:
            return await handle(request, refused)
        problems = [problem(err, exc.body) for err in exc.errors()[:5]]
        return JSONResponse(
            {"error": "invalid_request", "detail": "; ".join(problems)}, status_code=422
        )

    async def http_error(request: Request, exc: Exception) -> Response:
        # Every error body has the same shape: a code a program can test, and a detail.
        assert isinstance(exc, StarletteHTTPException)
        if exc.status_code == 400:  # FastAPI's own, for a body it cannot parse
            refused = await token_refusal(request)
            if refused is not None:
                return await handle(request, refused)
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


async def token_refusal(request: Request) -> s.Unauthorized | None:
    """The 401 for an operation that the OpenAPI document says needs the token, when
    the request lacks it. FastAPI parses a JSON body before it runs the route's
    dependencies, so without this a caller without the token would learn from a 422 or
    400 what the route takes."""
    method = request.method.lower()
    secured = False
    for template, operations in request.app.openapi().get("paths", {}).items():
        pattern, _, _ = compile_path(template)
        if pattern.match(request.url.path) and "security" in operations.get(method, {}):
            secured = True
    if not secured:
        return None
    try:
        require_token(request, await BEARER(request))
    except s.Unauthorized as refused:
        return refused
    return None


def problem(err: Mapping[str, Any], body: Any) -> str:
    """One validation error in words: where, and what is wrong there."""
    if err.get("type") == "json_invalid":
        return f"the body is not valid JSON: {_json_problem(err, body)}"
    where = ".".join(str(p) for p in err.get("loc", ()) if p != "body") or "body"
    return f"{where}: {err.get('msg', 'invalid')}"


def _json_problem(err: Mapping[str, Any], body: Any) -> str:
    """The parser's reason and where it stopped, as a line and column of the body
    (FastAPI gives the character offset, as the error's location)."""
    reason = str((err.get("ctx") or {}).get("error") or "it cannot be parsed")
    pos = next((p for p in reversed(err.get("loc", ())) if isinstance(p, int)), None)
    if pos is None or not isinstance(body, str) or not 0 <= pos <= len(body):
        return reason
    line = body.count("\n", 0, pos) + 1
    column = pos - body.rfind("\n", 0, pos)
    return f"{reason} at line {line} column {column}"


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


def amend_document(app: FastAPI, edit: Callable[[dict[str, Any]], None]) -> None:
    """Apply ``edit`` to the OpenAPI document whenever it is read, for what the routes'
    declarations cannot say: what comes from the server's settings, such as the map's
    extent. FastAPI caches the document, so ``edit`` must be idempotent."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        schema = generate()
        edit(schema)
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
