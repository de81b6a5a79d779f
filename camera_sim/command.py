"""``ispace camera``: the overhead camera's command line, simulated or real.

Only the options are defined here; the process (``camera_sim.process``, with its
websockets) is imported when the command runs. Besides running the camera it has four
one-shot jobs, each of which writes its files and exits: ``--save-frame`` (the empty
workspace, or a source's snapshot), ``--calibrate`` (a calibration from a snapshot of the
corner markers), ``--print-markers`` (the corner markers, to print) and ``--record`` (a
test video with its truth). See ``docs/camera.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

HELP = "run the simulated overhead camera, or save its view of the empty workspace"


def register(sub: Any) -> None:
    from camera_sim.scene_files import SCENARIO_HELP, scenario_argument, scenes_help

    c = sub.add_parser(
        "camera",
        help=HELP,
        description=(
            "Run the simulated overhead camera. It follows the true pose of each UGV (from "
            "--ugv-truth, once per UGV), renders the scene at 15 fps and streams JPEG frames "
            "to the server's /ws/camera endpoint with the token in ISPACE_TOKEN. A lost link "
            "is retried; a refused token ends it (exit status 2). With --save-frame it only "
            "writes the scene's empty workspace, as it sees it, to a file and exits: the "
            "image to upload as the workspace (PUT /api/workspace). With --source it streams "
            "a real camera, a video file or a stream instead, each frame rectified to the "
            "top-down workspace with --calibration (docs/camera.md). Every option of the "
            "running camera can also be set as ISPACE_CAMERA_<NAME>."
        ),
    )
    c.add_argument(
        "--server",
        default=None,
        help="the server, ws://HOST:PORT or http://HOST:PORT (default ws://127.0.0.1:8000)",
    )
    c.add_argument(
        "--ugv-truth",
        action="append",
        default=None,
        metavar="URL",
        help="a UGV's true-pose WebSocket, ws://HOST:PORT (default ws://127.0.0.1:8001); "
        "give it once per UGV of a fleet (ISPACE_CAMERA_UGV_TRUTH: comma-separated)",
    )
    c.add_argument("--scene", default=None, help=f"render {scenes_help()}")
    c.add_argument(
        "--scenario",
        type=scenario_argument,
        default=None,
        metavar="FILE|NAME",
        help=f"render {SCENARIO_HELP}; its movers move in real time from the camera's start",
    )
    c.add_argument(
        "--scenario-epoch",
        type=float,
        default=None,
        metavar="UNIX_S",
        help="the wall-clock time that is the scenario's t = 0 (default: the camera's start)",
    )
    c.add_argument(
        "--workspace",
        type=Path,
        default=None,
        metavar="IMG",
        help="render this empty-workspace image (PNG/JPEG, 4 x 3 m) instead of a scene",
    )
    c.add_argument("--seed", type=int, default=None, help="seed of the sensor noise (default 0)")
    c.add_argument(
        "--clock-offset",
        type=float,
        default=None,
        metavar="S",
        help="run the camera's clock this many seconds ahead of the host's (tests clock sync)",
    )
    c.add_argument(
        "--fps",
        type=float,
        default=None,
        help="frames a second: of the simulated camera (default 15), or the pace a video "
        "--source plays at (default: the file's own)",
    )
    real = c.add_argument_group("a real camera (docs/camera.md)")
    real.add_argument(
        "--source",
        default=None,
        metavar="SOURCE",
        help="stream this instead of rendering: a webcam's device index (0), a video file "
        "or a stream URL (rtsp://..., http://...); no UGV truth is followed",
    )
    real.add_argument(
        "--calibration",
        type=Path,
        default=None,
        metavar="FILE",
        help="the calibration (JSON) that rectifies the source's frames to the top-down "
        "workspace; without it the source must already show the workspace top-down, "
        "filling the frame. With --calibrate: the file to write",
    )
    real.add_argument(
        "--loop",
        action="store_true",
        default=None,
        help="play a video --source over and over (default: once, then exit 0)",
    )
    real.add_argument(
        "--capture-size",
        type=int,
        nargs=2,
        default=None,
        metavar=("W", "H"),
        help="ask the device or stream for W x H px frames (such as 1280 720)",
    )
    real.add_argument(
        "--size",
        type=float,
        nargs=2,
        default=[4.0, 3.0],
        metavar=("X_M", "Y_M"),
        help="with --calibrate: the workspace's size in meters (default 4 3; the server's "
        "must agree)",
    )
    real.add_argument(
        "--pixels",
        type=int,
        nargs=2,
        default=[320, 240],
        metavar=("W", "H"),
        help="with --calibrate: the rectified image's size in px, the aspect of --size "
        "(default 320 240, 1.25 cm a pixel)",
    )
    real.add_argument(
        "--marker-inset",
        type=float,
        default=0.10,
        metavar="M",
        help="with --calibrate: how far each corner marker's centre is from both edges at "
        "its corner, meters (default 0.10)",
    )
    real.add_argument(
        "--marker-px",
        type=int,
        default=600,
        metavar="PX",
        help="with --print-markers: each marker's side in px (default 600)",
    )
    video = c.add_argument_group("test videos")
    video.add_argument(
        "--seconds",
        type=float,
        default=10.0,
        metavar="S",
        help="with --record: how long the video is (default 10)",
    )
    video.add_argument(
        "--perspective",
        action="store_true",
        help="with --record: film through a tilted camera (800 x 600 px) and write its "
        "calibration beside the video",
    )
    video.add_argument(
        "--marker",
        type=int,
        default=None,
        metavar="ID",
        help="with --record: the UGV carries ArUco marker ID (default: the disc marking)",
    )
    jobs = c.add_argument_group("one-shot jobs (each writes its files and exits)")
    job = jobs.add_mutually_exclusive_group()
    job.add_argument(
        "--save-frame",
        type=Path,
        default=None,
        metavar="PATH",
        help="write the empty workspace (no UGV in view) to PATH (.png or .jpg) and exit; "
        "with --source, the source's first frame (rectified with --calibration)",
    )
    job.add_argument(
        "--calibrate",
        type=Path,
        default=None,
        metavar="SNAPSHOT",
        help="find the four corner markers (DICT_4X4_50 ids 46-49) in SNAPSHOT (an image "
        "from the camera) and write the calibration to --calibration FILE",
    )
    job.add_argument(
        "--print-markers",
        type=Path,
        default=None,
        metavar="DIR",
        help="write the four corner markers (and the UGV's disc marking) to DIR as PNGs, to print",
    )
    job.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="OUT.avi",
        help="write a test video of a UGV driving a circle at 0.2 m/s in the scene, with "
        "OUT.truth.json (and, with --perspective, OUT.calibration.json)",
    )
    c.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from camera_sim.process import CameraProcess, CameraSettings, main, save_empty_frame
    from shared.startup import freeze_startup_heap, given, invalid_settings

    if args.print_markers is not None:
        return print_markers(args.print_markers, args.marker_px)
    try:
        settings = CameraSettings(
            **given(
                args,
                server="server",
                ugv_truth="ugv_truth",
                scene="scene",
                workspace="workspace",
                scenario="scenario",
                scenario_epoch="scenario_epoch",
                seed="seed",
                clock_offset_s="clock_offset",
                fps="fps",
                source="source",
                calibration="calibration",
                loop="loop",
                capture_size="capture_size",
            )
        )
    except ValidationError as err:
        raise invalid_settings(err) from None
    if args.calibrate is not None:
        return calibrate(args, settings)
    if args.record is not None:
        return record(args, settings)
    if args.save_frame is not None:
        width, height = save_empty_frame(settings, args.save_frame)
        if settings.source is not None:
            what = "rectified" if settings.calibration is not None else "raw, for --calibrate"
            print(
                f"wrote {args.save_frame}: a frame of {settings.source} ({what}), "
                f"{width}x{height} px"
            )
            return 0
        source = settings.scenario or settings.workspace or f"scene {settings.scene}"
        print(f"wrote {args.save_frame}: the empty workspace of {source}, {width}x{height} px")
        return 0
    process = CameraProcess(settings)  # a bad scene, source or calibration fails here
    freeze_startup_heap()
    main(settings, process)
    return 0


def _write(path: Path, data: bytes | str) -> None:
    from shared.errors import UnreadableInput

    try:
        if isinstance(data, str):
            path.write_text(data, encoding="utf-8")
        else:
            path.write_bytes(data)
    except OSError as exc:
        raise UnreadableInput(f"{path}: cannot be written ({exc.strerror or exc})") from exc


def print_markers(folder: Path, side_px: int) -> int:
    import cv2

    from camera_sim.calibration import CORNER_NAMES, marker_sheet, ugv_disc_sheet
    from shared.errors import InvalidParameter, UnreadableInput
    from shared.markers import CORNER_MARKERS, DICTIONARY_NAME

    if not 60 <= side_px <= 4000:
        raise InvalidParameter(f"--marker-px {side_px}: from 60 to 4000 px")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UnreadableInput(f"{folder}: cannot be made ({exc.strerror or exc})") from exc
    for marker, name in zip(CORNER_MARKERS, CORNER_NAMES, strict=True):
        path = folder / f"marker-{marker}-{name}.png"
        ok, data = cv2.imencode(".png", marker_sheet(marker, side_px))
        if not ok:
            raise InvalidParameter(f"{path}: the marker could not be encoded")
        _write(path, data.tobytes())
        print(f"wrote {path}: {DICTIONARY_NAME} id {marker}, the {name} corner")
    path = folder / "ugv-disc.png"
    ok, data = cv2.imencode(".png", ugv_disc_sheet(side_px))
    if not ok:
        raise InvalidParameter(f"{path}: the marking could not be encoded")
    _write(path, data.tobytes())
    print(f"wrote {path}: the UGV's top marking (a disc 0.20 m across)")
    print(
        "print the markers with their black squares 14 cm a side, lay each flat at its "
        "corner (docs/camera.md)"
    )
    return 0


def calibrate(args: argparse.Namespace, settings: Any) -> int:
    from camera_sim.calibration import CORNER_NAMES, calibrate_from_markers
    from shared.errors import InvalidParameter
    from shared.files import read_input
    from shared.images import decode_image
    from shared.markers import CORNER_MARKERS

    out = settings.calibration
    if out is None:
        raise InvalidParameter("--calibrate needs --calibration FILE: where to write it")
    image = decode_image(read_input(args.calibrate, "an image"))
    cal = calibrate_from_markers(
        image,
        size_m=(args.size[0], args.size[1]),
        pixels=(args.pixels[0], args.pixels[1]),
        inset_m=args.marker_inset,
    )
    _write(out, cal.to_json())
    height, width = image.shape[:2]
    geo = cal.geometry
    print(
        f"wrote {out}: the 4 corner markers in {args.calibrate} ({width}x{height} px) -> a "
        f"{geo.width}x{geo.height} px workspace image, {geo.resolution_m * 100:.3g} cm a pixel"
    )
    for marker, name, point in zip(CORNER_MARKERS, CORNER_NAMES, cal.points, strict=True):
        (u, v), (x, y) = point.pixel, point.world
        print(f"  marker {marker} ({name}) at ({u:.1f}, {v:.1f}) px -> ({x:.3f}, {y:.3f}) m")
    least, most = cal.camera_px_per_pixel
    print(f"  the camera sees {least:.2f} to {most:.2f} of its px across a workspace px")
    if least < 1.0:
        print(
            "  warning: part of the workspace is seen coarser than the workspace image's "
            "pixels; use a larger --capture-size or smaller --pixels (docs/camera.md)"
        )
    return 0


def record(args: argparse.Namespace, settings: Any) -> int:
    from camera_sim.perspective import Perspective
    from camera_sim.process import load_scene
    from camera_sim.video import record as record_video

    scene = load_scene(settings)
    rec = record_video(
        args.record,
        scene,
        args.seconds,
        fps=settings.frame_rate,
        perspective=Perspective.tilted() if args.perspective else None,
        seed=settings.seed,
        marker=args.marker,
    )
    width, height = rec.size
    also = f", {rec.calibration}" if rec.calibration is not None else ""
    print(
        f"wrote {rec.video} ({rec.frames} frames, {width}x{height} px, {settings.frame_rate:g} "
        f"fps, scene {scene.name}), {rec.truth}{also}"
    )
    return 0
