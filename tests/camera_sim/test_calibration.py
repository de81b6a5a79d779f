"""A real camera's calibration (camera_sim.calibration) and the simulated tilted mount
(camera_sim.perspective), checked against truth made independently of the code under
test: homographies built from the corners with OpenCV, spots drawn where a world point
must appear, markers pasted at known positions."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from camera_sim.calibration import (
    Calibration,
    PointPair,
    calibrate_from_markers,
    corner_marker_positions,
    load_calibration,
    marker_centre,
    marker_sheet,
    ugv_disc_sheet,
)
from camera_sim.camera import Camera
from camera_sim.perspective import Perspective
from camera_sim.scenes import scene_by_name
from ispace_cli import main
from shared.errors import InvalidParameter, UnreadableInput
from shared.markers import CORNER_MARKERS, marker_cells

W_M, H_M = 4.0, 3.0
WORLD_CORNERS = ((0.0, 0.0), (W_M, 0.0), (W_M, H_M), (0.0, H_M))


def world_to_camera(perspective: Perspective) -> np.ndarray:
    """The truth: world (x, y) meters -> camera (u, v), from the four corners alone."""
    return cv2.getPerspectiveTransform(
        np.array(WORLD_CORNERS, np.float32), np.array(perspective.corners, np.float32)
    )


def through(H: np.ndarray, points) -> np.ndarray:
    pts = np.asarray(points, np.float64).reshape(-1, 1, 2)
    return cv2.perspectiveTransform(pts, H).reshape(-1, 2)


def pairs(pixels, worlds) -> tuple[PointPair, ...]:
    return tuple(
        PointPair(pixel=tuple(p), world=tuple(w)) for p, w in zip(pixels, worlds, strict=True)
    )


def rectified(x: float, y: float, s: float = 0.0125, height: int = 240) -> tuple[float, float]:
    """DESIGN.md's convention, written out: (col, row) of world (x, y)."""
    return x / s - 0.5, height - y / s - 0.5


# -- the homography ------------------------------------------------------------------
def test_four_points_give_the_exact_homography():
    mount = Perspective.tilted()
    cal = mount.calibration()
    truth = world_to_camera(mount)
    grid = [(x, y) for x in np.linspace(0, W_M, 7) for y in np.linspace(0, H_M, 5)]
    camera = through(truth, grid)
    got = through(cal.homography(), camera)
    want = np.array([rectified(x, y) for x, y in grid])
    assert np.abs(got - want).max() < 1e-6
    assert cal.reprojection_rms_px < 1e-6
    # Both ways, in meters and camera pixels.
    for (x, y), (u, v) in zip(grid, camera, strict=True):
        assert cal.camera_to_world(u, v) == pytest.approx((x, y), abs=1e-9)
        assert cal.world_to_camera(x, y) == pytest.approx((u, v), abs=1e-6)


def test_more_points_are_fitted_by_least_squares():
    mount = Perspective.tilted()
    truth = world_to_camera(mount)
    rng = np.random.default_rng(3)
    world = np.column_stack((rng.uniform(0, W_M, 20), rng.uniform(0, H_M, 20)))
    noisy = through(truth, world) + rng.normal(0.0, 0.5, (20, 2))
    cal = Calibration(points=pairs(noisy, world))
    # The fit's residual is about the noise (0.5 px a coordinate in the camera, about
    # half that in the rectified image, where the camera sees 1.3 to 3.6 px a pixel).
    assert 0.1 < cal.reprojection_rms_px < 1.0
    # Fitting averages the noise out: the homography is closer to the truth, over the
    # workspace, than the points are to it.
    grid = [(x, y) for x in np.linspace(0.2, W_M - 0.2, 6) for y in np.linspace(0.2, H_M - 0.2, 5)]
    got = through(cal.homography(), through(truth, grid))
    want = np.array([rectified(x, y) for x, y in grid])
    errors = np.linalg.norm(got - want, axis=1)
    assert math.sqrt(np.mean(errors**2)) < 0.8 * cal.reprojection_rms_px
    assert errors.max() < 1.0
    exact = Calibration(points=pairs(through(truth, world), world))
    assert exact.reprojection_rms_px < 1e-4


