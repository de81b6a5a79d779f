import math

import numpy as np
import pytest

from camera_sim.camera import Camera, CameraParams, floor_and_obstacles
from camera_sim.scenes import SCENES, Box, Round, clearance_map, scene_by_name, user_workspace
from shared.errors import InvalidParameter
from shared.images import decode_image


def test_at_least_six_scenes_with_truth():
    assert len(SCENES) >= 6
    for name in SCENES:
        scene = scene_by_name(name)
        mask = scene.truth_mask()
        assert mask.shape == (240, 320)
        assert 0.0 < mask.mean() < 0.5
        # Start and goal lie on the floor, clear of the robot's radius.
        dist, _ = clearance_map(scene)
        for x, y in (scene.start_xy, scene.goal_xy):
            r, c = int((3.0 - y) / 0.0125 * 4), int(x / 0.0125 * 4)
            assert dist[r, c] > 0.12, (name, x, y)


def test_truth_mask_matches_shapes():
    scene = scene_by_name("several-boxes")
    box = scene.shapes[0]
    assert isinstance(box, Box)
    mask = scene.truth_mask(scale=4)
    area_m2 = mask.sum() * (0.0125 / 4) ** 2
    total = sum(s.w * s.h for s in scene.shapes if isinstance(s, Box))
    assert area_m2 == pytest.approx(total, rel=0.03)


def test_round_obstacle_area():
    scene = scene_by_name("mixed-shapes")
    disc = next(s for s in scene.shapes if isinstance(s, Round))
    mask = scene.truth_mask(scale=4)
    r, c = int((3.0 - disc.y) / 0.0125 * 4), int(disc.x / 0.0125 * 4)
    assert mask[r, c]
    assert not mask[r, c + int(disc.r / 0.0125 * 4) + 3]


def test_frames_are_jpeg_and_seeded():
    scene = scene_by_name("corridor")
    a, b = Camera(scene, seed=4), Camera(scene, seed=4)
    pose = (0.4, 2.0, -math.pi / 2)
    ja, jb = a.jpeg(pose), b.jpeg(pose)
    assert ja[:3] == b"\xff\xd8\xff" and ja == jb
    frame = decode_image(ja)
    assert frame.shape == (240, 320, 3)


def test_ugv_marking_colours_and_heading():
    scene = scene_by_name("several-boxes")
    frame = Camera(scene, CameraParams(noise_sigma=0.0), seed=0).frame((1.0, 2.0, 0.0))
    row, col = scene.geometry.cell_of(*scene.geometry.world_to_pixel(1.0, 2.0))
    front = frame[row, col + 5].astype(int)  # heading 0 = +x: the front is to the right
    back = frame[row, col - 5].astype(int)
    assert front[2] > 180 and front[1] > 150 and front[0] < 90  # yellow (BGR)
    assert back[0] > 150 and back[2] < 90  # blue


def test_user_workspace():
    scene = scene_by_name("several-boxes")
    image = Camera(scene).frame(None)
    user = user_workspace(
        "mine", image, scene.truth_mask(), (4.0, 3.0), (0.3, 0.3, 0.0), (3.7, 2.0)
    )
    assert np.array_equal(user.truth_mask(), scene.truth_mask())
    assert np.array_equal(floor_and_obstacles(user, CameraParams()), image.astype(np.float32))
    with pytest.raises(InvalidParameter, match="truth mask"):
        user_workspace("bad", image, np.zeros((5, 5), bool), (4.0, 3.0), (0, 0, 0), (1, 1))
    with pytest.raises(InvalidParameter, match="unknown scene"):
        scene_by_name("moon")
