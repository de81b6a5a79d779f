"""Our data as Foxglove's messages: the one implementation of each conversion, shared by
the live publisher and the MCAP export, so that a live view and a recording of the same
run cannot disagree (pure: builds messages, sends nothing).

Frames (REP-103, as DESIGN.md section 3): ``world`` is the workspace, origin at its
bottom-left corner, x right, y up, z out of the floor. Each UGV has a frame at its
estimated pose (``ugv1``) and one at its true pose (``ugv1/truth``), both children of
``world`` in the ``foxglove.FrameTransform`` tree. The camera's image has the frame
``camera`` (the Image panel needs none).

Grids are in ``world``: their origin is the workspace's corner, so their first data row
is the image's bottom row (the pixel frame's rows grow downward, y grows upward).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from foxglove.messages import (
    Color,
    CompressedImage,
    FrameTransform,
    Grid,
    PackedElementField,
    PackedElementFieldNumericType,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector2,
    Vector3,
)

WORLD = "world"
CAMERA = "camera"

# Topics: the workspace's, then each UGV's under /ugv/ID/.
CAMERA_TOPIC = "/camera"
MAP_TOPIC = "/map"
STATUS_TOPIC = "/status"
TF_TOPIC = "/tf"
POSE, TRUE_POSE, COMMAND, DELAYS = "pose", "true_pose", "command", "delays"
FIELD, IDEAL_PATH, REFERENCE = "field", "ideal_path", "reference"

REFERENCE_SIZE_M = 0.04  # the sphere drawn at the reference point
REFERENCE_COLOR = Color(r=1.0, g=0.55, b=0.0, a=1.0)
GOAL_COLOR = Color(r=0.1, g=0.8, b=0.2, a=1.0)


def ugv_topic(ugv_id: str, name: str) -> str:
    """The topic of one of a UGV's channels, such as ``/ugv/ugv1/pose``."""
    return f"/ugv/{ugv_id}/{name}"


def ugv_frame(ugv_id: str) -> str:
    """The UGV's frame at its estimated pose (what the server steers by)."""
    return ugv_id


def truth_frame(ugv_id: str) -> str:
    """The UGV's frame at its true pose (from the simulation; None on a real UGV)."""
    return f"{ugv_id}/truth"


def nanoseconds(t_s: float) -> int:
    """Unix seconds as the integer nanoseconds MCAP and the protocol carry."""
    return round(t_s * 1e9)


def timestamp(t_s: float) -> Timestamp:
    sec = math.floor(t_s)
    return Timestamp(sec, min(999_999_999, round((t_s - sec) * 1e9)))


def _yaw(theta: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def _pose(x: float, y: float, theta: float) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=0.0), orientation=_yaw(theta))


def pose_in_frame(x: float, y: float, theta: float, t_s: float) -> PoseInFrame:
    """A Pose2D (x, y, theta) in ``world``."""
    return PoseInFrame(timestamp=timestamp(t_s), frame_id=WORLD, pose=_pose(x, y, theta))


def frame_transform(child: str, x: float, y: float, theta: float, t_s: float) -> FrameTransform:
    """``child``'s place in ``world``: a Pose2D as a transform of the tree."""
    return FrameTransform(
        timestamp=timestamp(t_s),
        parent_frame_id=WORLD,
        child_frame_id=child,
        translation=Vector3(x=x, y=y, z=0.0),
        rotation=_yaw(theta),
    )


def compressed_image(jpeg: bytes, t_s: float) -> CompressedImage:
    """A camera frame as it came (JPEG): passed through, never re-encoded."""
    return CompressedImage(timestamp=timestamp(t_s), frame_id=CAMERA, data=jpeg, format="jpeg")


def _grid(
    cells: npt.NDArray[Any],
    names: tuple[str, ...],
    kind: PackedElementFieldNumericType,
    resolution_m: float,
    t_s: float,
) -> Grid:
    """A grid in ``world`` of ``cells`` (H, W, fields) in the pixel frame's order."""
    _, width, count = cells.shape
    size = cells.dtype.itemsize
    data = np.ascontiguousarray(cells[::-1]).tobytes()  # first row: the bottom (y = 0)
    return Grid(
        timestamp=timestamp(t_s),
        frame_id=WORLD,
        pose=_pose(0.0, 0.0, 0.0),
        column_count=width,
        cell_size=Vector2(x=resolution_m, y=resolution_m),
        row_stride=width * count * size,
        cell_stride=count * size,
        fields=[
            PackedElementField(name=name, offset=k * size, type=kind)
            for k, name in enumerate(names)
        ],
        data=data,
    )


MAP_FIELDS = ("obstacle", "blocked")


def map_grid(
    obstacles: npt.NDArray[np.bool_],
    free: npt.NDArray[np.bool_],
    resolution_m: float,
    t_s: float,
) -> Grid:
    """The obstacle map: ``obstacle`` is 1 on what the camera sees as an obstacle,
    ``blocked`` is 1 where the robot's centre may not be (the configuration space: the
    obstacles grown by its radius, and the border). uint8 cells."""
    cells = np.stack((obstacles, ~free), axis=-1).astype(np.uint8)
    return _grid(cells, MAP_FIELDS, PackedElementFieldNumericType.Uint8, resolution_m, t_s)


FIELD_FIELDS = ("log_u", "guidance_x", "guidance_y")