@pytest.mark.parametrize(
    ("pixels", "worlds", "says"),
    [
        ([(0, 0), (100, 0), (100, 100)], WORLD_CORNERS[:3], "at least 4 point pairs"),
        (  # three of the four pixels on one line
            [(0, 400), (300, 400), (600, 400), (300, 0)],
            WORLD_CORNERS,
            "pixel points are degenerate",
        ),
        (  # all world points on one line
            [(0, 400), (600, 400), (600, 0), (0, 0)],
            [(0, 0), (1, 1), (2, 2), (3, 3)],
            "world points are degenerate",
        ),
        ([(5, 5)] * 4, WORLD_CORNERS, "all the same point"),
        (  # two corners swapped: a bow-tie
            [(0, 400), (600, 400), (0, 0), (600, 0)],
            WORLD_CORNERS,
            "same order",
        ),
        ([(0, 400), (600, 400), (600, 0), (0, 0)], [*WORLD_CORNERS[:3], (0.0, 3.5)], "off the"),
    ],
)
def test_degenerate_calibrations_are_refused(pixels, worlds, says):
    with pytest.raises(InvalidParameter, match=says):
        Calibration(points=pairs(pixels, worlds))


def test_the_file_format(tmp_path):
    mount = Perspective.tilted()
    cal = mount.calibration()
    path = tmp_path / "cal.json"
    path.write_text(cal.to_json())
    raw = json.loads(path.read_text())
    assert raw["size_m"] == [4.0, 3.0] and raw["pixels"] == [320, 240]
    assert raw["camera_pixels"] == [800, 600]
    assert raw["points"][0] == {"pixel": [30.0, 585.0], "world": [0.0, 0.0]}
    again = load_calibration(path)
    assert np.allclose(again.homography(), cal.homography())
    # Defaults: the reference 4 x 3 m and 320 x 240 px; camera_pixels is optional.
    minimal = {
        "points": [
            {"pixel": list(p), "world": list(w)}
            for p, w in zip(mount.corners, WORLD_CORNERS, strict=True)
        ]
    }
    loaded = Calibration.from_json(json.dumps(minimal))
    assert loaded.geometry.resolution_m == pytest.approx(0.0125)
    for text, says in [
        ('{"points": []', "not valid JSON"),
        (json.dumps({**minimal, "lens": 1}), "lens: Extra inputs"),
        (json.dumps({**minimal, "pixels": [300, 240]}), "square pixels"),
        (json.dumps({**minimal, "pixels": [640]}), "pixels"),
        (json.dumps({"points": [{"pixel": [1, 2]}] * 4}), "world"),
    ]:
        with pytest.raises(InvalidParameter, match=says):
            Calibration.from_json(text, "cal.json")
    with pytest.raises(UnreadableInput, match="no such file"):
        load_calibration(tmp_path / "missing.json")


# -- bounded input (issue 24) ----------------------------------------------------------
def test_a_device_or_pipe_is_read_no_further_than_the_limit():
    with pytest.raises(UnreadableInput, match="more than 1 MiB"):
        load_calibration(Path("/dev/zero"))


