"""Frames from a source (camera_sim.source): what --source names, a video file played
back at its pace (once or looped), the newest frame winning, one-line refusals; test
videos (camera_sim.video); and the camera process's sides of a real camera and of a
fleet: its settings, and one truth endpoint per UGV."""

from __future__ import annotations

import asyncio
import json
import math
import time

import cv2
import numpy as np
import pytest
from websockets.asyncio.server import serve

from camera_sim.camera import Camera
from camera_sim.process import CameraProcess, CameraSettings
from camera_sim.scenes import scene_by_name
from camera_sim.source import (
    FrameReader,
    OpenedSource,
    SourceSpec,
    open_source,
    parse_source,
    settled_frame,
)
from camera_sim.video import record, scripted_pose, sidecar
from ispace_cli import main
from shared.errors import InvalidParameter
from shared.wire import PoseMsg, encode_json

SCENE = "several-boxes"


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """A top-down test video: 12 frames at 15 fps of the scripted UGV."""
    path = tmp_path_factory.mktemp("video") / "drive.avi"
    rec = record(path, scene_by_name(SCENE), 12 / 15, fps=15.0, seed=2)
    assert rec.frames == 12 and rec.calibration is None
    return path


def read_all(reader: FrameReader, timeout_s: float = 10.0):
    frames, last = [], 0
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        frame = reader.wait(last, 0.5)
        if frame is not None:
            frames.append(frame)
            last = frame.index
        elif reader.ended:
            return frames
    raise AssertionError("the reader did not end")


def test_what_a_source_names(tmp_path):
    assert parse_source("0").target == 0 and parse_source("0").kind == "device"
    assert parse_source(" 12 ").target == 12 and parse_source("12").live
    for url in ("rtsp://cam.local:554/stream1", "http://10.0.0.2:8080/video"):
        spec = parse_source(url)
        assert spec.kind == "stream" and spec.target == url and spec.live
    clip = tmp_path / "clip.avi"
    clip.write_bytes(b"")
    spec = parse_source(str(clip))
    assert spec.kind == "file" and not spec.live and spec.target == str(clip)
    with pytest.raises(InvalidParameter, match=r"no such file.*device index such as 0"):
        parse_source(str(tmp_path / "nothing.avi"))
    with pytest.raises(InvalidParameter, match="directory"):
        parse_source(str(tmp_path))
    with pytest.raises(InvalidParameter, match="empty"):
        parse_source("  ")


def test_sources_that_give_no_frames_are_refused_in_one_line(tmp_path):
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video at all" * 100)
    with pytest.raises(InvalidParameter, match=r"junk\.avi: the video file"):
        open_source(str(junk))
    with pytest.raises(InvalidParameter, match="camera device cannot be opened"):
        open_source("97")


def test_a_written_video_plays_back_its_frames_at_its_pace(video):
    opened = open_source(str(video))
    assert opened.fps == pytest.approx(15.0) and opened.size == (320, 240)
    reader = FrameReader(opened)
    t0 = time.monotonic()
    reader.start()
    try:
        frames = read_all(reader)
    finally:
        reader.close()
    elapsed = time.monotonic() - t0
    assert [f.number for f in frames] == list(range(12))  # each frame, once, in order
    assert [f.index for f in frames] == list(range(1, 13))
    # At its pace: 11 frame periods at least (the reader sleeps to each frame's time,
    # less one tick of slack); at most 1.5 s more, for a loaded machine's start-up and
    # scheduling, which can only delay frames, never bring them early.
    assert 11 / 15 - 0.05 < elapsed < 11 / 15 + 1.5
    gaps = np.diff([f.t_capture for f in frames])
    assert np.median(gaps) == pytest.approx(1 / 15, abs=0.02)
    # Each is the frame rendered for it: Motion JPEG (at quality 95) takes some of the
    # sensor noise away, so they are compared smoothed.
    camera = Camera(scene_by_name(SCENE), seed=2)
    truth = json.loads(sidecar(video, "truth").read_text())
    assert truth["pixels"] == [320, 240] and len(truth["frames"]) == 12
    for f, t in zip(frames, truth["frames"], strict=True):
        assert scripted_pose(t["t"]) == pytest.approx((t["x"], t["y"], t["theta"]))
        want = camera.frame_ugvs([((t["x"], t["y"], t["theta"]), None)], t["t"])
        gap = smoothed_gap(f.image, want)
        assert gap.mean() < 1.2 and gap.max() < 15
        assert smoothed_gap(f.image, camera.frame(None)).max() > 60  # the UGV is in it


