"""The wire format between camera, server and UGV: a pure codec, no sockets.

* Camera -> server, binary: a 16-byte header (magic ``ISF1``, ``seq`` uint32, capture
  time float64 seconds, big-endian) followed by the JPEG bytes.
* Server <-> UGV, JSON text: velocity commands one way, acknowledgements the other, and
  error messages either way. Every message is validated with pydantic: unknown fields,
  wrong types, NaN and infinity are refused with a :class:`WireError` that says why.
* Server <-> camera, JSON text: clock-sync exchanges (:class:`SyncMsg`), so that the
  server can put capture times on its own clock.
"""

from __future__ import annotations

import json
import struct
from enum import StrEnum
from typing import Annotated, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from shared.errors import WireError as WireError  # defined there, raised here

FRAME_MAGIC = b"ISF1"
_HEADER = struct.Struct("!4sId")
FRAME_HEADER_BYTES = _HEADER.size
MAX_FRAME_BYTES = 2 * 1024 * 1024
MAX_JSON_BYTES = 4096
MAX_ABS_TIME_S = 1e10  # a clock reading within ~300 years of 1970


def encode_frame(seq: int, t_capture: float, jpeg: bytes) -> bytes:
    return _HEADER.pack(FRAME_MAGIC, seq & 0xFFFFFFFF, t_capture) + jpeg


def decode_frame(data: bytes) -> tuple[int, float, bytes]:
    """(seq, capture time, JPEG bytes) of a binary camera frame."""
    if len(data) > MAX_FRAME_BYTES:
        raise WireError(f"frame of {len(data)} bytes exceeds the {MAX_FRAME_BYTES}-byte limit")
    if len(data) <= FRAME_HEADER_BYTES:
        raise WireError(f"frame of {len(data)} bytes is shorter than its header")
    magic, seq, t_capture = _HEADER.unpack_from(data)
    if magic != FRAME_MAGIC:
        raise WireError("frame does not start with the ISF1 magic: not a camera frame")
    if not abs(t_capture) <= MAX_ABS_TIME_S:  # NaN fails this too
        raise WireError(f"frame capture time {t_capture!r} is not a clock reading")
    return int(seq), float(t_capture), data[FRAME_HEADER_BYTES:]


Finite = Annotated[float, Field(allow_inf_nan=False)]
# Bounds that keep arithmetic on what a peer sends sane: a clock reading within ~300
# years of 1970, a position within 10 km, a heading within 100 rad.
Timestamp = Annotated[float, Field(ge=-MAX_ABS_TIME_S, le=MAX_ABS_TIME_S, allow_inf_nan=False)]
Coordinate = Annotated[float, Field(ge=-1e4, le=1e4, allow_inf_nan=False)]
Heading = Annotated[float, Field(ge=-100.0, le=100.0, allow_inf_nan=False)]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CommandMsg(_Message):
    """A velocity command (Twist-like) for one frame.

    ``ack_seq`` and ``t_ack_recv`` echo the newest acknowledgement the server has had
    (its seq, and when it arrived on the server's clock). With the command's own send
    and receive times and the acknowledgement's send time, that is one NTP exchange
    (RFC 5905 section 8) for the UGV: the UGV learns the server's clock from the
    commands it is sent, with no messages of its own.
    """

    type: Literal["cmd"] = "cmd"
    seq: int = Field(ge=0)
    t_capture: Timestamp
    t_sent: Timestamp
    linear_x: Finite
    angular_z: Finite
    gain: Finite = 1.0
    ack_seq: int | None = Field(None, ge=0)
    t_ack_recv: Timestamp | None = None


class Verdict(StrEnum):
    """The UGV's judgement of a command, carried by its acknowledgement; both sides
    compare against these members, never against strings."""

    ACCEPTED = "accepted"
    OUT_OF_ORDER = "out_of_order"
    STALE = "stale"  # may be older than the UGV's limit
    UNSYNCED = "unsynced"  # its age cannot be told yet: the clock sync is not complete


class AckMsg(_Message):
    """The UGV's acknowledgement: when it received and applied command ``seq``.

    ``true_x/true_y/true_theta`` are the simulated UGV's true pose (for scoring only).
    ``verdict`` says why a command was not accepted (``stale``: older than the UGV's
    limit; ``unsynced``: its age cannot be told yet; ``out_of_order``), and ``age_s``
    is the UGV's bound on the command's age when it arrived.
    """

    type: Literal["ack"] = "ack"
    seq: int = Field(ge=0)
    t_recv: Timestamp
    t_apply: Timestamp
    accepted: bool = True
    verdict: Verdict | None = None
    age_s: Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)] | None = None
    true_x: Coordinate | None = None
    true_y: Coordinate | None = None
    true_theta: Heading | None = None

    @model_validator(mode="after")
    def _applied_after_received(self) -> Self:
        if self.t_apply < self.t_recv:
            raise ValueError("t_apply is before t_recv: a command is applied after it arrives")
        return self


class ErrorMsg(_Message):
    type: Literal["error"] = "error"
    code: str = Field(max_length=64)
    message: str = Field(max_length=1000)


class PoseMsg(_Message):
    """A true pose (simulation only), as published by the UGV for the camera."""

    type: Literal["pose"] = "pose"
    t: Finite
    x: Finite
    y: Finite
    theta: Finite
    linear_x: Finite = 0.0
    angular_z: Finite = 0.0
    # Which UGV this is and the marker on its top (``shared.markers``), so that a camera
    # that follows several UGVs draws each with its own; None: the single-UGV marking.
    id: str | None = Field(None, max_length=32)
    marker: int | None = Field(None, ge=0, le=49)


class SyncMsg(_Message):
    """A clock-sync exchange (RFC 5905 on-wire): the server sends ``t1``; the peer
    answers with ``t1`` echoed and its receive and send times ``t2``, ``t3``."""

    type: Literal["sync"] = "sync"
    t1: Timestamp
    t2: Timestamp | None = None
    t3: Timestamp | None = None


AnyMessage = CommandMsg | AckMsg | ErrorMsg | PoseMsg | SyncMsg
Message = Annotated[AnyMessage, Field(discriminator="type")]
_ADAPTER: TypeAdapter[AnyMessage] = TypeAdapter(Message)


def decode_json(text: str | bytes) -> AnyMessage:
    """Parse and validate one JSON message; WireError with the reason otherwise."""
    if len(text) > MAX_JSON_BYTES:
        raise WireError(f"message of {len(text)} bytes exceeds the {MAX_JSON_BYTES}-byte limit")
    try:
        raw = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise WireError(f"message is not valid JSON: {exc}") from None
    except RecursionError:  # "[[[[..." within the size limit
        raise WireError("message is nested too deeply to be a wire message") from None
    try:
        return _ADAPTER.validate_python(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "message"
        raise WireError(f"invalid message ({where}: {first.get('msg')})") from None


def encode_json(msg: _Message) -> str:
    return msg.model_dump_json()
