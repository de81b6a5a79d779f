import cv2
import numpy as np
import pytest

from camera_sim.camera import render
from camera_sim.scenes import Box, Scene, several_boxes
from server.planning.goal_check import goal_cell
from server.vision.edges import detect_edges
from server.vision.obstacles import (
    Disc,
    ObstacleParams,
    build_obstacle_map,
    check_image_size,
    coarsest_pixel_m,
    fill_closed_regions,
    goal_clearance_m,
    grow,
    smallest_image,
)
from shared.errors import GoalOccupied, InvalidParameter
from shared.geometry import GridGeometry


def test_closed_contour_is_filled():
    edges = np.zeros((40, 40), bool)
    edges[10, 10:21] = edges[20, 10:21] = True
    edges[10:21, 10] = edges[10:21, 20] = True
    filled = fill_closed_regions(edges, 0.2)
    assert filled[15, 15] and filled[11:20, 11:20].all()
    assert not filled[5, 5] and not filled[30, 30]


def test_large_closed_regions_stay_floor():
    # A barrier splitting the room leaves two large regions: both are floor.
    edges = np.zeros((40, 60), bool)
    edges[:, 30] = True
    filled = fill_closed_regions(edges, 0.1)
    assert filled.sum() == 40


def test_grow_is_euclidean_and_walls_the_border():
    obstacles = np.zeros((41, 41), bool)
    obstacles[20, 20] = True
    free = grow(obstacles, 5.0, border_is_wall=True)
    assert not free[20, 25] and free[20, 26]  # distance 5 blocked, 6 free
    assert not free[24, 23]  # distance 5 diagonal-ish (4,3): blocked
    # The ring outside the image is a wall: row r lies r + 1 from it.
    assert not free[:5].any() and free[5, 10]
    open_free = grow(obstacles, 5.0, border_is_wall=False)
    assert open_free[0, 0]


def test_scene_obstacle_map_blocks_truth_and_keeps_clearance():
    scene = several_boxes()
    om = build_obstacle_map(detect_edges(render(scene)), scene.geometry)
    truth = scene.truth_mask()
    # The inside of every box is blocked...
    inner = cv2.erode(truth.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert om.obstacles[inner].mean() > 0.99
    # ...and no free cell is closer to a true obstacle than robot radius + margin, minus
    # the 1 px edge localisation tolerance.
    dist = cv2.distanceTransform((~truth).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    assert dist[om.free].min() >= om.grow_px - 1.5
    assert 0.4 < om.free.mean() < 0.7


def test_ugv_disc_is_not_an_obstacle():
    geo = GridGeometry(120, 160, 0.025)
    robot = Box(2.0, 1.5, 0.2, 0.2)  # something robot-sized where the UGV stands
    scene = Scene("ugv", geo, (robot,), (2.0, 1.5, 0.0), (0.5, 0.5))
    edges = detect_edges(render(scene))
    row, col = geo.world_to_pixel(2.0, 1.5)
    params = ObstacleParams()
    without = build_obstacle_map(edges, geo, params)
    masked = build_obstacle_map(edges, geo, params, ugv=Disc(row, col, 8 / 1.0 + 2))
    cell = geo.cell_of(row, col)
    assert not without.free[cell]
    assert masked.free[cell]


# -- what the server can plan on, and where a goal can be -------------------------------


def test_an_image_must_resolve_the_ugv() -> None:
    """A pixel at most half the UGV's radius: 80 x 60 px for the 4 x 3 m workspace."""
    assert coarsest_pixel_m() == pytest.approx(0.05)
    assert smallest_image((4.0, 3.0)) == (80, 60)
    assert smallest_image((2.0, 2.0), ObstacleParams(robot_radius_m=0.2)) == (20, 20)
    check_image_size(80, 60, (4.0, 3.0))
    check_image_size(320, 240, (4.0, 3.0))
    for width, height in [(1, 1), (4, 3), (79, 60), (80, 59)]:
        with pytest.raises(InvalidParameter, match=f"{width}x{height} px.*at least 80 x 60 px"):
            check_image_size(width, height, (4.0, 3.0))


@pytest.mark.parametrize("shape", [(60, 80), (120, 160), (240, 320), (480, 640), (960, 1280)])
def test_the_goal_clearance_is_where_the_ugv_s_centre_may_be(shape: tuple[int, int]) -> None:
    """On an empty map, the UGV's centre may be anywhere at least goal_clearance_m from
    the map's edge (the document's bounds of a goal), and nowhere nearer."""
    geo = GridGeometry.from_workspace_size(*shape, (4.0, 3.0))
    free = build_obstacle_map(np.zeros(shape, bool), geo).free
    c = goal_clearance_m()
    assert c == pytest.approx(0.13)
    for x, y in [(c, c), (4.0 - c, 3.0 - c), (c, 3.0 - c), (4.0 - c, c), (2.0, c)]:
        goal_cell(free, geo, (x, y))
    near = c - geo.resolution_m
    for x, y in [(near, 1.5), (2.0, 3.0 - near), (0.0, 0.0), (4.0, 3.0)]:
        with pytest.raises(GoalOccupied, match="edge of the map"):
            goal_cell(free, geo, (x, y))