def test_a_whole_number_too_long_to_read_is_one_line(tmp_path):
    path = tmp_path / "cal.json"
    path.write_text('{"pixels": [' + "1" * 5000 + ', 240], "points": []}')
    with pytest.raises(InvalidParameter, match="5000 digits") as info:
        load_calibration(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_pixels_the_server_would_refuse_are_refused():
    from shared.limits import MAX_WORKSPACE_PIXELS

    mount = Perspective.tilted()
    points = [
        {"pixel": list(p), "world": list(w)}
        for p, w in zip(mount.corners, WORLD_CORNERS, strict=True)
    ]
    with pytest.raises(InvalidParameter, match=str(MAX_WORKSPACE_PIXELS)):
        Calibration.from_json(json.dumps({"pixels": [4096, 3072], "points": points}), "cal.json")
    fine = Calibration.from_json(json.dumps({"pixels": [1280, 960], "points": points}))
    assert fine.pixels == (1280, 960)


# -- rectifying ----------------------------------------------------------------------
def test_rectify_undoes_the_tilted_view():
    scene = scene_by_name("several-boxes")
    image = Camera(scene, seed=1).frame((1.2, 2.1, 0.7))
    mount = Perspective.tilted()
    back = mount.calibration().rectify(mount.view(image))
    assert back.shape == image.shape
    diff = np.abs(back.astype(int) - image.astype(int))[6:-6, 6:-6]
    assert diff.mean() < 1.5 and np.percentile(diff, 99) < 8
    # The tilted camera sees all of the workspace at least as finely as it was rendered.
    least, most = mount.calibration().camera_px_per_pixel
    assert 1.0 < least < most


def test_a_camera_finer_than_needed_is_smoothed_before_the_warp():
    scene = scene_by_name("several-boxes")
    image = Camera(scene, seed=1).frame((1.2, 2.1, 0.7))
    mount = Perspective.tilted(2400, 1800)  # 3x the default: a pyramid halving first
    cal = mount.calibration()
    assert cal.camera_px_per_pixel[0] > 2
    back = cal.rectify(mount.view(image))
    diff = np.abs(back.astype(int) - image.astype(int))[6:-6, 6:-6]
    assert diff.mean() < 2.0
    with pytest.raises(InvalidParameter, match="calibrate again"):
        cal.rectify(np.zeros((600, 800, 3), np.uint8))


@pytest.mark.parametrize(("x", "y"), [(0.30625, 2.69375), (2.0, 1.5), (3.55, 0.4125)])
def test_a_world_point_lands_on_its_pixel(x, y):
    """DESIGN.md: rectified pixel (row, col) has its centre at x = (col + 0.5) s,
    y = (H - row - 0.5) s. A spot drawn in the camera's image where (x, y) is (by the
    corners' homography alone) is found there in the rectified image."""
    mount = Perspective.tilted()
    ((u, v),) = through(world_to_camera(mount), [(x, y)])
    rows, cols = np.mgrid[0:600, 0:800].astype(np.float64)
    spot = np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * 2.0**2)) * 250
    camera = np.repeat(np.rint(spot).astype(np.uint8)[..., None], 3, axis=2)
    out = mount.calibration().rectify(camera)[..., 0].astype(np.float64)
    rr, cc = np.mgrid[0:240, 0:320]
    w = out / out.sum()
    row, col = float((w * rr).sum()), float((w * cc).sum())
    want_col, want_row = rectified(x, y)
    assert (row, col) == pytest.approx((want_row, want_col), abs=0.1)
    # The workspace's corners are the outer edges of the corner pixels.
    cal = mount.calibration()
    assert cal.world_to_camera(0.0, 0.0) == pytest.approx(mount.corners[0], abs=1e-6)
    assert cal.geometry.pixel_to_world(239.0, 0.0) == pytest.approx((0.00625, 0.00625))


# -- markers -------------------------------------------------------------------------
def floor_with_markers(px_per_m: float, side_m: float, centres, missing=()) -> np.ndarray:
    """A top-down snapshot of a grey floor with the corner markers (on white paper)
    lying with their centres at ``centres``, their tops facing +y."""
    w, h = round(W_M * px_per_m), round(H_M * px_per_m)
    image = np.full((h, w), 150, np.uint8)
    for marker, (x, y) in zip(CORNER_MARKERS, centres, strict=True):
        if marker in missing:
            continue
        cells = marker_cells(marker)
        side = round(side_m * px_per_m)
        square = cv2.resize(cells, (side, side), interpolation=cv2.INTER_NEAREST)
        paper = side + 2 * (side // 6)
        sheet = np.full((paper, paper), 250, np.uint8)
        sheet[side // 6 : side // 6 + side, side // 6 : side // 6 + side] = square
        # The centre of the sheet at (x, y): top-left pixel index from the pixel edges.
        c0 = round(x * px_per_m - paper / 2)
        r0 = round((H_M - y) * px_per_m - paper / 2)
        image[r0 : r0 + paper, c0 : c0 + paper] = sheet
    return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)


def test_calibrate_from_markers_matches_the_mount():
    px_per_m = 400.0
    centres = corner_marker_positions((W_M, H_M), 0.15)
    top_down = floor_with_markers(px_per_m, 0.14, centres)
    mount = Perspective.tilted()
    snapshot = mount.view(top_down)
    cal = calibrate_from_markers(snapshot, inset_m=0.15)
    assert cal.camera_pixels == (800, 600)
    assert [p.world for p in cal.points] == [pytest.approx(c) for c in centres]
    truth = world_to_camera(mount)
    grid = [(x, y) for x in np.linspace(0, W_M, 9) for y in np.linspace(0, H_M, 7)]
    got = through(cal.homography(), through(truth, grid))
    want = np.array([rectified(x, y) for x, y in grid])
    assert np.abs(got - want).max() < 0.5  # rectified px: 6 mm


def test_a_missing_corner_marker_is_named():
    centres = corner_marker_positions((W_M, H_M))
    snapshot = Perspective.tilted().view(floor_with_markers(400.0, 0.14, centres, missing=(48,)))
    with pytest.raises(InvalidParameter, match=r"marker 48 \(top-right\)"):
        calibrate_from_markers(snapshot)


def test_the_centre_of_a_square_in_perspective():
    mount = Perspective.tilted()
    truth = world_to_camera(mount)
    square = through(truth, [(1.0, 1.0), (1.5, 1.0), (1.5, 1.5), (1.0, 1.5)])
    ((u, v),) = through(truth, [(1.25, 1.25)])
    assert marker_centre(square) == pytest.approx((u, v), abs=1e-9)
    assert np.linalg.norm(square.mean(axis=0) - (u, v)) > 0.1  # the mean would be off


def test_printed_markers_are_found():
    for marker in CORNER_MARKERS:
        sheet = marker_sheet(marker, 300)
        ids = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
        ).detectMarkers(sheet)[1]
        assert ids is not None and ids.ravel().tolist() == [marker]


