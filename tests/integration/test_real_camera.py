"""A real camera, as a user with an overhead webcam runs it: ``ispace camera --source
VIDEO --calibration CAL`` as a process against a real server.

The "webcam" is a test video (camera_sim.video) filmed through a tilted mount, with its
truth and its calibration beside it. The camera process rectifies every frame and
streams it; the server must take them as the workspace's frames (320 x 240, the
calibration's size) and localize the UGV in them: a stand-in UGV connects over the
WebSocket (acknowledging its commands, nothing more), so that the server looks for it.
Offline, the same video rectified by the same calibration must localize to within
0.5 px and 2 degrees RMS of the truth, frame by frame. When the video ends the camera
exits 0.
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
import time

import cv2
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from camera_sim.calibration import load_calibration
from camera_sim.perspective import Perspective
from camera_sim.scenes import scene_by_name
from camera_sim.source import open_source
from camera_sim.video import CIRCLE_RADIUS_M, record, sidecar
from experiments.launcher import wait_for
from server.vision.localize import localize
from shared.wire import AckMsg, CommandMsg, decode_json, encode_json

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SECONDS = 6.0
FPS = 15.0


@pytest.fixture(scope="module")
def webcam(tmp_path_factory):
    """The test video, its truth and its calibration."""
    video = tmp_path_factory.mktemp("webcam") / "overhead.avi"
    rec = record(video, scene_by_name("several-boxes"), SECONDS, FPS, Perspective.tilted())
    assert rec.calibration is not None and rec.size == (800, 600)
    return video


class StandInUGV:
    """A UGV link to the server that acknowledges each command and does nothing else:
    the server localizes only the UGVs that are connected."""

    def __init__(self, system, ugv_id: str = "ugv1") -> None:
        self.stack = contextlib.ExitStack()
        self.ws = self.stack.enter_context(
            connect(
                f"{system.ws}/ws/ugv/{ugv_id}",
                additional_headers=system.auth,
                open_timeout=10,
                proxy=None,
            )
        )
        self.commands = 0
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        try:
            for raw in self.ws:
                msg = decode_json(raw)
                if isinstance(msg, CommandMsg):
                    self.commands += 1
                    now = time.time()
                    self.ws.send(encode_json(AckMsg(seq=msg.seq, t_recv=now, t_apply=now)))
        except ConnectionClosed:
            pass

    def close(self) -> None:
        self.stack.close()
        self.thread.join(timeout=5)


def test_the_server_sees_the_ugv_through_a_calibrated_webcam(system, webcam):
    calibration = sidecar(webcam, "calibration")
    # The video's UGV drives its circle whatever the server sends: bounded by the
    # drive's top speed, not by the commands (server.pose_gate).
    system.start_server(pose_gate="top_speed")
    ugv = StandInUGV(system)
    try:
        camera = system.spawn(
            "camera",
            "camera",
            "--server",
            system.ws,
            "--source",
            str(webcam),
            "--calibration",
            str(calibration),
        )
        # The server localizes the UGV in the rectified frames: every estimate lies on
        # the scripted circle, heading along it (a check that needs no clock).
        poses = []

        def estimates():
            pose = system.status().get("pose")
            if pose is not None and (not poses or pose != poses[-1]):
                poses.append(pose)
            return len(poses) >= 10

        wait_for(estimates, 60, "the server's estimates of the UGV", interval=0.1)
        for pose in poses:
            dx, dy = pose["x"] - 2.0, pose["y"] - 1.5
            assert math.hypot(dx, dy) == pytest.approx(CIRCLE_RADIUS_M, abs=0.02), pose
            tangent = math.atan2(dy, dx) + math.pi / 2
            assert abs(math.remainder(pose["theta"] - tangent, 2 * math.pi)) < math.radians(6)
        workspace = system.http.get("/api/workspace", headers=system.auth).json()
        assert (workspace["width_px"], workspace["height_px"]) == (320, 240)
        # The video plays once, at its pace, and then the camera is done.
        assert camera.wait(timeout=SECONDS + 30) == 0
        # Every frame arrives; those before the clock is synchronized are not used.
        frames = system.metric("ispace_frames_total")
        unsynced = system.metric("ispace_unsynced_frames_total")
        assert 0.6 * SECONDS * FPS <= frames <= SECONDS * FPS, frames
        assert system.metric("ispace_bad_frames_total") == 0
        assert ugv.commands > 10
    finally:
        ugv.close()
    log = (system.tmp / "camera.log").read_text()
    assert "ended after 90 frames" in log, log[-2000:]
    print(f"{len(poses)} estimates, {frames:.0f} frames used, {unsynced:.0f} unsynced; camera:")
    print(log.splitlines()[-1])


def test_the_rectified_video_localizes_to_its_truth(webcam):
    """Offline, frame by frame: what the server's localizer makes of each rectified
    frame (JPEG-encoded at 85, as it goes over the wire) against the truth file."""
    calibration = load_calibration(sidecar(webcam, "calibration"))
    truth = json.loads(sidecar(webcam, "truth").read_text())["frames"]
    geometry = calibration.geometry
    opened = open_source(str(webcam))
    capture = opened.capture
    position, heading = [], []
    frame = opened.first
    for t in truth:
        assert frame is not None, f"the video ended at frame {t['frame']}"
        rectified = calibration.rectify(frame)
        ok, jpeg = cv2.imencode(".jpg", rectified, [cv2.IMWRITE_JPEG_QUALITY, 85])
        assert ok
        est = localize(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), geometry)
        row, col = geometry.world_to_pixel(t["x"], t["y"])
        position.append(math.hypot(est.row - row, est.col - col))
        heading.append(math.degrees(math.remainder(est.theta - t["theta"], 2 * math.pi)))
        ok, frame = capture.read()
        frame = frame if ok else None
    capture.release()
    assert len(position) == SECONDS * FPS
    rms_px = math.sqrt(np.mean(np.square(position)))
    rms_deg = math.sqrt(np.mean(np.square(heading)))
    assert rms_px <= 0.5, f"position RMS {rms_px:.3f} px"
    assert rms_deg <= 2.0, f"heading RMS {rms_deg:.2f} deg"
