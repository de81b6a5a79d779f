"""One frame through a fleet's sessions: every UGV found in one pass, and each told of
the others. The server's frame loop and the virtual-time simulation both call these,
in the same order (see :func:`tell_peers`). The geometry they rest on is
:mod:`server.fleet`'s."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from server.fleet import Peer, Seen, locate, remaining
from server.nav_states import MOVING_STATES, NavState
from server.session import Session
from server.vision.localize import PoseEstimate
from shared.geometry import GridGeometry


def peers_of(
    sessions: Sequence[Session], seen: dict[str, Seen] | None = None
) -> dict[str, tuple[Peer, ...]]:
    """For each session's UGV, the others as :class:`Peer` (those seen at least once):
    where ``seen`` (this frame, :func:`locate`) found them, else where last seen."""
    everyone: list[Peer] = []
    # UGVs without a marker are all found at the one disc marking: they are told apart
    # only when there is just one of them.
    unmarked = sum(1 for s in sessions if s.marker is None)
    for s in sessions:
        nav = s.navigator
        now_seen = None if seen is None else seen.get(s.ugv_id)
        pose = now_seen if isinstance(now_seen, PoseEstimate) else nav.pose
        if pose is None or (s.marker is None and unmarked > 1):
            continue
        cmd = s.last_command
        radius = nav.params.live.robot_radius_m if nav.params.live is not None else 0.10
        active = nav.state in MOVING_STATES
        waiting = nav.state == NavState.BLOCKED
        everyone.append(
            Peer(
                s.ugv_id,
                pose.x,
                pose.y,
                pose.theta,
                0.0 if cmd is None else cmd.linear_x,
                0.0 if cmd is None else cmd.angular_z,
                radius,
                active,
                remaining(s.cached_reference(), pose.x, pose.y) if active else None,
                waiting,
            )
        )
    return {s.ugv_id: tuple(p for p in everyone if p.ugv_id != s.ugv_id) for s in sessions}


def locate_fleet(
    sessions: Sequence[Session], image: npt.NDArray[np.uint8], geometry: GridGeometry
) -> dict[str, Seen]:
    """:func:`locate` for these sessions' UGVs, by the markers they carry, each looked
    for first where it was last seen."""
    hints = {
        s.marker: (s.navigator.pose.row, s.navigator.pose.col)
        for s in sessions
        if s.marker is not None and s.navigator.pose is not None
    }
    return locate({s.ugv_id: s.marker for s in sessions}, image, geometry, hints)


def tell_peers(sessions: Sequence[Session], seen: dict[str, Seen] | None = None) -> None:
    """Give each session's Navigator the others (:func:`peers_of`).

    Call it twice a frame: with ``seen`` before the commands, so that each UGV's guard
    (:func:`closing_in`) sees the others where this frame shows them; and once the
    commands are out, before the live world is looked at, so that each plan sweeps
    the others along the commands they were just sent."""
    peers = peers_of(sessions, seen) if len(sessions) > 1 else {}
    for s in sessions:
        s.see_peers(peers.get(s.ugv_id, ()))
