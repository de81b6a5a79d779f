"""The live world of one UGV as an overlay: what the camera shows now beyond the empty
workspace (:mod:`server.vision.live`), for the dashboard to draw over the frame."""

from __future__ import annotations

import asyncio
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from fastapi import APIRouter

from server.api.deps import RuntimeDep
from server.api.errors import error_responses
from server.api.ugvs import UGVId
from server.api.workspace import BINARY, PNGResponse
from server.errors import NoLiveView, NotReady
from server.vision.live import LiveView
from shared.errors import BadImage

# Under /api: the token dependency is the parent router's (server.app).
router = APIRouter(prefix="/ugvs", tags=["ugvs"])

# BGRA (OpenCV's order): the live obstacles opaque-ish red; the cells they block (grown
# by the robot's radius, movers swept along their velocity) translucent orange.
OBSTACLE = (40, 40, 230, 200)
BLOCKED = (0, 140, 255, 110)

LIVE_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "description": "A transparent PNG (RGBA) of the camera's size",
        "content": {"image/png": BINARY},
    },
    **error_responses(404, 409),
}


def live_overlay(view: LiveView) -> npt.NDArray[np.uint8]:
    """The view as a BGRA image: transparent where nothing live is."""
    h, w = view.obstacles.shape
    image = np.zeros((h, w, 4), np.uint8)
    image[view.blocked] = BLOCKED
    image[view.obstacles] = OBSTACLE
    return image


def _encode(image: npt.NDArray[np.uint8]) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise BadImage("could not encode the image")
    return bytes(data.tobytes())


@router.get(
    "/{ugv_id}/live.png",
    response_class=PNGResponse,
    responses=LIVE_RESPONSES,
)
async def live(ugv_id: UGVId, runtime: RuntimeDep) -> PNGResponse:
    """A transparent PNG to draw over the camera frame: the new obstacles the newest
    frame shows (people, doors, movers: opaque red) and the cells they block for the
    UGV (grown by its radius, each mover swept ahead along its velocity: translucent
    orange). 404 for an unknown UGV or when the live world is off; 409 until a camera
    frame has been compared with the empty workspace."""
    nav = runtime.link(ugv_id).navigator
    if nav.params.live is None:
        raise NoLiveView(
            f"UGV {ugv_id!r} has no live view: the live world is off, so the map is the "
            "workspace image's alone (see GET /api/workspace/overlay/obstacles.png)",
        )
    view = nav.live_view
    if view is None:
        raise NotReady(
            f"no camera frame has been compared with the empty workspace for UGV "
            f"{ugv_id!r} yet: is the camera running? Try again shortly"
        )
    # Drawn here, on the event loop, where frames update the view: a consistent copy.
    # Encoding it (the one costly step on a large workspace) goes to a worker thread.
    image = live_overlay(view)
    data = await asyncio.to_thread(_encode, image)
    return PNGResponse(data, headers={"Cache-Control": "no-store"})
