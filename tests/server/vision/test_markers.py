import math

import numpy as np
import pytest
from pydantic import ValidationError

import camera_sim.camera as camera_module
from camera_sim.camera import Camera
from camera_sim.scenes import Scene, builtin_scenario, scene_from_scenario
from server.vision.localize import localize
from server.vision.markers import MarkerParams, localize_markers
from shared.errors import BadImage
from shared.images import decode_image
from shared.markers import CORNER_MARKERS, MARKER_SIDE_M, MAX_UGV_MARKER


def heading_error(a: float, b: float) -> float:
    return math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi)


@pytest.fixture(scope="module")
def scene() -> Scene:
    spec = builtin_scenario("several-boxes").model_copy(update={"pixels": (640, 480)})
    return scene_from_scenario(spec)


@pytest.fixture(scope="module")
def camera(scene: Scene) -> Camera:
    return Camera(scene, seed=11)


def spread_poses(
    rng: np.random.Generator, n: int, gap_m: float = 0.3
) -> list[tuple[float, float, float]]:
    """``n`` poses in view, their centres at least ``gap_m`` apart."""
    poses: list[tuple[float, float, float]] = []
    while len(poses) < n:
        x, y = rng.uniform(0.2, 3.8), rng.uniform(0.2, 2.8)
        if all(math.hypot(x - p[0], y - p[1]) >= gap_m for p in poses):
            poses.append((x, y, rng.uniform(-math.pi, math.pi)))
    return poses


def test_every_marker_found_to_a_fraction_of_a_pixel(scene: Scene, camera: Camera):
    geo = scene.geometry
    rng = np.random.default_rng(3)
    errors, headings = [], []
    for _ in range(10):  # 4 UGVs a frame: 40 poses
        poses = spread_poses(rng, 4)
        ids = [int(i) for i in rng.choice(MAX_UGV_MARKER + 1, size=4, replace=False)]
        frame = decode_image(camera.jpeg_ugvs(list(zip(poses, ids, strict=True))))
        found = localize_markers(frame, geo)
        assert sorted(found) == sorted(ids)
        for (x, y, theta), marker in zip(poses, ids, strict=True):
            est = found[marker]
            row, col = geo.world_to_pixel(x, y)
            errors.append((est.row - row, est.col - col))
            assert (est.x, est.y) == pytest.approx(geo.pixel_to_world(est.row, est.col))
            headings.append(heading_error(est.theta, theta))
            side_px = MARKER_SIDE_M / geo.resolution_m
            assert est.area_px == pytest.approx(side_px**2, rel=0.15)
    err = np.array(errors)
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) <= 0.5  # px RMS
    assert np.sqrt(np.mean(np.square(headings))) <= 2.0  # degrees RMS
    # The pixel conventions agree (OpenCV's and GridGeometry's centres at integers): no
    # offset, where a half-pixel slip would show as 0.5 in each.
    assert np.all(np.abs(err.mean(axis=0)) < 0.1)


def test_no_marker_in_view(scene: Scene, camera: Camera):
    assert localize_markers(camera.frame_ugvs([]), scene.geometry) == {}
    assert localize_markers(camera.empty_frame(), scene.geometry) == {}
    # The disc marking is no marker.
    disc = camera.frame_ugvs([((2.0, 1.5, 0.3), None)])
    assert localize_markers(disc, scene.geometry) == {}


def test_only_ugv_markers_count(scene: Scene, camera: Camera):
    frame = camera.frame_ugvs([((0.5, 2.5, 0.0), CORNER_MARKERS[0]), ((2.0, 0.5, 1.0), 5)])
    assert sorted(localize_markers(frame, scene.geometry)) == [5]


def test_ugvs_side_by_side_are_both_found(scene: Scene, camera: Camera):
    geo = scene.geometry
    # Bodies of radius 0.10 m, 0.21 m apart: their patches overlap, and are drawn as one.
    poses = [(2.0, 2.2, 0.4), (2.21, 2.2, -2.0), (2.1, 2.4, 1.6)]
    frame = decode_image(camera.jpeg_ugvs([(poses[0], 1), (poses[1], 2), (poses[2], 0)]))
    found = localize_markers(frame, geo)
    assert sorted(found) == [0, 1, 2]
    for (x, y, theta), marker in zip(poses, (1, 2, 0), strict=True):
        est = found[marker]
        assert math.hypot(est.x - x, est.y - y) / geo.resolution_m < 1.0
        assert abs(heading_error(est.theta, theta)) < 4.0


