"""The proxy's settings and the tc-style units they are written in; pure, no I/O.

``ProxyConfig`` is what the CLI builds, ``GET /`` shows and ``POST /`` patches. The
parsers read the units ``tc qdisc ... netem`` takes (``150ms``, ``25%``, ``1mbit``), so
a netem command line can be carried over as it is.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from shared.delay import DelaySpec
from shared.errors import InvalidParameter

Direction = Literal["client_to_upstream", "upstream_to_client"]
DIRECTIONS: tuple[Direction, Direction] = ("client_to_upstream", "upstream_to_client")
"""Both directions, in the order of their index in ``schedule.seeds_for``."""

BARE_DURATION_UNIT_S = 1e-3
"""A duration without a unit is in milliseconds, as tc-netem(8) says for delay and
jitter. (The generic tc(8) rule reads bare times as microseconds.)"""


# --------------------------------------------------------------------------- settings


class DirectionConfig(BaseModel):
    """What one direction of the link does to the bytes flowing through it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    delay: DelaySpec = DelaySpec()
    # At least 1 kbit/s: below that one 16 KiB chunk takes hours, and byte order keeps
    # everything after it waiting even once the rate is lifted.
    rate_bps: float | None = Field(None, ge=125.0, allow_inf_nan=False)
    """Bytes per second cap; ``None`` is unlimited."""
    loss: float = Field(0.0, ge=0.0, le=1.0)
    """Probability that a chunk is "lost" and so stalls for ``loss_stall_s``."""
    loss_stall_s: float = Field(0.2, ge=0.0, le=60.0)
    """What a lost segment costs TCP: roughly one minimum retransmission timeout."""