def field_grid(
    log_u: npt.NDArray[np.float64],
    directions: npt.NDArray[np.float64],
    resolution_m: float,
    t_s: float,
) -> Grid:
    """The harmonic field of a plan: ``log_u`` (ln u, NaN where u = 0: obstacles and
    cells cut off from the goal), and the guidance vector V of eq. (6) as its two world
    components ``guidance_x``, ``guidance_y`` (0 where there is none). float32 cells:
    ln u lies between about -1e5 and 0, well inside float32's range."""
    height, width = log_u.shape
    cells = np.empty((height, width, 3), np.float32)
    cells[..., 0] = np.where(np.isfinite(log_u), log_u, np.nan)
    cells[..., 1] = directions[..., 1]  # dcol: along +x
    cells[..., 2] = -directions[..., 0]  # drow grows downward, y upward
    return _grid(cells, FIELD_FIELDS, PackedElementFieldNumericType.Float32, resolution_m, t_s)


def ideal_path(path: npt.NDArray[np.float64], t_s: float) -> PosesInFrame:
    """The ideal path (the delta-L = 1 streamline, (N, 2) meters) as poses in
    ``world``, each heading along the path (the last one keeps its predecessor's)."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    steps = np.diff(path, axis=0)
    headings = np.arctan2(steps[:, 1], steps[:, 0])
    if len(path):
        headings = np.append(headings, headings[-1] if len(headings) else 0.0)
    return PosesInFrame(
        timestamp=timestamp(t_s),
        frame_id=WORLD,
        poses=[
            _pose(float(x), float(y), float(h)) for (x, y), h in zip(path, headings, strict=True)
        ],
    )


def reference_scene(
    ugv_id: str,
    reference_xy: tuple[float, float] | None,
    goal_xy: tuple[float, float] | None,
    t_s: float,
) -> SceneUpdate:
    """Where the controller steers (the reference point) and the goal, as spheres in
    ``world``; a point that is gone (no run, or not navigating) is deleted."""
    entities, deletions = [], []
    for name, xy, color, size in (
        ("reference", reference_xy, REFERENCE_COLOR, REFERENCE_SIZE_M),
        ("goal", goal_xy, GOAL_COLOR, 2 * REFERENCE_SIZE_M),
    ):
        entity_id = f"{ugv_id}/{name}"
        if xy is None:
            deletions.append(
                SceneEntityDeletion(
                    timestamp=timestamp(t_s), type=SceneEntityDeletionType.MatchingId, id=entity_id
                )
            )
            continue
        entities.append(
            SceneEntity(
                timestamp=timestamp(t_s),
                frame_id=WORLD,
                id=entity_id,
                spheres=[
                    SpherePrimitive(
                        pose=_pose(xy[0], xy[1], 0.0),
                        size=Vector3(x=size, y=size, z=size),
                        color=color,
                    )
                ],
            )
        )
    return SceneUpdate(deletions=deletions, entities=entities)


# -- JSON channels, each with its JSON schema ----------------------------------------
_NUMBER = {"type": ["number", "null"]}

COMMAND_SCHEMA: dict[str, Any] = {
    "title": "ispace.Command",
    "description": "The velocity command sent for a control step (a Twist and its GSM gain)",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "linear_x": {"type": "number", "description": "m/s"},
        "angular_z": {"type": "number", "description": "rad/s"},
        "gain": {"type": "number", "description": "the GSM's gain, 0 to 1"},
        "t_capture": {"type": "number", "description": "the frame's capture, Unix s"},
        "t_sent": {"type": "number", "description": "Unix s"},
    },
    "required": ["seq", "linear_x", "angular_z", "gain"],
}

DELAYS_SCHEMA: dict[str, Any] = {
    "title": "ispace.Delays",
    "description": "How late the control step was, in seconds (null: not measured)",
    "type": "object",
    "properties": {
        "loop_delay_s": _NUMBER,
        "rtt_s": _NUMBER,
        "camera_latency_s": _NUMBER,
        "processing_s": _NUMBER,
        "state": {"type": ["string", "null"]},
    },
}

STATUS_SCHEMA: dict[str, Any] = {
    "title": "ispace.Status",
    "description": "The server's status: each UGV's status as GET /api/ugvs/{id} gives it "
    "(state, pose, goal, command, delays, live world, ...)",
    "type": "object",
    "properties": {
        "t": {"type": "number"},
        "workspace": {"type": ["object", "null"]},
        "camera_connected": {"type": "boolean"},
        "ugvs": {"type": "array", "items": {"type": "object"}},
    },
}


def command_json(
    seq: int,
    linear_x: float,
    angular_z: float,
    gain: float,
    t_sent: float | None = None,
    t_capture: float | None = None,
) -> dict[str, Any]:
    out: dict[str, Any] = {"seq": seq, "linear_x": linear_x, "angular_z": angular_z, "gain": gain}
    if t_sent is not None:
        out["t_sent"] = t_sent
    if t_capture is not None:
        out["t_capture"] = t_capture
    return out


def delays_json(
    loop_delay_s: float | None,
    rtt_s: float | None,
    camera_latency_s: float | None,
    processing_s: float | None,
    state: str | None,
) -> dict[str, Any]:
    return {
        "loop_delay_s": loop_delay_s,
        "rtt_s": rtt_s,
        "camera_latency_s": camera_latency_s,
        "processing_s": processing_s,
        "state": state,
    }
