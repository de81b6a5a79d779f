"""What the system accepts, in one place: the limits a file or option is checked
against at load, so that nothing is refused later, frame after frame, by another
process (pure: no numpy, so that a command's ``--help`` can name them cheaply)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from shared.geometry import GridGeometry


# The server plans on the camera's pixel grid, and the field's factorization grows
# faster than the pixel count (320 x 240: 0.14 s, 184 MB; 1280 x 960: 3.5 s, 0.84 GB):
# this is its default cap (ISPACE_SERVER_MAX_WORKSPACE_PIXELS), and what a scenario or
# a calibration may ask the camera for.
MAX_WORKSPACE_PIXELS = 1280 * 1024
# A start heading in degrees (a scenario's, simulate's --start): a turn either way is
# room enough, and keeps it within what the wire carries (shared.wire.Heading, 100 rad).
MAX_HEADING_DEG = 360.0
# A fleet's ArUco markers are found at 0.625 cm a pixel, mostly not at 1.25 cm.
MARKER_RESOLUTION_M = 0.008


def too_coarse_for_markers(geometry: GridGeometry) -> str | None:
    """Why a camera of ``geometry`` cannot see a UGV's ArUco marker, or None when it
    can: the one rule of the server (a marker not found) and of a scenario (at load)."""
    if geometry.resolution_m <= MARKER_RESOLUTION_M:
        return None
    return (
        f"at {100 * geometry.resolution_m:.2f} cm a pixel ({geometry.width} x "
        f"{geometry.height} px) the camera is too coarse for markers (they need "
        f"{100 * MARKER_RESOLUTION_M:.1f} cm a pixel or finer): use 640 x 480 or more for "
        "a 4 x 3 m workspace"
    )
