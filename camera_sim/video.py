"""Test videos with known truth (``ispace camera --record OUT.avi``): a UGV driving a
scripted path through a rendered scene, optionally seen through a tilted camera mount
(:class:`camera_sim.perspective.Perspective`), written with OpenCV's own Motion JPEG
writer (``cv2.CAP_OPENCV_MJPEG``: an AVI, at quality 95, which every OpenCV build
writes and its FFmpeg reads).

Beside ``OUT.avi`` it writes ``OUT.truth.json``, the true pose of every frame::

    {"video": "OUT.avi", "fps": 15.0, "scene": "several-boxes", "size_m": [4.0, 3.0],
     "pixels": [320, 240], "speed_m_s": 0.2, "perspective": true,
     "frames": [{"frame": 0, "t": 0.0, "x": 2.0, "y": 0.5, "theta": 0.0}, ...]}

(``pixels``: the top-down rendering's size, the rectified image's too) and, with the
perspective, ``OUT.calibration.json``: the mount's exact calibration, to play the video
back with ``ispace camera --source OUT.avi --calibration OUT.calibration.json``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from camera_sim.camera import Camera
from camera_sim.perspective import Perspective
from camera_sim.scenes import Pose, Scene
from shared.errors import InvalidParameter, UnreadableInput

SPEED_M_S = 0.2
# The scripted path: a circle about the workspace's middle, counter-clockwise.
CIRCLE_RADIUS_M = 1.0
VIDEO_QUALITY = 95  # Motion JPEG quality: a camera's own compression, kept mild
MAX_SECONDS = 600.0


def scripted_pose(
    t_s: float,
    size_m: tuple[float, float] = (4.0, 3.0),
    speed_m_s: float = SPEED_M_S,
    radius_m: float = CIRCLE_RADIUS_M,
) -> Pose:
    """Where the scripted UGV is ``t_s`` seconds in: on a circle of ``radius_m`` about
    the workspace's middle at ``speed_m_s``, counter-clockwise, starting at its bottom
    heading +x (so the heading sweeps every direction once a lap)."""
    cx, cy = size_m[0] / 2, size_m[1] / 2
    phi = -math.pi / 2 + speed_m_s * t_s / radius_m
    theta = math.atan2(math.sin(phi + math.pi / 2), math.cos(phi + math.pi / 2))
    return cx + radius_m * math.cos(phi), cy + radius_m * math.sin(phi), theta


def sidecar(video: Path, kind: str) -> Path:
    """``OUT.truth.json`` or ``OUT.calibration.json`` beside ``OUT.avi``."""
    return video.with_name(f"{video.stem}.{kind}.json")


@dataclass(frozen=True)
class Recording:
    video: Path
    truth: Path
    calibration: Path | None
    frames: int
    size: tuple[int, int]  # (width, height) of the video's frames


def record(
    path: Path,
    scene: Scene,
    seconds: float,
    fps: float = 15.0,
    perspective: Perspective | None = None,
    seed: int = 0,
    marker: int | None = None,
    speed_m_s: float = SPEED_M_S,
) -> Recording:
    """Render ``seconds`` of the scripted UGV in ``scene`` at ``fps`` to ``path`` (an
    ``.avi``), through ``perspective`` if given, and write the truth (and the
    calibration) beside it. ``marker``: the UGV carries that ArUco marker instead of
    the disc marking."""
    if path.suffix.lower() != ".avi":
        raise InvalidParameter(f"--record: {path} must end in .avi (Motion JPEG)")
    if not 0 < seconds <= MAX_SECONDS:
        raise InvalidParameter(f"--seconds must be more than 0 and at most {MAX_SECONDS:g}")
    if not 0 < fps <= 120:
        raise InvalidParameter(f"the frame rate must be more than 0 and at most 120, not {fps}")
    if not path.parent.is_dir():
        raise UnreadableInput(f"{path}: cannot be written (no folder {path.parent})")
    camera = Camera(scene, seed=seed)
    geo = scene.geometry
    size = perspective.size if perspective is not None else (geo.width, geo.height)
    # OpenCV's own Motion JPEG writer: in every build, and it keeps the quality asked.
    fourcc = cv2.VideoWriter.fourcc(*"MJPG")
    writer = cv2.VideoWriter(str(path), cv2.CAP_OPENCV_MJPEG, fourcc, fps, size)
    if not writer.isOpened():
        raise UnreadableInput(f"{path}: cannot be written (OpenCV's video writer refused it)")
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, VIDEO_QUALITY)
    frames = []
    count = int(math.floor(seconds * fps + 1e-9))
    try:
        for i in range(count):
            t = i / fps
            pose = scripted_pose(t, geo.size_m, speed_m_s)
            image = camera.frame_ugvs([(pose, marker)], t)
            if perspective is not None:
                image = perspective.view(image)
            writer.write(np.ascontiguousarray(image))
            x, y, theta = pose
            frames.append({"frame": i, "t": t, "x": x, "y": y, "theta": theta})
    finally:
        writer.release()
    if not path.is_file() or path.stat().st_size == 0:
        raise UnreadableInput(f"{path}: the video writer wrote nothing")
    truth = {
        "video": path.name,
        "fps": fps,
        "scene": scene.name,
        "size_m": list(geo.size_m),
        "pixels": [geo.width, geo.height],
        "speed_m_s": speed_m_s,
        "perspective": perspective is not None,
        "marker": marker,
        "frames": frames,
    }
    truth_path = sidecar(path, "truth")
    calibration_path = None
    try:
        truth_path.write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")
        if perspective is not None:
            calibration = perspective.calibration(geo.size_m, (geo.width, geo.height))
            calibration_path = sidecar(path, "calibration")
            calibration_path.write_text(calibration.to_json(), encoding="utf-8")
    except OSError as exc:
        raise UnreadableInput(f"{path.parent}: cannot be written ({exc.strerror or exc})") from exc
    return Recording(path, truth_path, calibration_path, count, size)
