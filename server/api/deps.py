"""Shared route dependencies: the runtime and the bearer-token check."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, WebSocket, status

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


def require_token(request: Request) -> None:
    runtime: ServerRuntime = request.app.state.runtime
    if not token_ok(runtime.settings.token, bearer(request.headers.get("authorization"))):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "a valid bearer token is required (Authorization: Bearer $ISPACE_TOKEN)",
            headers={"WWW-Authenticate": "Bearer"},
        )


AuthDep = Depends(require_token)


def websocket_token_ok(ws: WebSocket) -> bool:
    """WebSockets take the token as a bearer header or a ``token`` query parameter
    (browsers cannot set headers on a WebSocket)."""
    runtime: ServerRuntime = ws.app.state.runtime
    presented = bearer(ws.headers.get("authorization")) or ws.query_params.get("token")
    return token_ok(runtime.settings.token, presented)
