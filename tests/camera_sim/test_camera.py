import math

import numpy as np
import pytest

from camera_sim.camera import Camera, CameraParams, floor_and_obstacles
from camera_sim.scenes import (
    SCENES,
    Box,
    Polygon,
    Round,
    clearance_map,
    scene_by_name,
    user_workspace,
)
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


def _marked_scene():
    from camera_sim.scenes import builtin_scenario, scene_from_scenario

    spec = builtin_scenario("several-boxes").model_copy(update={"pixels": (640, 480)})
    return scene_from_scenario(spec)


def test_frame_is_frame_ugvs_with_the_disc_marking():
    for scene in (scene_by_name("several-boxes"), scene_by_name("crossing")):
        a, b = Camera(scene, seed=6), Camera(scene, seed=6)
        for pose, t in (((1.0, 2.0, 0.5), 0.0), (None, 1.0), ((3.9, 0.05, -2.0), 3.5)):
            ugvs = [] if pose is None else [(pose, None)]
            assert np.array_equal(a.frame(pose, t), b.frame_ugvs(ugvs, t))
        assert a.jpeg((2.0, 1.0, 1.0), 2.0) == b.jpeg_ugvs([((2.0, 1.0, 1.0), None)], 2.0)


def test_marked_ugv_shows_its_marker_cells_turned_to_the_heading():
    from camera_sim.camera import BLACK_BGR, WHITE_BGR
    from shared.markers import MARKER_SIDE_M, marker_cells

    scene = _marked_scene()
    geo = scene.geometry
    camera = Camera(scene, CameraParams(noise_sigma=0.0, blur_sigma=0.0), seed=0)
    cells = marker_cells(9)
    n = cells.shape[0]
    cell_m = MARKER_SIDE_M / n
    for theta in (math.pi / 2, 0.0, 2.2):
        x0, y0 = 2.0, 1.5
        frame = camera.frame_ugvs([((x0, y0, theta), 9)])
        front = np.array([math.cos(theta), math.sin(theta)])  # world frame
        right = np.array([math.sin(theta), -math.cos(theta)])
        for i in range(n):  # marker rows, the top (front) first
            for j in range(n):
                x, y = (x0, y0) + ((n / 2 - i - 0.5) * front + (j + 0.5 - n / 2) * right) * cell_m
                row, col = geo.cell_of(*geo.world_to_pixel(x, y))
                want = WHITE_BGR if cells[i, j] else BLACK_BGR
                assert np.abs(frame[row, col].astype(float) - want).max() < 40, (theta, i, j)
        # The white disc around the square, and the floor beyond the body.
        for angle in np.linspace(0.0, 2 * math.pi, 12, endpoint=False):
            for r_m, white in ((0.097, True), (0.115, False)):
                x, y = x0 + r_m * math.cos(angle), y0 + r_m * math.sin(angle)
                value = frame[geo.cell_of(*geo.world_to_pixel(x, y))].astype(float)
                assert (np.abs(value - WHITE_BGR).max() < 30) == white, (theta, angle, r_m)


def test_overlapping_ugvs_do_not_corrupt_each_other():
    scene = _marked_scene()
    geo = scene.geometry
    camera = Camera(scene, CameraParams(noise_sigma=0.0), seed=0)
    a, b = ((2.0, 1.5, 0.3), 3), ((2.22, 1.52, 2.0), None)  # patches overlap
    both = camera.frame_ugvs([a, b]).astype(int)
    for (pose, _), alone in ((a, camera.frame_ugvs([a])), (b, camera.frame_ugvs([b]))):
        other = b[0] if pose is a[0] else a[0]
        rows, cols = np.mgrid[0 : geo.height, 0 : geo.width]
        xs, ys = (cols + 0.5) * geo.resolution_m, (geo.height - rows - 0.5) * geo.resolution_m
        mine = np.hypot(xs - pose[0], ys - pose[1]) < 0.10
        far = np.hypot(xs - other[0], ys - other[1]) > 0.10 + 4 * geo.resolution_m
        assert (mine & far).sum() > 300
        # Where the other UGV's blur cannot reach, each looks as it does alone.
        assert np.array_equal(both[mine & far], alone.astype(int)[mine & far])
    assert decode_image(camera.jpeg_ugvs([a, b])).shape == (480, 640, 3)


