"""Scenario files: the one description of a changing workspace (pure: no I/O but
:func:`load_scenario`, which only reads the file it is given).

A scenario is JSON in world meters (REP-103: origin bottom-left, x right, y up, angles in
degrees counter-clockwise), as ``--start``/``--goal`` take them::

    {"name": "crossing", "size_m": [4.0, 3.0], "pixels": [320, 240],
     "obstacles": [{"box": [cx, cy, w, h]}, {"disc": [cx, cy, r]},
                   {"polygon": [[x, y], [x, y], [x, y]]}],
     "movers": [{"disc": r, "path": [[t_s, x, y], ...]},
                {"box": [w, h], "path": [[t_s, x, y], ...]}],
     "ugvs": [{"id": "ugv1", "start": [x, y, theta_deg], "goal": [x, y]}]}

Its keys are a contract that other tools read: add keys, never rename them. Unknown keys
and malformed values are refused with an InvalidParameter naming the key.

What a file may ask for is bounded by what the rest of the system accepts, and by the
work one frame may cost (docs/live-world.md, "Limits"): ``pixels`` at most the server's
default pixel cap (:data:`shared.limits.MAX_WORKSPACE_PIXELS`) and square, fine
enough for markers when a UGV carries one; at most :data:`MAX_MOVERS` movers, each no
larger than the workspace and all of them together covering no more than it (so that
drawing them costs at most one fill of the frame); a start heading within a turn.
"""

from __future__ import annotations

import bisect
import itertools
import math
from pathlib import Path
from typing import Annotated, Any, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PrivateAttr,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)

from shared.errors import InvalidParameter, InvalidUGVId, UnreadableInput
from shared.files import parse_json, read_input
from shared.geometry import GridGeometry
from shared.ids import check_ugv_id
from shared.limits import MAX_HEADING_DEG, MAX_WORKSPACE_PIXELS, too_coarse_for_markers

MAX_SCENARIO_BYTES = 1024 * 1024
MAX_MOVERS = 100
Meters = Annotated[float, Field(allow_inf_nan=False, ge=-1e4, le=1e4)]
Positive = Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1e4)]
Point = tuple[Meters, Meters]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Box(_Strict):
    """An axis-aligned box ``[cx, cy, w, h]``."""

    box: tuple[Meters, Meters, Positive, Positive]


class Disc(_Strict):
    """A disc ``[cx, cy, r]``."""

    disc: tuple[Meters, Meters, Positive]


class Polygon(_Strict):
    """A simple polygon, at least three ``[x, y]`` corners."""

    polygon: list[Point] = Field(min_length=3, max_length=1000)


def _shape(*shapes: str) -> Any:
    """Which of ``shapes`` an entry is, by the one shape key it has (None: none, or
    several): a union tag, so that an error names the shape the author wrote."""

    def tag(value: Any) -> str | None:
        keys = [k for k in shapes if isinstance(value, dict) and k in value]
        return f"<{keys[0]}>" if len(keys) == 1 else None

    return tag


Obstacle = Annotated[
    Annotated[Box, Tag("<box>")]
    | Annotated[Disc, Tag("<disc>")]
    | Annotated[Polygon, Tag("<polygon>")],
    Discriminator(
        _shape("box", "disc", "polygon"),
        custom_error_type="shape",
        custom_error_message="an obstacle is one of box [cx, cy, w, h], disc [cx, cy, r] "
        "or polygon [[x, y], ...]",
    ),
]


