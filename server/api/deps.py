"""Shared route dependencies: the runtime and the bearer-token check."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Request, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.errors import Unauthorized
from server.runtime import ServerRuntime


def get_runtime(request: Request) -> ServerRuntime:
    runtime: ServerRuntime = request.app.state.runtime
    return runtime


RuntimeDep = Annotated[ServerRuntime, Depends(get_runtime)]


def token_ok(expected: str, presented: str | None) -> bool:
    """Constant-time comparison; an empty expected token never matches."""
    if not expected or presented is None:
        return False
    return hmac.compare_digest(expected.encode(), presented.encode())


def bearer(value: str | None) -> str | None:
    if value and value.lower().startswith("bearer "):
        return value[7:].strip()
    return None


# Declares the scheme in the OpenAPI document (components.securitySchemes, and `security`
# on every operation that depends on it). auto_error=False: FastAPI's own refusal would be
# a 403 or a {"detail": ...} body; the refusal below keeps our {error, detail} shape.
BEARER = HTTPBearer(
    auto_error=False,
    scheme_name="bearerToken",
    description="The server's token, as given in ISPACE_TOKEN: `Authorization: Bearer <token>`.",
)
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]


def require_token(request: Request, credentials: Credentials) -> None:
    runtime: ServerRuntime = request.app.state.runtime
    presented = credentials.credentials if credentials is not None else None
    if not token_ok(runtime.settings.token, presented):
        raise Unauthorized("a valid bearer token is required (Authorization: Bearer $ISPACE_TOKEN)")


# Applied to whole routers (every /api route, and /metrics where configured), not per
# route: a route added later cannot forget it.
AuthDep = Depends(require_token)


def websocket_token_presented(ws: WebSocket) -> str | None:
    """The token a WebSocket client gave: as a bearer header or a ``token`` query
    parameter (browsers cannot set headers on a WebSocket)."""
    return bearer(ws.headers.get("authorization")) or ws.query_params.get("token")


def websocket_token_ok(ws: WebSocket) -> bool:
    """Whether a WebSocket client gave the server's token (see
    :func:`websocket_token_presented`)."""
    runtime: ServerRuntime = ws.app.state.runtime
    return token_ok(runtime.settings.token, websocket_token_presented(ws))