class Endpoint(BaseModel):
    """A TCP address to connect to."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str = Field(min_length=1)
    port: int = Field(ge=1, le=65535)


class ProxyConfig(BaseModel):
    """The upstream to forward to and what happens in each direction, set separately
    because real links (and the paper's camera/command paths) are asymmetric."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    upstream: Endpoint
    client_to_upstream: DirectionConfig = DirectionConfig()
    upstream_to_client: DirectionConfig = DirectionConfig()


M = TypeVar("M", bound=BaseModel)


def validated(model: type[M], data: object) -> M:
    """``model.model_validate(data)``, with failures as one-line ``InvalidParameter``s
    so the CLI and the control API can show them as they are. Strict: ``true`` or
    ``"0.1"`` for a number is a mistake to report, not a value to guess at."""
    try:
        return model.model_validate(data, strict=True)
    except ValidationError as err:
        raise InvalidParameter(describe_validation_error(err)) from None


def describe_validation_error(err: ValidationError) -> str:
    """One line naming each bad field by its dotted path, without echoing the input."""
    parts = []
    for item in err.errors(include_url=False, include_input=False):
        where = ".".join(str(p) for p in item["loc"]) or "value"
        parts.append(f"{where}: {item['msg']}")
    return "; ".join(parts)


def merge_settings(current: Mapping[str, Any], patch: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``patch`` into ``current`` so a partial update only names what changes
    (``{"client_to_upstream": {"delay": {"delay_s": 0.3}}}`` keeps the jitter)."""
    merged = dict(current)
    for key, value in patch.items():
        old = merged.get(key)
        if isinstance(old, Mapping) and isinstance(value, Mapping):
            merged[key] = merge_settings(old, value)
        else:
            merged[key] = value
    return merged


def updated_config(current: ProxyConfig, patch: object) -> ProxyConfig:
    """The settings after applying a control-API update, or ``InvalidParameter``.

    ``counters`` is read-only state and is ignored, so a client may post back what it
    got from ``GET /``; the upstream cannot change while connections point at it.
    """
    if not isinstance(patch, Mapping):
        raise InvalidParameter("the body must be a JSON object")
    settings = {k: v for k, v in patch.items() if k != "counters"}
    new = validated(ProxyConfig, merge_settings(current.model_dump(), settings))
    if new.upstream != current.upstream:
        raise InvalidParameter("upstream cannot be changed at runtime; restart the proxy")
    return new


# --------------------------------------------------------------------------- tc units

_NUMBER = r"([+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)"
_TIME_UNITS_S = {
    "": BARE_DURATION_UNIT_S,
    "s": 1.0,
    "sec": 1.0,
    "secs": 1.0,
    "ms": 1e-3,
    "msec": 1e-3,
    "msecs": 1e-3,
    "us": 1e-6,
    "usec": 1e-6,
    "usecs": 1e-6,
}
_PREFIXES = {"": 1.0, "k": 1e3, "m": 1e6, "g": 1e9, "t": 1e12}
_PREFIXES.update({"ki": 1024.0, "mi": 1024.0**2, "gi": 1024.0**3, "ti": 1024.0**4})
_RATE_UNITS_BYTES = {f"{p}bit": f / 8.0 for p, f in _PREFIXES.items()}
_RATE_UNITS_BYTES.update({f"{p}bps": f for p, f in _PREFIXES.items()})
_RATE_UNITS_BYTES[""] = 1.0 / 8.0  # tc: a bare rate is in bits per second


def _number_and_unit(text: str, what: str, example: str) -> tuple[float, str]:
    match = re.fullmatch(_NUMBER + r"\s*([a-zA-Z%]*)", text.strip())
    if match is None:
        raise InvalidParameter(f"{what} must be a number with a unit like {example}, got {text!r}")
    value = float(match.group(1))
    if not math.isfinite(value):  # 1e999 matches the pattern
        raise InvalidParameter(f"{what} must be finite, got {text!r}")
    if value < 0:
        raise InvalidParameter(f"{what} must not be negative, got {text!r}")
    return value, match.group(2).lower()


def parse_duration(text: str) -> float:
    """Seconds from a tc-style time: ``150ms``, ``0.15s``, ``150us``, ``150`` (= ms)."""
    value, unit = _number_and_unit(text, "a duration", "150ms or 0.15s")
    if unit not in _TIME_UNITS_S:
        raise InvalidParameter(
            f"unknown time unit {unit!r} in {text!r}; use s, ms or us (a bare number is ms)"
        )
    return value * _TIME_UNITS_S[unit]


def parse_percentage(text: str) -> float:
    """A fraction in [0, 1] from ``25%`` or ``0.25``."""
    value, unit = _number_and_unit(text, "a percentage", "25% or 0.25")
    if unit not in ("", "%"):
        raise InvalidParameter(f"a percentage ends in '%' or has no unit, got {text!r}")
    fraction = value / 100.0 if unit == "%" else value
    if fraction > 1.0:
        hint = f"; did you mean {text.strip()}%?" if unit == "" else ""
        raise InvalidParameter(f"a percentage must be at most 100% (1.0), got {text!r}{hint}")
    return fraction


def parse_rate(text: str) -> float:
    """Bytes per second from a tc-style rate: ``1mbit``, ``500kbit``, ``100kbps``.

    As in tc, ``bit`` units (and a bare number) are bits per second and ``bps`` units
    are bytes per second; k/m/g/t are powers of 1000 and ki/mi/gi/ti powers of 1024.
    """
    value, unit = _number_and_unit(text, "a rate", "1mbit or 100kbps")
    if unit not in _RATE_UNITS_BYTES:
        raise InvalidParameter(
            f"unknown rate unit {unit!r} in {text!r}; use bit, kbit, mbit, ... (bits/s) "
            "or bps, kbps, mbps, ... (bytes/s)"
        )
    rate = value * _RATE_UNITS_BYTES[unit]
    if rate <= 0:
        raise InvalidParameter(f"a rate must be positive, got {text!r}")
    return rate


def parse_endpoint(text: str, *, allow_port_zero: bool = False) -> tuple[str, int]:
    """``(host, port)`` from ``HOST:PORT`` or ``[IPV6]:PORT``."""
    match = re.fullmatch(r"\[([^\]]+)\]:(\d+)|([^:\[\]]+):(\d+)", text.strip())
    if match is None:
        raise InvalidParameter(f"an address must be HOST:PORT, got {text!r}")
    host = match.group(1) or match.group(3)
    port = int(match.group(2) or match.group(4))
    lowest = 0 if allow_port_zero else 1
    if not lowest <= port <= 65535:
        raise InvalidParameter(f"a port must be {lowest}..65535, got {port} in {text!r}")
    return host, port


def format_address(host: str, port: int) -> str:
    """``HOST:PORT``, with an IPv6 host in brackets (the form ``parse_endpoint`` reads)."""
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
