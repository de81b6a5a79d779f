import cv2
import numpy as np
import pytest

from camera_sim.camera import render
from camera_sim.scenes import Box, Scene, several_boxes
from server.vision.edges import (
    EdgeParams,
    auto_threshold,
    detect_edges,
    estimate_noise_sigma,
    to_gray,
    zero_crossings,
)
from shared.errors import BadImage
from shared.geometry import GridGeometry


def boundary_of(mask: np.ndarray) -> np.ndarray:
    """Pixels of the mask that touch a non-mask pixel, and their outside neighbours."""
    m = mask.astype(np.uint8)
    k = np.ones((3, 3), np.uint8)
    return (cv2.dilate(m, k) - cv2.erode(m, k)).astype(bool)


def near(a: np.ndarray, b: np.ndarray, px: int = 1) -> np.ndarray:
    """Pixels of a within px (chessboard) of a pixel of b."""
    return a & cv2.dilate(b.astype(np.uint8), np.ones((2 * px + 1,) * 2, np.uint8)).astype(bool)


@pytest.mark.parametrize("noise", [0.0, 3.0, 6.0])
def test_edges_follow_known_outlines(noise):
    scene = several_boxes()
    truth = boundary_of(scene.truth_mask())
    edges = detect_edges(render(scene, noise_sigma=noise, seed=7))
    # Each true outline is found: nearly every outline pixel has an edge within 1 px...
    found = near(truth, edges).sum() / truth.sum()
    assert found > 0.97
    # ...and nearly no edge lies away from an outline.
    false = (edges & ~near(edges, truth)).sum()
    assert false <= 0.01 * edges.sum()


def test_flat_image_has_no_edges():
    flat = np.full((60, 80), 128, np.uint8)
    assert not detect_edges(flat).any()


def test_noise_only_gives_almost_no_edges(rng):
    noisy = np.clip(128 + rng.normal(0, 5, (120, 160)), 0, 255).astype(np.uint8)
    assert detect_edges(noisy).sum() <= 2


def test_noise_estimate_tracks_sigma(rng):
    scene = several_boxes()
    for sigma in (2.0, 4.0, 8.0):
        gray = to_gray(render(scene, noise_sigma=sigma, seed=1))
        # Colour mixing to gray averages noise down by about 1/sqrt(3)...0.6.
        assert 0.45 * sigma < estimate_noise_sigma(gray) < 0.8 * sigma


def test_auto_threshold_rises_with_noise():
    scene = several_boxes()
    params = EdgeParams(min_contrast=0.0)
    low = auto_threshold(to_gray(render(scene, noise_sigma=2.0)), params)
    high = auto_threshold(to_gray(render(scene, noise_sigma=8.0)), params)
    assert 3.0 < high / low < 5.0
    assert auto_threshold(to_gray(render(scene)), EdgeParams(contrast_threshold=7.5)) == 7.5


def test_threshold_rejects_weak_edges():
    geo = GridGeometry(60, 80, 0.05)
    scene = Scene("one", geo, (Box(2.0, 1.5, 1.0, 1.0),), (0.5, 0.5, 0.0), (3.5, 2.5))
    image = render(scene, noise_sigma=0.0)
    assert detect_edges(image).any()
    assert not detect_edges(image, EdgeParams(contrast_threshold=500.0)).any()


def test_zero_crossings_separate_signs():
    log = np.array([[1.0, 1.0, -1.0, -1.0]] * 3, np.float32)
    zc = zero_crossings(log)
    assert zc[:, 1].all() or zc[:, 2].all()
    assert zc.sum() == 3


@pytest.mark.parametrize("bad", [np.zeros((0, 5), np.uint8), np.zeros((4, 4, 2), np.uint8)])
def test_bad_arrays(bad):
    with pytest.raises(BadImage):
        detect_edges(bad)