# -- the drawing work a shape costs is bounded by the canvas (issue 24) ----------------


def record_drawing(monkeypatch):
    """Every polygon and circle draw_shapes hands OpenCV: (vertices, shift) or
    (centre, radius, shift), in OpenCV's fixed-point coordinates."""
    import camera_sim.scenes as scenes

    calls: list[tuple[str, object, int]] = []
    real_poly, real_circle = scenes.cv2.fillPoly, scenes.cv2.circle

    def fill_poly(canvas, pts, colour, line, shift):
        calls.append(("poly", np.concatenate(pts), shift))
        return real_poly(canvas, pts, colour, line, shift)

    def circle(canvas, centre, radius, colour, thickness, line, shift):
        calls.append(("circle", (centre, radius), shift))
        return real_circle(canvas, centre, radius, colour, thickness, line, shift)

    monkeypatch.setattr(scenes.cv2, "fillPoly", fill_poly)
    monkeypatch.setattr(scenes.cv2, "circle", circle)
    return calls


@pytest.mark.parametrize(
    ("shape", "covered"),
    [
        (Box(2.0, 1.5, 1e4, 1e4), 1.0),  # over everything
        (Box(-10.0, 1.5, 20.0 + 4.0, 1e4), 0.5),  # its right edge halfway across
        (Round(2.0, 1.5, 1e4), 1.0),
        (Round(2.0 - 1e4, 1.5, 1e4), 0.5),
        (Round(50.0, 1.5, 1.0), 0.0),  # far off to the side
        (Polygon(((-1e4, -1e4), (1e4, -1e4), (1e4, 1e4), (-1e4, 1e4))), 1.0),
        (Polygon(((-1e4, -1e4), (2.0, -1e4), (2.0, 1e4), (-1e4, 1e4))), 0.5),
    ],
)
def test_a_shape_far_larger_than_the_canvas_is_drawn_within_it(monkeypatch, shape, covered):
    """A box, disc or polygon 1e4 m across is cut to the canvas before OpenCV fills it:
    the work is that of the canvas, not of the shape (a fillPoly of a box 1e4 m across
    took 33 ms, a circle 170 ms), and what is covered is the same."""
    from camera_sim.scenes import draw_shapes
    from shared.geometry import GridGeometry

    calls = record_drawing(monkeypatch)
    geometry = GridGeometry(240, 320, 4.0 / 320)
    canvas = np.zeros((240 * 4, 320 * 4), np.uint8)
    draw_shapes(canvas, (shape,), geometry, 4, 1)
    assert canvas.mean() == pytest.approx(covered, abs=0.01)
    h, w = canvas.shape
    for kind, what, shift in calls:
        k = 1 << shift
        if kind == "poly":
            pts = np.asarray(what) / k
            assert pts[:, 0].min() >= -4 and pts[:, 0].max() <= w + 4, pts
            assert pts[:, 1].min() >= -4 and pts[:, 1].max() <= h + 4, pts
        else:
            _, radius = what
            assert radius / k <= 2 * math.hypot(w, h)


# The truth masks (obstacles, and movers at 3 s) as drawn before the clipping.
SCENE_MASKS = {
    "barrier": "8fba1736c29ae87a",
    "cluttered-room": "ac8d9991bada070c",
    "corridor": "12ecd7faf31bbd0f",
    "crossing": "34148f66a37e3e79",
    "few-large": "bb755cda022b245c",
    "mixed-shapes": "660094cfc52ca1f2",
    "patrol": "15e46c8854cc4e20",
    "several-boxes": "21d81279c2a6b2b2",
}


@pytest.mark.parametrize("name", sorted(SCENE_MASKS))
def test_the_built_in_scenes_are_drawn_as_before(name):
    """Clipping leaves shapes within the canvas alone: the drawing stays bit-identical."""
    import hashlib

    scene = scene_by_name(name)
    drawn = scene.truth_mask(scale=4).tobytes() + scene.truth_mask(scale=4, t_s=3.0).tobytes()
    assert hashlib.sha256(drawn).hexdigest()[:16] == SCENE_MASKS[name]