def test_a_marker_of_the_wrong_size_is_dropped(
    scene: Scene, camera: Camera, monkeypatch: pytest.MonkeyPatch
):
    geo = scene.geometry
    pose = (1.0, 1.5, 0.2)
    monkeypatch.setattr(camera_module, "MARKER_SIDE_M", 0.08)  # a blob far too small
    small = camera.frame_ugvs([(pose, 4)])
    assert localize_markers(small, geo) == {}
    assert sorted(localize_markers(small, geo, MarkerParams(marker_side_m=0.08))) == [4]


@pytest.mark.parametrize("copy_on_the_right", [True, False])
def test_an_id_seen_twice_keeps_the_square_of_the_expected_size(
    scene: Scene, camera: Camera, monkeypatch: pytest.MonkeyPatch, copy_on_the_right: bool
):
    geo = scene.geometry
    left, right = (1.0, 1.5, 0.2), (3.0, 1.5, -1.0)
    true_pose, copy_pose = (left, right) if copy_on_the_right else (right, left)
    true_size = camera.frame_ugvs([(true_pose, 7)])
    monkeypatch.setattr(camera_module, "MARKER_SIDE_M", 0.115)  # within the tolerance
    copy = camera.frame_ugvs([(copy_pose, 7)])
    assert localize_markers(copy, geo).keys() == {7}  # alone, the smaller copy is found
    frame = true_size.copy()
    half = slice(geo.width // 2, None) if copy_on_the_right else slice(None, geo.width // 2)
    frame[:, half] = copy[:, half]
    est = localize_markers(frame, geo)[7]
    assert math.hypot(est.x - true_pose[0], est.y - true_pose[1]) < 0.01


def test_the_disc_localizer_still_sees_the_disc(scene: Scene):
    pose = (1.2, 2.1, -0.7)
    a, b = Camera(scene, seed=4), Camera(scene, seed=4)
    frame = a.frame_ugvs([(pose, None)])
    assert np.array_equal(frame, b.frame(pose))
    est = localize(frame, scene.geometry)
    assert math.hypot(est.x - pose[0], est.y - pose[1]) / scene.geometry.resolution_m < 1.0
    assert abs(heading_error(est.theta, pose[2])) < 4.0


def test_grey_input_wrong_size_and_params(scene: Scene, camera: Camera):
    import cv2

    geo = scene.geometry
    frame = camera.frame_ugvs([((2.5, 1.0, 2.5), 9)])
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    assert localize_markers(grey, geo) == localize_markers(frame, geo)
    with pytest.raises(BadImage, match="does not match"):
        localize_markers(frame[:240, :320], geo)
    with pytest.raises(ValidationError):
        MarkerParams(side_tolerance=0.3, colour="red")  # type: ignore[call-arg]


def test_hints_find_the_same_poses_in_windows_and_fall_back_to_the_frame(
    scene: Scene, camera: Camera
):
    geo = scene.geometry
    rng = np.random.default_rng(8)
    for _ in range(5):
        poses = spread_poses(rng, 4)
        frame = decode_image(camera.jpeg_ugvs([(p, k) for k, p in enumerate(poses)]))
        whole = localize_markers(frame, geo)
        # Hinted where each was a frame ago (a few cm off): the same estimates.
        hints = {}
        for k, (x, y, _) in enumerate(poses):
            row, col = geo.world_to_pixel(x - 0.03, y + 0.02)
            hints[k] = (row, col)
        windowed = localize_markers(frame, geo, hints=hints)
        assert sorted(windowed) == sorted(whole)
        for k in whole:
            assert (windowed[k].row, windowed[k].col) == pytest.approx(
                (whole[k].row, whole[k].col), abs=0.05
            )
            assert windowed[k].theta == pytest.approx(whole[k].theta, abs=0.01)
        # A hint far from where the UGV now is: found over the whole frame instead.
        far = {**hints, 0: geo.world_to_pixel((poses[0][0] + 2.0) % 4.0, 1.5)}
        assert sorted(localize_markers(frame, geo, hints=far)) == sorted(whole)