class _Mover(_Strict):
    """A shape whose centre follows ``path``: keyframes ``[t_s, x, y]``, linear between
    them, held before the first and after the last."""

    path: list[tuple[Annotated[float, Field(ge=0, le=1e6)], Meters, Meters]] = Field(
        min_length=1, max_length=10_000
    )
    _times: list[float] = PrivateAttr(default_factory=list)

    def model_post_init(self, context: Any, /) -> None:
        # Looked up on every frame, for every mover: found by bisection, not rebuilt.
        self._times = [k[0] for k in self.path]

    @field_validator("path")
    @classmethod
    def _rising(cls, path: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
        times = [k[0] for k in path]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError("keyframe times [t_s, x, y] must rise strictly")
        return path

    def center_at(self, t_s: float) -> tuple[float, float]:
        """Where the centre is ``t_s`` seconds after the run started."""
        i = bisect.bisect_right(self._times, t_s)
        if i == 0:
            return self.path[0][1], self.path[0][2]
        if i == len(self.path):
            return self.path[-1][1], self.path[-1][2]
        (t0, x0, y0), (t1, x1, y1) = self.path[i - 1], self.path[i]
        a = (t_s - t0) / (t1 - t0)
        return x0 + a * (x1 - x0), y0 + a * (y1 - y0)

    def speed_at(self, t_s: float) -> float:
        """Its speed at ``t_s`` (m/s): that of the segment it is on, 0 when it holds."""
        i = bisect.bisect_right(self._times, t_s)
        if i == 0 or i == len(self.path):
            return 0.0
        (t0, x0, y0), (t1, x1, y1) = self.path[i - 1], self.path[i]
        return math.hypot(x1 - x0, y1 - y0) / (t1 - t0)


class DiscMover(_Mover):
    disc: Positive  # its radius

    @property
    def extent_m(self) -> tuple[float, float]:
        return 2 * self.disc, 2 * self.disc

    @property
    def area_m2(self) -> float:
        return math.pi * self.disc**2


class BoxMover(_Mover):
    box: tuple[Positive, Positive]  # its width and height

    @property
    def extent_m(self) -> tuple[float, float]:
        return self.box

    @property
    def area_m2(self) -> float:
        return self.box[0] * self.box[1]


Mover = Annotated[
    Annotated[DiscMover, Tag("<disc>")] | Annotated[BoxMover, Tag("<box>")],
    Discriminator(
        _shape("disc", "box"),
        custom_error_type="shape",
        custom_error_message="a mover is a disc (its radius) or a box ([w, h]), with a path",
    ),
]


class UGVEntry(_Strict):
    id: str
    start: tuple[
        Meters,
        Meters,
        Annotated[float, Field(allow_inf_nan=False, ge=-MAX_HEADING_DEG, le=MAX_HEADING_DEG)],
    ]
    goal: Point
    # The ArUco marker on its top (shared.markers); default: its place in the list when
    # the scenario has several UGVs, none (the disc marking) for a single one.
    marker: int | None = Field(None, ge=0, le=15)

    @field_validator("id")
    @classmethod
    def _id(cls, ugv_id: str) -> str:
        try:
            return check_ugv_id(ugv_id)
        except InvalidUGVId as err:
            raise ValueError(str(err)) from None


class Scenario(_Strict):
    name: str = Field(min_length=1, max_length=64)
    size_m: tuple[Positive, Positive] = (4.0, 3.0)
    pixels: tuple[Annotated[int, Field(ge=16, le=4096)], Annotated[int, Field(ge=16, le=4096)]] = (
        320,
        240,
    )
    obstacles: list[Obstacle] = Field(default_factory=list, max_length=10_000)
    movers: list[Mover] = Field(default_factory=list, max_length=MAX_MOVERS)
    ugvs: list[UGVEntry] = Field(min_length=1, max_length=16)

    @model_validator(mode="after")
    def _distinct_ids(self) -> Self:
        ids = [u.id for u in self.ugvs]
        if len(set(ids)) != len(ids):
            raise ValueError(f"UGV ids must differ: {ids}")
        return self

    @model_validator(mode="after")
    def _camera(self) -> Self:
        """Pixels the server plans on, square, and fine enough for the UGVs' markers."""
        width, height = self.pixels
        if width * height > MAX_WORKSPACE_PIXELS:
            raise ValueError(
                f"pixels: {width} x {height} is {width * height} px; the server plans on at "
                f"most {MAX_WORKSPACE_PIXELS} px by default (ISPACE_SERVER_MAX_WORKSPACE_PIXELS) "
                "and refuses every larger frame: 1280 x 960 at most for a 4 x 3 m workspace"
            )
        try:
            geometry = GridGeometry.from_workspace_size(height, width, self.size_m)
        except InvalidParameter as err:
            raise ValueError(f"pixels: {err}") from None
        marked = len(self.ugvs) > 1 or any(u.marker is not None for u in self.ugvs)
        coarse = too_coarse_for_markers(geometry) if marked else None
        if coarse is not None:
            raise ValueError(f"pixels: its UGVs carry ArUco markers, but {coarse}")
        return self

    @model_validator(mode="after")
    def _movers_fit(self) -> Self:
        """Movers no larger than the workspace, and together no larger than it: drawing
        them costs at most about one fill of the frame."""
        w_m, h_m = self.size_m
        for k, mover in enumerate(self.movers):
            mw, mh = mover.extent_m
            if mw > w_m or mh > h_m:
                raise ValueError(
                    f"movers[{k}]: a {mw:g} x {mh:g} m mover is larger than the {w_m:g} x "
                    f"{h_m:g} m workspace"
                )
        covered = sum(m.area_m2 for m in self.movers)
        if covered > w_m * h_m:
            raise ValueError(
                f"movers: together they cover {covered:.3g} m2, more than the workspace's "
                f"{w_m * h_m:.3g} m2"
            )
        return self


def _where(loc: tuple[int | str, ...]) -> str:
    """A pydantic location as a person reads it: ``obstacles[1].box``. The unions' tags
    are left out: the user wrote keys, not tags."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part.startswith("<"):  # a union's tag
            continue
        else:
            out += f".{part}" if out else str(part)
    return out


def parse_scenario(raw: Any) -> Scenario:
    """A scenario from parsed JSON; InvalidParameter naming the first bad key."""
    try:
        return Scenario.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = _where(tuple(first.get("loc", ())))
        message = str(first.get("msg", "invalid")).removeprefix("Value error, ")
        raise InvalidParameter(f"scenario: {where + ': ' if where else ''}{message}") from None


def load_scenario(path: Path) -> Scenario:
    """Read and check a scenario file (at most 1 MiB read, whatever its reported size)."""
    data = read_input(path, "a scenario", MAX_SCENARIO_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UnreadableInput(f"{path}: cannot be read ({exc})") from None
    try:
        raw = parse_json(text, "a scenario")
    except InvalidParameter as err:
        raise InvalidParameter(f"{path}: {err}") from None
    return parse_scenario(raw)