def smoothed_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    blur = [cv2.GaussianBlur(x.astype(np.float32), (0, 0), 2.0) for x in (a, b)]
    return np.abs(blur[0] - blur[1])


def test_the_newest_frame_wins_and_a_file_can_loop(video):
    # Far faster than anyone takes frames: only the newest is kept, the last one wins.
    reader = FrameReader(open_source(str(video)), fps=2000.0)
    reader.start()
    deadline = time.monotonic() + 10
    while not reader.ended and time.monotonic() < deadline:
        time.sleep(0.01)
    reader.close()
    newest = reader.newest()
    assert reader.ended and newest is not None and newest.number == 11
    assert reader.read == 12 and reader.skipped >= 1
    # Looped: past its end it starts again, frame numbers going on.
    reader = FrameReader(open_source(str(video)), fps=200.0, loop=True)
    reader.start()
    try:
        deadline = time.monotonic() + 10
        # The loop count goes up as the file is rewound, before its first frame is
        # read again: so wait for the frame past two whole passes, not for the count.
        while reader.read <= 24 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert reader.read > 24 and reader.loops >= 2 and not reader.ended
        newest = reader.newest()
        assert newest is not None and newest.number >= 24
    finally:
        reader.close()


def test_a_live_source_that_stops_delivering_is_reopened(video, caplog):
    # A stream that ends (the file, taken as a stream) is opened again after a pause.
    opened = open_source(str(video))
    live = OpenedSource(SourceSpec(str(video), str(video), True, "stream"), *rest(opened))
    reader = FrameReader(live)
    reader.start()
    try:
        deadline = time.monotonic() + 10
        while reader.read <= 14 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert reader.read > 14 and not reader.ended
    finally:
        reader.close()
    assert "gave no frame; reopening it" in caplog.text


def test_a_webcam_snapshot_waits_for_the_exposure_to_settle(video):
    opened = open_source(str(video))
    assert settled_frame(opened) is opened.first  # a file: its first frame
    live = OpenedSource(SourceSpec(str(video), str(video), True, "device"), *rest(opened))
    later = settled_frame(live, settle_s=0.2)
    assert later is not opened.first and later.shape == opened.first.shape
    opened.capture.release()


def rest(opened: OpenedSource):
    return opened.capture, opened.first, opened.fps


def test_a_perspective_recording_and_its_calibration(tmp_path, capsys):
    out = tmp_path / "tilted.avi"
    assert main(["camera", "--record", str(out), "--seconds", "0.2", "--perspective"]) == 0
    assert "3 frames, 800x600 px" in capsys.readouterr().out
    cal_path = sidecar(out, "calibration")
    opened = open_source(str(out))
    assert opened.size == (800, 600)
    opened.capture.release()
    # The process's settings take it, and refuse a calibration made for another size.
    settings = CameraSettings(source=str(out), calibration=cal_path)
    assert settings.fps is None and settings.frame_rate == 15.0
    cal = json.loads(cal_path.read_text())
    cal["camera_pixels"] = [640, 480]
    other = tmp_path / "other.json"
    other.write_text(json.dumps(cal))
    with pytest.raises(InvalidParameter, match="made for 640 x 480 px"):
        CameraProcess(CameraSettings(source=str(out), calibration=other))
    assert main(["camera", "--record", str(tmp_path / "x.mp4"), "--seconds", "1"]) == 2
    assert ".avi" in capsys.readouterr().err
    frame = tmp_path / "frame.png"
    args = ["camera", "--source", str(out), "--calibration", str(cal_path)]
    assert main([*args, "--save-frame", str(frame)]) == 0
    assert cv2.imread(str(frame)).shape == (240, 320, 3)


