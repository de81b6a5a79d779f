"""What the process commands (``ispace server``, ``ugv``, ``camera``) share as they start:
the rule for a server URL, the rule for a refusal that no retry can cure, and the
freeze of the start-up heap. Pure: it opens nothing.
"""

from __future__ import annotations

import argparse
import gc
from typing import Any
from urllib.parse import urlsplit, urlunsplit

from shared.errors import InvalidParameter

# http(s) is what a user copies from the dashboard's address bar; the WebSocket
# endpoints are on the same host and port.
WEBSOCKET_SCHEMES = {"ws": "ws", "wss": "wss", "http": "ws", "https": "wss"}
# RFC 6455 7.4.1: the server closes with "policy violation" when it refuses a peer for
# a reason that may pass (the UGV's id held by a live connection, a peer too slow).
POLICY_VIOLATION = 1008
# An application close code (RFC 6455 7.4.2 leaves 4000-4999 to applications; 4401
# echoes HTTP's 401): the token is not valid, and no retry can change that. A code, not
# a word in the reason: a UGV whose id contains "token" was once taken as refused.
TOKEN_REFUSED = 4401
# What a server before TOKEN_REFUSED said instead, with 1008: its exact words.
OLD_TOKEN_REFUSAL = "a valid token is required"
# What a server (or a proxy in front of it) answers a handshake without valid
# credentials.
AUTH_STATUSES = frozenset({401, 403})


def websocket_base(url: str, option: str = "--server") -> str:
    """The WebSocket base (``ws://HOST:PORT[/PATH]``) that ``url`` names.

    ``ws://`` and ``wss://`` are taken as they are, ``http://`` and ``https://`` become
    ``ws://`` and ``wss://``; anything else (another scheme, no scheme, no host, a bad
    port, a query) is refused with :class:`InvalidParameter`, in one line.
    """
    text = url.strip()
    example = "ws://127.0.0.1:8000"
    if "://" not in text:
        hint = f" (did you mean ws://{text}?)" if text else ""
        raise InvalidParameter(
            f"{option} must be a URL with a scheme, such as {example}; got {url!r}{hint}"
        )
    parts = urlsplit(text)
    scheme = parts.scheme.lower()
    if scheme not in WEBSOCKET_SCHEMES:
        raise InvalidParameter(
            f"{option}: the scheme {parts.scheme!r} is not one of ws, wss, http or https "
            f"(such as {example}); got {url!r}"
        )
    if not parts.hostname:
        raise InvalidParameter(f"{option}: no host in {url!r} (such as {example})")
    try:
        _ = parts.port  # raises on a port that is not a number in range
    except ValueError:
        raise InvalidParameter(
            f"{option}: the port in {url!r} is not a number from 0 to 65535"
        ) from None
    if parts.query or parts.fragment:
        raise InvalidParameter(f"{option}: {url!r} must not carry a query or a fragment")
    return urlunsplit((WEBSOCKET_SCHEMES[scheme], parts.netloc, parts.path.rstrip("/"), "", ""))


def handshake_refused_for_good(status: int) -> bool:
    """An HTTP status at the WebSocket handshake that a retry cannot change."""
    return status in AUTH_STATUSES


def close_refused_for_good(code: int | None, reason: str) -> bool:
    """A close that says the token is not valid: the server will refuse every retry.

    The server says so with :data:`TOKEN_REFUSED`; an older one closed with 1008 and a
    reason that begins with :data:`OLD_TOKEN_REFUSAL`. Other policy closes (the UGV's id
    held by a live connection, a peer too slow to read) may pass, so they are retried,
    whatever their reason's words (it quotes the UGV's id).
    """
    if code == TOKEN_REFUSED:
        return True
    return code == POLICY_VIOLATION and reason.startswith(OLD_TOKEN_REFUSAL)


def given(args: argparse.Namespace, **names: str) -> dict[str, Any]:
    """The options that were given on the command line (not None), by settings name:
    the others keep their settings' default or environment value."""
    return {
        key: getattr(args, attr) for key, attr in names.items() if getattr(args, attr) is not None
    }


def invalid_settings(err: Any) -> InvalidParameter:
    """A pydantic ``ValidationError`` of a process's settings (options and
    environment), as one line: each setting, with what is wrong with it."""
    problems = [
        f"{'.'.join(str(p) for p in e['loc']) or 'settings'}: {e['msg']}" for e in err.errors()
    ]
    return InvalidParameter("; ".join(problems) or str(err))


def freeze_startup_heap() -> None:
    """Move everything allocated so far (modules, compiled code, tables) out of the
    garbage collector's sight, so that a full collection walks only what the process
    allocates while it serves. Full collections over the start-up heap took 40-80 ms
    here (server, UGV and camera alike): a stall, were one to fall inside a run."""
    gc.collect()
    gc.freeze()
