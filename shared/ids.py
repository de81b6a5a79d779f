"""The one rule for UGV ids, wherever an id is accepted: the UGV's settings, the server's
WebSocket endpoint and its HTTP routes.

An id is 1 to 32 ASCII letters, digits, ``-`` or ``_``. It goes into URLs
(``/ws/ugv/{id}``, ``/api/ugvs/{id}``), log lines and the run store, so it must need no
escaping, and every part of the system must agree on it: an id one part accepts and
another refuses would name a UGV that can drive but never be addressed.
"""

from __future__ import annotations

import re

from shared.errors import InvalidUGVId

UGV_ID_MAX_LENGTH = 32
# Spelled out, not \w: \w takes any Unicode letter or digit (é, ٣).
UGV_ID_CHARS = "A-Za-z0-9_-"
UGV_ID_PATTERN = rf"^[{UGV_ID_CHARS}]{{1,{UGV_ID_MAX_LENGTH}}}$"
"""The rule as a regular expression, for pydantic and the OpenAPI document."""
UGV_ID_RULE = f"a UGV id is 1 to {UGV_ID_MAX_LENGTH} ASCII letters, digits, '-' or '_'"
"""The rule in words, for help texts and refusals."""

_UGV_ID = re.compile(rf"[{UGV_ID_CHARS}]{{1,{UGV_ID_MAX_LENGTH}}}")
_SHOWN = 40  # at most this much of a refused id, escaped, in the message


def is_ugv_id(value: str) -> bool:
    return _UGV_ID.fullmatch(value) is not None


def check_ugv_id(value: str) -> str:
    """``value`` if it is a UGV id; :class:`InvalidUGVId` saying why otherwise.

    The message is ASCII and short whatever ``value`` is (a WebSocket close reason is
    at most 123 bytes), so the refused id is shown escaped and cut."""
    if is_ugv_id(value):
        return value
    shown = ascii(value)
    if len(shown) > _SHOWN:
        shown = shown[: _SHOWN - 3] + "..."
    raise InvalidUGVId(f"{UGV_ID_RULE}: {shown} is not one")