def test_the_camera_takes_several_truth_endpoints():
    s = CameraSettings(ugv_truth="ws://127.0.0.1:8001, http://127.0.0.1:8002,")
    assert s.ugv_truth == ["ws://127.0.0.1:8001", "ws://127.0.0.1:8002"]
    s = CameraSettings(ugv_truth=["ws://a:1", "ws://b:2", "ws://a:1"])
    assert s.ugv_truth == ["ws://a:1", "ws://b:2"]
    assert CameraSettings().ugv_truth == ["ws://127.0.0.1:8001"]
    with pytest.raises(InvalidParameter, match="--ugv-truth"):
        CameraSettings(ugv_truth="ws://a:1,127.0.0.1:8002")
    assert CameraSettings(capture_size="1280x720").capture_size == (1280, 720)
    with pytest.raises(InvalidParameter, match="WIDTHxHEIGHT"):
        CameraSettings(capture_size="big")


def test_the_env_lists_truth_endpoints(monkeypatch):
    monkeypatch.setenv("ISPACE_CAMERA_UGV_TRUTH", "ws://h:1,ws://h:2")
    assert CameraSettings().ugv_truth == ["ws://h:1", "ws://h:2"]


def test_each_truth_endpoint_is_followed_and_one_that_drops_leaves_the_picture():
    async def scenario() -> None:
        async def publisher(x: float, marker: int | None):
            async def handler(ws):
                while True:
                    msg = PoseMsg(t=time.time(), x=x, y=1.0, theta=0.0, marker=marker)
                    await ws.send(encode_json(msg))
                    await asyncio.sleep(0.02)

            return await serve(handler, "127.0.0.1", 0)

        one, two = await publisher(1.0, 3), await publisher(2.5, None)
        urls = [f"ws://127.0.0.1:{s.sockets[0].getsockname()[1]}" for s in (one, two)]
        camera = CameraProcess(CameraSettings(ugv_truth=urls))
        tasks = [asyncio.create_task(camera.follow_truth(u)) for u in camera.settings.ugv_truth]
        try:
            for _ in range(200):
                if len(camera.truths) == 2:
                    break
                await asyncio.sleep(0.02)
            assert sorted(camera.ugvs()) == [((1.0, 1.0, 0.0), 3), ((2.5, 1.0, 0.0), None)]
            frame = camera.camera.frame_ugvs(camera.ugvs())
            assert frame.shape == (240, 320, 3)
            one.close()  # the first UGV's endpoint goes away: only it leaves the picture
            await one.wait_closed()
            for _ in range(200):
                if len(camera.truths) == 1:
                    break
                await asyncio.sleep(0.02)
            assert camera.ugvs() == [((2.5, 1.0, 0.0), None)]
        finally:
            for task in tasks:
                task.cancel()
            two.close()
            await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run(asyncio.wait_for(scenario(), 20))


def test_the_scripted_path_is_a_circle_at_the_speed():
    a, b = scripted_pose(3.0), scripted_pose(3.1)
    assert math.hypot(b[0] - a[0], b[1] - a[1]) / 0.1 == pytest.approx(0.2, rel=1e-3)
    for t in np.linspace(0, 40, 17):
        x, y, theta = scripted_pose(float(t))
        assert math.hypot(x - 2.0, y - 1.5) == pytest.approx(1.0)
        # The heading is the circle's tangent, counter-clockwise.
        tangent = math.atan2(y - 1.5, x - 2.0) + math.pi / 2
        assert math.remainder(theta - tangent, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_a_source_larger_than_the_server_takes_is_refused_without_a_calibration(tmp_path):
    """Frames sent as they are must be within the server's pixel cap: 1400 x 1000 px
    would be refused frame after frame, so the camera refuses to start with them (a
    snapshot of them, for --calibrate, is still taken)."""
    from camera_sim.process import save_empty_frame

    path = tmp_path / "big.avi"
    writer = cv2.VideoWriter(
        str(path), cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter.fourcc(*"MJPG"), 15.0, (1400, 1000)
    )
    for _ in range(3):
        writer.write(np.full((1000, 1400, 3), 128, np.uint8))
    writer.release()
    settings = CameraSettings(source=str(path))
    with pytest.raises(InvalidParameter, match="1400 x 1000") as info:
        CameraProcess(settings)
    assert "--calibration" in str(info.value) and "1310720" in str(info.value)
    assert save_empty_frame(settings, tmp_path / "snapshot.png") == (1400, 1000)
