import math

import numpy as np
import pytest

from camera_sim.camera import Camera, CameraParams
from camera_sim.scenes import scene_by_name
from server.vision.localize import UGVNotFound, localize
from shared.images import decode_image


def heading_error(a, b):
    return math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi)


def test_pose_from_noisy_jpeg_frames():
    scene = scene_by_name("several-boxes")
    camera = Camera(scene, seed=5)
    rng = np.random.default_rng(5)
    pos, head = [], []
    for _ in range(60):
        x, y = rng.uniform(0.3, 0.9), rng.uniform(1.0, 2.6)  # open floor on the left
        theta = rng.uniform(-math.pi, math.pi)
        est = localize(decode_image(camera.jpeg((x, y, theta))), scene.geometry)
        pos.append(math.hypot(est.x - x, est.y - y) / scene.geometry.resolution_m)
        head.append(heading_error(est.theta, theta))
    assert np.sqrt(np.mean(np.square(pos))) < 0.5
    assert np.sqrt(np.mean(np.square(head))) < 2.0
    assert max(pos) < 1.5 and max(np.abs(head)) < 8.0


def test_hint_gives_the_same_answer():
    scene = scene_by_name("mixed-shapes")
    frame = decode_image(Camera(scene, seed=1).jpeg((2.2, 1.4, 1.0)))
    full = localize(frame, scene.geometry)
    hinted = localize(frame, scene.geometry, hint=(full.row + 5, full.col - 7))
    wrong_hint = localize(frame, scene.geometry, hint=(10.0, 10.0))
    for other in (hinted, wrong_hint):
        # Equal up to the few fringe pixels a smaller window may leave out.
        assert math.hypot(other.x - full.x, other.y - full.y) < 0.05 * scene.geometry.resolution_m
        assert abs(heading_error(other.theta, full.theta)) < 0.2


def test_no_ugv_in_view_says_so():
    scene = scene_by_name("several-boxes")
    frame = decode_image(Camera(scene, seed=1).jpeg(None))
    with pytest.raises(UGVNotFound, match="no blob"):
        localize(frame, scene.geometry)


def test_half_out_of_view_is_not_guessed():
    scene = scene_by_name("several-boxes")
    camera = Camera(scene, CameraParams(), seed=2)
    # Centre just outside the left edge, facing away: only a sliver is visible.
    frame = decode_image(camera.jpeg((-0.06, 1.5, math.pi)))
    with pytest.raises(UGVNotFound):
        localize(frame, scene.geometry)


def test_wrong_frame_size():
    scene = scene_by_name("several-boxes")
    with pytest.raises(UGVNotFound, match="does not match"):
        localize(np.zeros((10, 10, 3), np.uint8), scene.geometry)
