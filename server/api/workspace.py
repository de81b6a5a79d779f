from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import cv2
import numpy as np
from fastapi import APIRouter, Request, Response

from server.api.arrows import field_arrows
from server.api.deps import RuntimeDep
from server.api.errors import error_responses
from server.errors import NoWorkspace, UnsupportedMediaType, UploadTooLarge
from server.planning.interfaces import FieldPlan
from server.settings import ServerSettings
from server.status import UploadSummary, WorkspaceInfo
from server.vision.obstacles import ObstacleMap, smallest_image
from shared.errors import BadImage

# Under /api: the token dependency is the parent router's (server.app).
router = APIRouter(prefix="/workspace", tags=["workspace"])
IMAGE_TYPES = {"image/png", "image/jpeg"}
BINARY = {"schema": {"type": "string", "format": "binary"}}


class PNGResponse(Response):
    # As the response_class of a route, it documents the 200 body as image/png.
    media_type = "image/png"


# response_class alone documents image/png with no schema; this says it is binary, and
# that a missing workspace is a 404 with the usual error body.
IMAGE_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"description": "A PNG image", "content": {"image/png": BINARY}},
    **error_responses(404),
}


@router.put(
    "",
    response_model=UploadSummary,
    responses=error_responses(400, 409, 413, 415, 422, 500),
    # The route reads the raw body itself (to cap it while it streams), so FastAPI
    # cannot see it: describe it here.
    openapi_extra={
        "requestBody": {
            "required": True,
            "description": "An image of the empty workspace, as the camera sees it",
            "content": {kind: BINARY for kind in sorted(IMAGE_TYPES)},
        }
    },
)
async def upload(request: Request, runtime: RuntimeDep) -> UploadSummary:
    """Upload an empty-workspace image (PNG or JPEG): edges, obstacles and the field's
    factorization are computed from it. A bad upload leaves the previous one in place."""
    kind = (request.headers.get("content-type") or "").split(";")[0].strip().lower()
    if kind not in IMAGE_TYPES:
        raise UnsupportedMediaType(
            f"content type {kind or 'missing'}: send image/png or image/jpeg"
        )
    declared = request.headers.get("content-length")
    limit = runtime.settings.max_upload_bytes
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise UploadTooLarge(f"upload of {declared} bytes exceeds the {limit}-byte limit")
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            raise UploadTooLarge(f"upload exceeds the {limit}-byte limit")
    return await runtime.upload_workspace(bytes(body))


def upload_document(settings: ServerSettings) -> Callable[[dict[str, Any]], None]:
    """States in the OpenAPI document which images the upload takes, with this server's
    numbers: what a binary body's schema cannot say, and why each refusal comes."""
    size_m = (settings.workspace_width_m, settings.workspace_height_m)
    min_w, min_h = smallest_image(size_m)
    smallest = f"at least {min_w} x {min_h} px (a pixel at most half the UGV's radius)"
    body = (
        "An image of the empty workspace, as the camera sees it: PNG or JPEG, of the "
        f"camera's frame size, in the workspace's aspect ({size_m[0]:g} x {size_m[1]:g} m), "
        f"{smallest}, and at most {settings.max_workspace_pixels} pixels"
    )
    why = {
        "400": "The image cannot be used (bad_image): not PNG or JPEG, undecodable, a "
        "size that cannot be read or is over the pixel limit, or not the camera's frame "
        "size while the camera sends frames.",
        "422": "The image does not fit the workspace (invalid_parameter): not in its "
        f"aspect, or too coarse to find the UGV and plan on: {smallest}.",
    }

    def edit(document: dict[str, Any]) -> None:
        put = document["paths"]["/api/workspace"]["put"]
        put["requestBody"]["description"] = body
        for status, text in why.items():
            put["responses"][status]["description"] = text

    return edit


def _png(image: np.ndarray) -> PNGResponse:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise BadImage("could not encode the image")
    return PNGResponse(data.tobytes())


@router.get("", response_model=WorkspaceInfo, responses=error_responses(404))
def info(runtime: RuntimeDep) -> WorkspaceInfo:
    """The workspace's geometry (to map pixels to meters) and its version, which changes
    whenever a new workspace is uploaded."""
    found = runtime.workspace_info()
    if found is None:
        raise NoWorkspace("no workspace yet: upload one or connect the camera")
    return found


OVERLAY_COLOURS = {
    # BGRA: edges bright cyan; obstacles dark red, the robot-radius growth lighter
    "edges": ((255, 255, 0, 255), None),
    "obstacles": ((30, 30, 200, 170), (80, 80, 255, 90)),
}


@router.get("/overlay/{layer}.png", response_class=PNGResponse, responses=IMAGE_RESPONSES)
def overlay(layer: Literal["edges", "obstacles"], runtime: RuntimeDep) -> PNGResponse:
    """A transparent PNG to draw over the camera frame: the edge map or the obstacle map
    (true obstacles opaque, the growth by the robot's radius translucent)."""
    obstacles = _obstacles(runtime)
    h, w = obstacles.free.shape
    image = np.zeros((h, w, 4), np.uint8)
    solid, grown = OVERLAY_COLOURS[layer]
    if layer == "edges":
        image[obstacles.edges] = solid
    else:
        assert grown is not None
        image[~obstacles.free] = grown
        image[obstacles.obstacles] = solid
    return _png(image)


@router.get("/edges.png", response_class=PNGResponse, responses=IMAGE_RESPONSES)
def edges(runtime: RuntimeDep) -> PNGResponse:
    obstacles = _obstacles(runtime)
    return _png(obstacles.edges.astype(np.uint8) * 255)


@router.get("/field.png", response_class=PNGResponse, responses=IMAGE_RESPONSES)
def field(runtime: RuntimeDep) -> PNGResponse:
    """The obstacle map with HPF direction arrows and, with a goal, the reference path."""
    obstacles = _obstacles(runtime)
    scale = 3
    h, w = obstacles.free.shape
    small = np.full((h, w, 3), 235, np.uint8)
    small[~obstacles.free] = (170, 170, 170)
    small[obstacles.obstacles] = (60, 60, 60)
    image = cv2.resize(small, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    link = next(iter(runtime.ugvs.values()), None)
    plan = link.navigator.plan if link is not None else None
    if link is not None and isinstance(plan, FieldPlan):
        for r, c, dr, dc in field_arrows(plan):
            p0 = (c * scale, r * scale)
            p1 = (int((c + 8 * dc) * scale), int((r + 8 * dr) * scale))
            cv2.arrowedLine(image, p0, p1, (200, 80, 20), 1, tipLength=0.3)
        geo, path = runtime.geometry, link.reference_path()
        assert geo is not None
        for x, y in path if path is not None else ():
            row, col = geo.world_to_pixel(x, y)
            cv2.circle(image, (int(col * scale), int(row * scale)), 1, (255, 255, 255), -1)
    return _png(image)


def _obstacles(runtime: RuntimeDep) -> ObstacleMap:
    found = runtime.current_map()
    if found is None:
        raise NoWorkspace("no workspace yet: upload one or connect the camera")
    return found
