"""The paper's two-branch edge detector against cv2.Canny, on images with known outlines.

    python -m bench.edges [--repeat 20]

Scenes are rendered with Gaussian pixel noise; the truth is each obstacle's outline.
"found" is the fraction of true outline pixels with a detected edge within 1 px;
"false" is the number of detected pixels farther than 1 px from every outline. Canny
gets the same Gaussian sigma and the same contrast criterion (its high threshold is our
threshold in its Sobel units, its low one half of that), so only the method differs.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from camera_sim.camera import render
from camera_sim.scenes import Scene, random_boxes, several_boxes
from server.vision.edges import EdgeParams, auto_threshold, detect_edges, to_gray

BoolImage = npt.NDArray[np.bool_]


def outline(mask: BoolImage) -> BoolImage:
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return mask & ~inner


def within_1px(mask: BoolImage) -> BoolImage:
    return cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)


def canny(image: npt.NDArray[Any], params: EdgeParams) -> BoolImage:
    gray = to_gray(image)
    high = 8.0 * auto_threshold(gray, params)  # our contrast is Sobel / 8
    smoothed = cv2.GaussianBlur(gray, (0, 0), params.sigma)
    u8 = np.clip(smoothed, 0, 255).astype(np.uint8)
    return cv2.Canny(u8, high / 2, high, L2gradient=True) > 0


def score(edges: BoolImage, truth: BoolImage) -> tuple[float, int]:
    found = float((truth & within_1px(edges)).sum() / truth.sum())
    false = int((edges & ~within_1px(truth)).sum())
    return found, false


def timed(fn: Callable[[], BoolImage], repeat: int) -> tuple[float, BoolImage]:
    times = []
    out = fn()
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeat", type=int, default=20)
    args = p.parse_args()
    params = EdgeParams()
    scenes: list[Scene] = [several_boxes(), *(random_boxes(seed) for seed in range(1, 4))]
    print("| scene | noise sigma | detector | ms | found within 1 px | false pixels |")
    print("|---|---:|---|---:|---:|---:|")
    totals: dict[str, list[float]] = {"ours": [], "canny": []}
    for scene in scenes:
        truth = outline(scene.truth_mask())
        for noise in (2.0, 5.0, 10.0):
            image = render(scene, noise_sigma=noise, seed=11)
            for name, fn in (("ours", detect_edges), ("canny", canny)):
                ms, edges = timed(lambda fn=fn, image=image: fn(image, params), args.repeat)  # type: ignore[misc]
                found, false = score(edges, truth)
                totals[name].append(found)
                print(
                    f"| {scene.name} | {noise:.0f} | {name} | {ms:.2f} | {100 * found:.1f} % "
                    f"| {false} |"
                )
    for name, found in totals.items():
        print(f"\nmean found within 1 px, {name}: {100 * statistics.mean(found):.1f} %", end="")
    print()


if __name__ == "__main__":
    main()
