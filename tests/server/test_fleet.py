"""The fleet's pure core: priorities, predicted peers, yielding places."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.fleet import (
    GUARD_MARGIN_M,
    Peer,
    closing_in,
    keep_out,
    peer_block,
    predict,
    priority_key,
    reachable,
    remaining,
    yield_point,
)
from shared.geometry import GridGeometry

GEO = GridGeometry(240, 320, 0.0125)  # 4 x 3 m


def peer(x: float, y: float, theta: float = 0.0, v: float = 0.0, w: float = 0.0, **kw) -> Peer:
    return Peer("ugv2", x, y, theta, v, w, 0.10, kw.pop("active", True), kw.pop("path", None))


def test_priority_is_natural_order_of_ids():
    ids = ["ugv10", "ugv2", "ugv1", "alpha", "ugv1b"]
    assert sorted(ids, key=priority_key) == ["alpha", "ugv1", "ugv1b", "ugv2", "ugv10"]
    assert priority_key("ugv2") < priority_key("ugv10")


def test_prediction_follows_the_commanded_arc():
    straight = predict(peer(1.0, 1.0, 0.0, v=0.5), 1.0)
    assert straight[0] == (1.0, 1.0)
    assert straight[-1] == pytest.approx((1.5, 1.0))
    # A quarter turn of radius 0.5 m: v = 0.5, w = 1 over pi/2 s.
    arc = predict(peer(1.0, 1.0, 0.0, v=0.5, w=1.0), math.pi / 2)
    assert arc[-1] == pytest.approx((1.5, 1.5), abs=1e-9)
    assert predict(peer(1.0, 1.0), 1.0) == [(1.0, 1.0)]  # standing: where it stands


def test_the_guard_holds_a_ugv_that_would_drive_into_a_peer():
    # Head-on, 0.5 m apart, each at 0.3 m/s: within 1 s they would touch (0.20 m).
    oncoming = peer(2.0, 1.5, math.pi, v=0.3)
    assert closing_in((1.5, 1.5, 0.0), (0.3, 0.0), 0.10, [oncoming], 1.0) == ("ugv2",)
    # A short horizon sees no contact yet; stopping is never refused.
    assert closing_in((1.5, 1.5, 0.0), (0.3, 0.0), 0.10, [oncoming], 0.2) == ()
    assert closing_in((1.5, 1.5, 0.0), (0.0, 0.0), 0.10, [oncoming], 1.0) == ()
    # The other may be held as well: driving into where it stands is refused too, even
    # while it drives away (it may stop).
    leaving = peer(1.75, 1.5, 0.0, v=0.3)
    assert closing_in((1.5, 1.5, 0.0), (0.3, 0.0), 0.10, [leaving], 1.0) == ("ugv2",)


def test_the_guard_lets_a_ugv_pass_beside_or_back_away():
    clear = 0.20 + GUARD_MARGIN_M + 0.01  # the centres' least distance when passing
    beside = peer(2.0, 1.5 + clear, math.pi, v=0.3)
    assert closing_in((1.5, 1.5, 0.0), (0.3, 0.0), 0.10, [beside], 2.0) == ()
    # Already within reach (the other drove up), backing off or turning is allowed.
    close = peer(1.7, 1.5, math.pi, v=0.0)
    assert closing_in((1.5, 1.5, 0.0), (-0.2, 0.0), 0.10, [close], 1.0) == ()
    assert closing_in((1.5, 1.5, 0.0), (0.0, 1.0), 0.10, [close], 1.0) == ()
    assert closing_in((1.5, 1.5, 0.0), (0.1, 0.0), 0.10, [close], 1.0) == ("ugv2",)


def test_a_way_is_stroked_wide_enough_everywhere_and_not_much_wider():
    """keep_out strokes a peer's whole way (a point per cell) through its corners only:
    every cell within the radius of a point of the way is covered, and nothing much
    beyond it."""
    from server.fleet import _stroke

    t = np.linspace(0.0, 3.0, 400)
    way = np.column_stack([0.5 + t, 1.5 + 0.6 * np.sin(2.0 * t)])
    canvas = np.zeros((GEO.height, GEO.width), np.uint8)
    _stroke(canvas, [tuple(p) for p in way], GEO, 0.2)
    rows, cols = np.mgrid[0 : GEO.height, 0 : GEO.width]
    centres = GEO.pixels_to_world(np.column_stack([rows.ravel(), cols.ravel()]))
    nearest = np.full(len(centres), np.inf)
    for x, y in way:
        nearest = np.minimum(nearest, np.hypot(centres[:, 0] - x, centres[:, 1] - y))
    nearest = nearest.reshape(GEO.height, GEO.width)
    painted = canvas.astype(bool)
    assert painted[nearest <= 0.2].all()
    assert not painted[nearest > 0.2 + 2.5 * GEO.resolution_m].any()


def cell(xy: tuple[float, float]) -> tuple[int, int]:
    r, c = GEO.world_to_pixel(*xy)
    return int(round(r)), int(round(c))


def test_a_peer_blocks_its_disc_grown_and_swept_along_its_command():
    block = peer_block([peer(2.0, 1.5, 0.0, v=0.4)], GEO, 1.0, 0.13)
    assert block[cell((2.0, 1.5))] and block[cell((2.4, 1.5))]
    assert block[cell((2.0, 1.5 + 0.22))]  # within 0.10 + 0.13 of the centre
    assert not block[cell((2.0, 1.5 + 0.25))]
    assert not block[cell((1.7, 1.5))]  # behind it: not where it goes
    assert not block[cell((2.7, 1.5))]  # beyond the horizon


def test_the_ugv_keeps_a_start_cell_next_to_a_peer():
    me = (2.0, 1.72)  # 0.22 m from the peer: inside its grown disc, bodies apart
    block = peer_block([peer(2.0, 1.5)], GEO, 0.5, 0.13, me=me)
    assert not block[cell(me)]
    assert block[cell((2.0, 1.5))]


def test_keep_out_covers_the_rest_of_the_way_with_margin():
    path = np.array([[1.0, 1.5], [2.0, 1.5], [3.0, 1.5]])
    avoid = keep_out([peer(1.0, 1.5, path=path)], GEO, 0.13)
    assert avoid[cell((2.5, 1.5))] and avoid[cell((2.5, 1.5 + 0.3))]
    assert not avoid[cell((2.5, 1.5 + 0.36))]
    assert remaining(path, 2.1, 1.6) is not None
    assert remaining(path, 2.1, 1.6).tolist() == [[2.0, 1.5], [3.0, 1.5]]


def corridor_map() -> np.ndarray:
    """Two rooms joined by a corridor along y = 1.5 (free space as a planner has it)."""
    free = np.ones((GEO.height, GEO.width), bool)
    for x0, x1, y0, y1 in [(1.5, 2.5, 1.6, 3.0), (1.5, 2.5, 0.0, 1.4)]:
        r0, c0 = cell((x0, y1))
        r1, c1 = cell((x1, y0))
        free[r0 : r1 + 1, c0 : c1 + 1] = False
    return free


def test_reachable_sees_a_corridor_cut_by_a_peer():
    free = corridor_map()
    assert reachable(free, GEO, (0.5, 1.5), (3.5, 1.5))
    cut = free & ~peer_block([peer(2.0, 1.5)], GEO, 0.0, 0.13)
    assert not reachable(cut, GEO, (0.5, 1.5), (3.5, 1.5))
    assert reachable(cut, GEO, (0.5, 1.5), (0.5, 2.5))


def test_the_yielding_place_is_the_nearest_by_the_way_clear_of_the_other():
    free = corridor_map()
    # The other comes from the left down the corridor and goes on to (3.5, 1.5); this
    # UGV stands in the corridor's right end and must get out of its way.
    path = np.array([[x, 1.5] for x in np.linspace(0.5, 3.5, 31)])
    other = peer(1.0, 1.5, path=path)
    avoid = keep_out([other], GEO, 0.13)
    me = (2.3, 1.5)
    place = yield_point(free, GEO, me, avoid)
    assert place is not None
    x, y = place
    assert x > 2.5  # out of the corridor, on its own side: the way back, not through
    assert abs(y - 1.5) > 0.10 + 0.13 + 0.10  # clear of the other's way, with margin
    assert not avoid[cell(place)] and free[cell(place)]
    # Walled in: no place.
    assert yield_point(free & ~avoid, GEO, (2.0, 1.5), avoid) is None


def session(ugv_id: str, marker: int | None, xy: tuple[float, float]):
    from server.navigator_factory import NavigatorSpec, Workspace
    from server.session import Session
    from server.vision.localize import PoseEstimate

    s = Session(ugv_id, NavigatorSpec(), Workspace(GEO), marker=marker)
    row, col = GEO.world_to_pixel(*xy)
    s.navigator.pose = PoseEstimate(xy[0], xy[1], 0.0, row, col, 100.0)  # as if seen
    return s


def test_peers_are_the_others_and_unmarked_ugvs_cannot_be_told_apart():
    from server.fleet_loop import peers_of, tell_peers

    fleet = [session("ugv1", 0, (1.0, 1.0)), session("ugv2", 1, (2.0, 1.0))]
    peers = peers_of(fleet)
    assert [p.ugv_id for p in peers["ugv1"]] == ["ugv2"]
    assert peers["ugv2"][0].x == 1.0 and not peers["ugv2"][0].active  # idle: parked
    # Two UGVs without markers are both "found" at the one disc marking: neither is a
    # peer (each would see the other where it stands itself).
    twins = [session("ugv1", None, (1.0, 1.0)), session("stall", None, (1.0, 1.0))]
    tell_peers(twins)
    assert all(s.navigator.peers == () for s in twins)
    # One unmarked UGV among marked ones is told apart by its marking.
    mixed = [session("ugv1", None, (1.0, 1.0)), session("ugv2", 1, (2.0, 1.0))]
    assert [p.ugv_id for p in peers_of(mixed)["ugv2"]] == ["ugv1"]


def test_a_missing_marker_says_when_the_camera_is_too_coarse_for_markers():
    from server.fleet import locate

    coarse = locate({"ugv1": 0}, np.zeros((240, 320, 3), np.uint8), GEO)
    assert "too coarse for markers" in str(coarse["ugv1"])
    fine = GridGeometry(480, 640, 0.00625)
    seen = locate({"ugv1": 0, "old": None}, np.zeros((480, 640, 3), np.uint8), fine)
    assert "not in view" in str(seen["ugv1"]) and "coarse" not in str(seen["ugv1"])
    assert seen["old"] is None  # no marker: the Navigator looks for the disc itself