def test_the_printed_ugv_disc_is_what_the_localizer_finds():
    from server.vision.localize import localize

    sheet = ugv_disc_sheet(400)[:400]  # the disc, without its caption
    floor = np.full((240, 320, 3), 170, np.uint8)
    # 0.20 m at 1.25 cm a pixel: 16 px across, its centre at pixel edges (100, 140).
    disc = cv2.resize(sheet, (16, 16), interpolation=cv2.INTER_AREA)
    floor[92:108, 132:148] = disc
    est = localize(floor, Camera(scene_by_name("several-boxes")).scene.geometry)
    assert (est.row, est.col) == pytest.approx((99.5, 139.5), abs=0.3)
    assert abs(est.theta) < math.radians(5)  # the yellow half faces +x


# -- the command line ----------------------------------------------------------------
def test_calibrate_and_print_markers_commands(tmp_path, capsys):
    assert main(["camera", "--print-markers", str(tmp_path / "m")]) == 0
    names = sorted(p.name for p in (tmp_path / "m").iterdir())
    assert names == [
        "marker-46-bottom-left.png",
        "marker-47-bottom-right.png",
        "marker-48-top-right.png",
        "marker-49-top-left.png",
        "ugv-disc.png",
    ]
    snapshot = tmp_path / "snap.png"
    centres = corner_marker_positions((W_M, H_M))
    cv2.imwrite(str(snapshot), Perspective.tilted().view(floor_with_markers(400.0, 0.13, centres)))
    out = tmp_path / "cal.json"
    capsys.readouterr()
    assert (
        main(
            [
                "camera",
                "--calibrate",
                str(snapshot),
                "--calibration",
                str(out),
                "--pixels",
                "640",
                "480",
            ]
        )
        == 0
    )
    said = capsys.readouterr().out
    assert "640x480 px workspace image" in said and "marker 48 (top-right)" in said
    cal = load_calibration(out)
    assert cal.pixels == (640, 480) and cal.camera_pixels == (800, 600)
    # Refusals, one line each.
    assert main(["camera", "--calibrate", str(snapshot)]) == 2
    assert "--calibration FILE" in capsys.readouterr().err
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640, 3), 128, np.uint8))
    assert main(["camera", "--calibrate", str(blank), "--calibration", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "46 (bottom-left)" in err and len(err.splitlines()) == 1
    assert (
        main(
            ["camera", "--calibrate", str(snapshot), "--calibration", str(out), "--size", "5", "3"]
        )
        == 2
    )
    assert "square pixels" in capsys.readouterr().err


def test_the_mounts_resolution_scales_with_its_size():
    small = Perspective.tilted(400, 300).calibration().camera_px_per_pixel
    big = Perspective.tilted().calibration().camera_px_per_pixel
    assert big[0] == pytest.approx(2 * small[0]) and small[0] < 1.0
    assert math.isfinite(big[1])
