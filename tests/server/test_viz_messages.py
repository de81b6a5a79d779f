"""The conversions to Foxglove's schemas (server.viz.messages), decoded back by the
schema each message carries: frames, axes and grid layout as Foxglove reads them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.viz import messages as fm
from shared.geometry import GridGeometry
from tests.foxglove_decode import grid_cells, of, yaw


def test_a_pose_is_a_pose2d_in_the_world_frame_at_its_time() -> None:
    pose = of(fm.pose_in_frame(1.25, 0.5, 2.0, 1_700_000_000.25))
    assert pose.frame_id == fm.WORLD
    assert (pose.pose.position.x, pose.pose.position.y, pose.pose.position.z) == (1.25, 0.5, 0)
    assert yaw(pose.pose.orientation) == pytest.approx(2.0)
    assert pose.timestamp.seconds == 1_700_000_000 and pose.timestamp.nanos == 250_000_000


def test_a_transform_puts_the_ugv_frame_in_the_world() -> None:
    tf = of(fm.frame_transform(fm.ugv_frame("ugv1"), 2.0, 1.0, -math.pi / 2, 10.0))
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "ugv1")
    assert (tf.translation.x, tf.translation.y) == (2.0, 1.0)
    assert yaw(tf.rotation) == pytest.approx(-math.pi / 2)
    assert fm.truth_frame("ugv1") == "ugv1/truth" and fm.ugv_topic("a", "pose") == "/ugv/a/pose"


def test_the_map_grid_starts_at_the_bottom_left_corner() -> None:
    geometry = GridGeometry(3, 4, 0.5)
    obstacles = np.zeros((3, 4), bool)
    obstacles[0, 3] = True  # the image's top-right pixel
    free = ~obstacles
    free[2, 0] = False  # the bottom-left one
    grid = of(fm.map_grid(obstacles, free, geometry.resolution_m, 1.0))
    cells = grid_cells(grid)
    assert grid.frame_id == "world" and grid.column_count == 4
    assert (grid.cell_size.x, grid.cell_size.y) == (0.5, 0.5)
    assert grid.pose.position.x == 0 and grid.pose.orientation.w == 1
    assert cells["obstacle"].shape == (3, 4)
    # Data row r is pixel row H - 1 - r: y grows upward. The obstacle's cell holds the
    # world point of its pixel centre.
    (row,), (col,) = np.nonzero(cells["obstacle"])
    x, y = geometry.pixel_to_world(0, 3)
    assert (int(x / 0.5), int(y / 0.5)) == (col, row) == (3, 2)
    assert cells["blocked"][0, 0] == 1 and cells["blocked"].sum() == 2


def test_the_field_grid_is_log_u_and_the_guidance_in_world_axes() -> None:
    log_u = np.array([[0.0, -1.0], [-np.inf, -2.0]])
    directions = np.zeros((2, 2, 2))
    directions[0, 1] = (0.0, -1.0)  # toward the goal at (0, 0): left, -x
    directions[1, 1] = (-1.0, 0.0)  # upward in the image: +y
    cells = grid_cells(of(fm.field_grid(log_u, directions, 0.1, 0.0)))
    bottom, top = 0, 1  # data rows
    assert cells["log_u"][top, 0] == 0 and cells["log_u"][top, 1] == -1
    assert np.isnan(cells["log_u"][bottom, 0])  # u = 0: no value to colour
    assert (cells["guidance_x"][top, 1], cells["guidance_y"][top, 1]) == (-1, 0)
    assert (cells["guidance_x"][bottom, 1], cells["guidance_y"][bottom, 1]) == (0, 1)


def test_the_ideal_path_heads_along_itself() -> None:
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    poses = of(fm.ideal_path(path, 5.0)).poses
    assert [(p.position.x, p.position.y) for p in poses] == [(0, 0), (1, 0), (1, 1)]
    assert [yaw(p.orientation) for p in poses] == pytest.approx([0, math.pi / 2, math.pi / 2])
    assert len(of(fm.ideal_path(np.zeros((0, 2)), 5.0)).poses) == 0


def test_the_reference_point_and_goal_are_spheres_and_a_missing_one_is_deleted() -> None:
    scene = of(fm.reference_scene("ugv1", (1.0, 2.0), None, 3.0))
    (entity,) = scene.entities
    assert entity.id == "ugv1/reference" and entity.frame_id == "world"
    assert (entity.spheres[0].pose.position.x, entity.spheres[0].pose.position.y) == (1, 2)
    assert [d.id for d in scene.deletions] == ["ugv1/goal"]


def test_the_camera_frame_passes_through() -> None:
    image = of(fm.compressed_image(b"\xff\xd8jpeg", 1.0))
    assert image.data == b"\xff\xd8jpeg" and image.format == "jpeg" and image.frame_id == "camera"


def test_json_messages_fit_their_schemas() -> None:
    command = fm.command_json(3, 0.2, -0.1, 0.8, t_sent=1.0)
    assert set(command) <= set(fm.COMMAND_SCHEMA["properties"])
    assert set(fm.COMMAND_SCHEMA["required"]) <= set(command)
    delays = fm.delays_json(0.1, 0.05, 0.02, 0.001, "navigating")
    assert set(delays) == set(fm.DELAYS_SCHEMA["properties"])
    assert fm.nanoseconds(1.5) == 1_500_000_000
