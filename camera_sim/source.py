"""Frames from a real camera, a video file or a network stream (``ispace camera
--source``), read on a thread of their own: the I/O side of a real camera.

* :func:`parse_source` tells what a ``--source`` names: all digits is a device index
  (``0``, the first webcam), ``scheme://...`` a stream (``rtsp://``, ``http://``), and
  anything else a file (a video, or a device node such as ``/dev/video0``).
* :func:`open_source` opens it with ``cv2.VideoCapture`` and reads its first frame, or
  raises :class:`InvalidParameter` saying why it cannot.
* :class:`FrameReader` reads it on a thread and keeps only the newest frame: a reader
  that is slower than the camera gets the newest frame, never a queue of stale ones. A
  file is played at its own frame rate (or the one asked for), once, or over and over
  with ``loop``; then the reader is ``ended``. A device or stream is read as fast as it
  delivers, and reopened (with backoff) when it stops delivering.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from shared.errors import InvalidParameter

log = logging.getLogger("ispace.camera")

Image = npt.NDArray[np.uint8]
URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")
DEFAULT_FILE_FPS = 15.0
OPEN_TIMEOUT_MS = 5000
READ_TIMEOUT_MS = 5000
RETRY_S = (0.5, 5.0)  # first and longest wait before reopening a live source
SETTLE_S = 1.5  # how long a webcam is read before a snapshot is taken


@dataclass(frozen=True)
class SourceSpec:
    """What a ``--source`` names: ``target`` for ``cv2.VideoCapture`` (a device index,
    a path or a URL) and whether it is ``live`` (a device or a stream: no frame rate of
    its own to keep, no end)."""

    text: str
    target: int | str
    live: bool
    kind: str  # "device", "stream" or "file"


def parse_source(spec: str) -> SourceSpec:
    """The source ``spec`` names; InvalidParameter for an empty one or a missing file."""
    text = spec.strip()
    if not text:
        raise InvalidParameter("--source is empty: give a device index (0), a file or a URL")
    if text.isdigit():
        return SourceSpec(text, int(text), True, "device")
    if URL.match(text):
        return SourceSpec(text, text, True, "stream")
    path = Path(text).expanduser()
    if not path.exists():
        raise InvalidParameter(
            f"--source {text}: no such file (a webcam is a device index such as 0, a stream "
            "a URL such as rtsp://HOST/PATH)"
        )
    if path.is_dir():
        raise InvalidParameter(f"--source {text}: is a directory, not a video file")
    return SourceSpec(
        text, str(path), path.is_char_device(), "device" if path.is_char_device() else "file"
    )


@dataclass
class OpenedSource:
    """An opened source and its first frame (already read)."""

    spec: SourceSpec
    capture: Any  # cv2.VideoCapture
    first: Image
    fps: float | None  # the file's own frame rate, when it states one

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of its frames."""
        return int(self.first.shape[1]), int(self.first.shape[0])


def _capture(spec: SourceSpec, capture_size: tuple[int, int] | None) -> Any:
    # Timeouts for a stream only: FFmpeg takes them, but a backend that does not (V4L2,
    # for a webcam) refuses to open with a parameter it cannot apply.
    params: list[int] = []
    if spec.kind == "stream":
        params = [
            cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
            OPEN_TIMEOUT_MS,
            cv2.CAP_PROP_READ_TIMEOUT_MSEC,
            READ_TIMEOUT_MS,
        ]
    # OpenCV's backends each log a warning when they cannot open a source; the caller
    # says why in one line instead.
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        capture = cv2.VideoCapture(spec.target, cv2.CAP_ANY, params)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if capture.isOpened() and spec.live:
        capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # where the backend lets us: no backlog
        if capture_size is not None:
            # UVC webcams deliver their larger sizes at full rate as MJPG only.
            capture.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*"MJPG"))
            capture.set(cv2.CAP_PROP_FRAME_WIDTH, capture_size[0])
            capture.set(cv2.CAP_PROP_FRAME_HEIGHT, capture_size[1])
    return capture


def open_source(
    spec: str | SourceSpec, capture_size: tuple[int, int] | None = None
) -> OpenedSource:
    """Open a source and read its first frame; InvalidParameter saying why when it
    cannot be opened or yields no frame. ``capture_size`` (width, height) asks a device
    or stream for that size of frame."""
    parsed = parse_source(spec) if isinstance(spec, str) else spec
    capture = _capture(parsed, capture_size)
    what = {"device": "camera device", "stream": "stream", "file": "video file"}[parsed.kind]
    if not capture.isOpened():
        capture.release()
        hint = {
            "device": " (is a webcam plugged in, and free? is the user in the video group?)",
            "stream": " (is the URL right and the camera reachable?)",
            "file": " (is it a video OpenCV's FFmpeg can decode, such as .avi or .mp4?)",
        }[parsed.kind]
        raise InvalidParameter(f"--source {parsed.text}: the {what} cannot be opened{hint}")
    ok, first = capture.read()
    if not ok or first is None or first.size == 0:
        capture.release()
        raise InvalidParameter(f"--source {parsed.text}: the {what} opened but gave no frame")
    fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
    return OpenedSource(parsed, capture, _bgr(first), fps if 0.0 < fps <= 1000.0 else None)


def settled_frame(opened: OpenedSource, settle_s: float = SETTLE_S) -> Image:
    """A snapshot: for a file its first frame; for a device or stream the newest after
    ``settle_s`` seconds of reading, since a webcam's first frames come before its
    exposure and white balance have settled (often dark)."""
    image = opened.first
    if not opened.spec.live:
        return image
    deadline = time.monotonic() + settle_s
    while time.monotonic() < deadline:
        ok, frame = opened.capture.read()
        if not ok or frame is None or frame.size == 0:
            break
        image = _bgr(frame)
    return image


def _bgr(image: Any) -> Image:
    """A frame as BGR uint8 (a gray or BGRA capture converted)."""
    frame = np.asarray(image)
    if frame.dtype != np.uint8:
        frame = cv2.convertScaleAbs(frame)
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    elif frame.shape[2] == 4:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    return np.asarray(frame, np.uint8)


@dataclass(frozen=True)
class Frame:
    """One frame from a source: its index (1, 2, ... as published), its ``number``
    among the frames read from the source (0 for the first, counting those skipped, and
    on over a looped file's laps), when it was taken (on the reader's clock) and its
    pixels (BGR)."""

    index: int
    number: int
    t_capture: float
    image: Image


class FrameReader:
    """Reads an opened source on its own thread, keeping only the newest frame.

    Call :meth:`start`, then take frames with :meth:`newest` (or :meth:`wait`); ``on_frame``
    (called on the reader's thread) says that one has come. ``clock`` stamps each frame
    as it is taken. A file plays at ``fps`` (default: its own rate, else 15 fps), ending
    (``ended``) after its last frame unless ``loop``; a live source is read as fast as
    it delivers and reopened with backoff when it fails. :meth:`close` stops it.
    """

    def __init__(
        self,
        source: OpenedSource,
        fps: float | None = None,
        loop: bool = False,
        clock: Callable[[], float] = time.time,
        on_frame: Callable[[], None] | None = None,
        capture_size: tuple[int, int] | None = None,
    ) -> None:
        self.source = source
        self.live = source.spec.live
        self.period = 1.0 / (fps or source.fps or DEFAULT_FILE_FPS)
        self.loop = loop
        self.clock = clock
        self.on_frame = on_frame
        self.capture_size = capture_size
        self.read = 0  # frames taken from the source
        self.skipped = 0  # frames replaced by a newer one before anybody took them
        self.loops = 0
        self.ended = False
        self._cond = threading.Condition()
        self._newest: Frame | None = None
        self._taken = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera-source", daemon=True)

    # -- the consumer's side ------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def newest(self, after: int = 0) -> Frame | None:
        """The newest frame if it is newer than frame ``after``, else None."""
        with self._cond:
            frame = self._newest
            if frame is None or frame.index <= after:
                return None
            self._taken = frame.index
            return frame

    def wait(self, after: int = 0, timeout: float | None = None) -> Frame | None:
        """The newest frame newer than ``after``, waiting up to ``timeout`` seconds for
        one; None when none came or the source ended."""
        with self._cond:
            self._cond.wait_for(
                lambda: self.ended or (self._newest is not None and self._newest.index > after),
                timeout,
            )
        return self.newest(after)

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=READ_TIMEOUT_MS / 1000 + 1.0)
        self.source.capture.release()

    # -- the reader's thread ------------------------------------------------------------
    def _publish(self, image: Image) -> None:
        with self._cond:
            previous = self._newest
            if previous is not None and previous.index > self._taken:
                self.skipped += 1
            index = previous.index + 1 if previous is not None else 1
            self._newest = Frame(index, self.read - 1, self.clock(), image)
            self._cond.notify_all()
        if self.on_frame is not None:
            self.on_frame()

    def _end(self) -> None:
        with self._cond:
            self.ended = True
            self._cond.notify_all()
        if self.on_frame is not None:
            self.on_frame()

    def _run(self) -> None:
        try:
            if self.live:
                self._run_live()
            else:
                self._run_file()
        except Exception:  # a bug or a backend failure: end, and say so
            log.exception("the source %s failed", self.source.spec.text)
        finally:
            self._end()

    def _run_file(self) -> None:
        capture = self.source.capture
        image: Image | None = self.source.first
        due = time.monotonic()
        while not self._stop.is_set():
            if image is None:
                if not self.loop:
                    return
                capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
                self.loops += 1
                image = self._read(capture)
                if image is None:
                    return  # a file that cannot be rewound
            # Keep the file's pace: wait for this frame's time.
            delay = due - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            self.read += 1
            self._publish(image)
            # Behind (a slow decoder), the next frames come at once until the file's
            # clock is caught up: whoever takes frames then gets the newest of them.
            due += self.period
            image = self._read(capture)

    def _run_live(self) -> None:
        capture = self.source.capture
        self.read += 1
        self._publish(self.source.first)
        wait_s = RETRY_S[0]
        while not self._stop.is_set():
            image = self._read(capture)
            if image is not None:
                self.read += 1
                self._publish(image)
                wait_s = RETRY_S[0]
                continue
            log.warning(
                "the source %s gave no frame; reopening it in %.1f s", self.source.spec.text, wait_s
            )
            capture.release()
            if self._stop.wait(wait_s):
                return
            wait_s = min(wait_s * 2, RETRY_S[1])
            capture = _capture(self.source.spec, self.capture_size)
            self.source.capture = capture

    @staticmethod
    def _read(capture: Any) -> Image | None:
        ok, image = capture.read()
        if not ok or image is None or image.size == 0:
            return None
        return _bgr(image)
