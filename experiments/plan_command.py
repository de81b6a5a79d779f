"""``ispace plan``: solve the harmonic field of a map and check its guidance.

    ispace plan [MAP] [--goal ROW,COL | --goal-xy X,Y] [--starts all | R,C;R,C;...]
                [--repeat N] [--save FIELD.npz] [--json] [--workspace-size 4.0x3.0]

Without MAP it plans on a built-in example workspace (the camera's rendering of the
``several-boxes`` scene, which is why this command lives in ``experiments``, above
both the server and the camera). ``--goal`` is a grid cell, the only unit a ``.map``
file has; ``--goal-xy`` is in meters, for workspace images.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from experiments.arguments import writable_path
from shared.errors import InvalidParameter, StartOccupied, StartOutOfBounds, UnreadableInput

# The solver (SciPy, numba), the vision (OpenCV) and the example scene are imported where
# they are used: ``ispace plan --help`` loads none of them.
if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    from server.maps import LoadedMap
    from server.planning.hpf import HarmonicField

MAX_LISTED = 20


def register(sub: Any) -> None:
    p = sub.add_parser(
        "plan",
        help="solve the harmonic potential field of a map and check its guidance",
        description="Solve eq. (5) on a Moving AI .map file or a workspace image (PNG/JPEG), "
        "then follow the delta-L = 1 guidance from the requested starts.",
    )
    p.add_argument(
        "map",
        nargs="?",
        type=Path,
        help="a .map file or a workspace image (default: a built-in example workspace)",
    )
    goal = p.add_mutually_exclusive_group()
    goal.add_argument(
        "--goal",
        type=parse_cell,
        metavar="ROW,COL",
        help="goal as a grid cell: row and column, from the top left (required with a .map "
        "file; default for the example: the scene's goal)",
    )
    goal.add_argument(
        "--goal-xy",
        type=parse_xy,
        metavar="X,Y",
        help="goal in meters, x right and y up from the bottom left, as every other command "
        "takes it (workspace images and the example only: a .map file has no meters)",
    )
    p.add_argument(
        "--starts",
        default="all",
        help="'all' free cells connected to the goal, or a list 'R,C;R,C;...' (default: all)",
    )
    p.add_argument(
        "--repeat", type=int, default=1, help="time the solve N times, report the median"
    )
    p.add_argument(
        "--save", type=writable_path, help="write free, goal and log_u to this .npz file"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--workspace-size",
        type=parse_size,
        default=(4.0, 3.0),
        metavar="XxY",
        help="workspace image extent in meters (default 4.0x3.0)",
    )
    p.set_defaults(run=run)


def parse_cell(text: str) -> tuple[int, int]:
    parts = text.replace(" ", "").split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected ROW,COL, got {text!r}")
    try:
        return int(parts[0]), int(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers ROW,COL, got {text!r}") from None


def parse_xy(text: str) -> tuple[float, float]:
    parts = text.replace(" ", "").split(",")
    try:
        x, y = (float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected meters X,Y, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"expected finite meters X,Y, got {text!r}")
    return x, y


def parse_size(text: str) -> tuple[float, float]:
    parts = text.lower().split("x")
    try:
        x, y = (float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a size like 4.0x3.0, got {text!r}") from None
    if not (x > 0 and y > 0):
        raise argparse.ArgumentTypeError(f"sizes must be positive, got {text!r}")
    return x, y


def parse_starts(text: str) -> list[tuple[int, int]] | None:
    """``None`` for 'all', else the list of cells; InvalidParameter when malformed."""
    if text.strip().lower() == "all":
        return None
    cells = []
    for item in filter(None, (s.strip() for s in text.split(";"))):
        try:
            cells.append(parse_cell(item))
        except argparse.ArgumentTypeError as err:
            raise InvalidParameter(f"--starts: {err} (use 'all' or 'R,C;R,C;...')") from None
    if not cells:
        raise InvalidParameter("--starts is empty (use 'all' or 'R,C;R,C;...')")
    return cells


@dataclass(frozen=True)
class Timing:
    prepare_ms: float
    goal_ms: float

    @property
    def total_ms(self) -> float:
        return self.prepare_ms + self.goal_ms


def solve_timed(
    free: npt.NDArray[np.bool_], goal: tuple[int, int], repeat: int
) -> tuple[HarmonicField, Timing]:
    """Solve ``repeat`` times from scratch; the medians of map preparation and goal solve.

    A tiny solve first loads SuperLU and warms its code, so the first timing is fair.
    """
    import numpy as np

    from server.planning.hpf import LaplaceMap

    LaplaceMap(np.ones((3, 3), dtype=bool)).field((1, 1))
    prepare, per_goal = [], []
    field = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        laplace = LaplaceMap(free)
        t1 = time.perf_counter()
        field = laplace.field(goal)
        t2 = time.perf_counter()
        prepare.append(t1 - t0)
        per_goal.append(t2 - t1)
    assert field is not None
    return field, Timing(1e3 * statistics.median(prepare), 1e3 * statistics.median(per_goal))


def run(args: argparse.Namespace) -> int:
    from camera_sim.camera import render
    from camera_sim.scenes import several_boxes
    from server.maps import image_map, load_map
    from server.planning.goal_check import map_cell

    if args.repeat < 1:
        raise InvalidParameter(f"--repeat must be at least 1, got {args.repeat}")
    starts = parse_starts(args.starts)
    example_start = None
    if args.map is None:
        scene = several_boxes()
        loaded = image_map(render(scene), scene.geometry.size_m)
        source = f"built-in example '{scene.name}'"
        geo = scene.geometry
        goal = args.goal or geo.cell_of(*geo.world_to_pixel(*scene.goal_xy))
        example_start = geo.cell_of(*geo.world_to_pixel(*scene.start_xy))
    else:
        loaded = load_map(args.map, args.workspace_size)
        source = str(args.map)
        if args.goal is None and args.goal_xy is None:
            raise InvalidParameter(
                "--goal ROW,COL (or, for a workspace image, --goal-xy X,Y) is required with a MAP"
            )
        goal = args.goal
    if args.goal_xy is not None:
        if loaded.geometry is None:
            raise InvalidParameter(
                "--goal-xy is in meters, and a .map file has none: give --goal ROW,COL"
            )
        goal = map_cell(loaded.geometry, args.goal_xy, "goal")

    field, timing = solve_timed(loaded.free, goal, args.repeat)
    start_cells = _start_cells(field, starts)
    t0 = time.perf_counter()
    outcomes = field.outcomes(start_cells["connected"])
    trace_ms = 1e3 * (time.perf_counter() - t0)

    failures = [
        {"start": [int(r), int(c)], "outcome": o}
        for (r, c), o in zip(start_cells["connected"], outcomes, strict=True)
        if o != "reached"
    ]
    n_conn = len(outcomes)
    reach_log = field.log_u[field.reachable]
    report: dict[str, Any] = {
        "map": source,
        "kind": loaded.kind,
        "shape": list(field.shape),
        "goal": list(field.goal),
        "free_cells": int(loaded.free.sum()),
        "reachable_cells": int(field.reachable.sum()),
        "solve_ms": round(timing.total_ms, 3),
        "prepare_ms": round(timing.prepare_ms, 3),
        "goal_solve_ms": round(timing.goal_ms, 3),
        "repeat": args.repeat,
        "scale_levels": field.levels,
        "log_u_min": float(reach_log.min()),
        "starts_checked": n_conn,
        "guidance_success": (n_conn - len(failures)) / n_conn if n_conn else 1.0,
        "failure_count": len(failures),
        "failures": failures[:MAX_LISTED],
        "unreachable_count": len(start_cells["unreachable"]),
        "unreachable_starts": [
            [int(r), int(c)] for r, c in start_cells["unreachable"][:MAX_LISTED]
        ],
        "trace_ms": round(trace_ms, 3),
    }
    if loaded.geometry is not None:
        report["resolution_m"] = loaded.geometry.resolution_m
    if args.save is not None:
        _save(args.save, field)
        report["saved"] = str(args.save)
    if args.json:
        print(json.dumps(report))
    else:
        print(_human(report, field, loaded, example_start))
    return 0


def _start_cells(
    field: HarmonicField, starts: list[tuple[int, int]] | None
) -> dict[str, npt.NDArray[np.int64]]:
    import numpy as np

    if starts is None:
        connected = np.argwhere(field.reachable)
        unreachable = np.argwhere(field.free & ~field.reachable)
        return {"connected": connected, "unreachable": unreachable}
    h, w = field.shape
    for r, c in starts:
        if not (0 <= r < h and 0 <= c < w):
            raise StartOutOfBounds(f"start ({r}, {c}) is outside the {h}x{w} map")
        if not field.free[r, c]:
            raise StartOccupied(f"start ({r}, {c}) is on a blocked cell")
    arr = np.array(starts, dtype=np.int64).reshape(-1, 2)
    ok = field.reachable[arr[:, 0], arr[:, 1]]
    return {"connected": arr[ok], "unreachable": arr[~ok]}


def _save(path: Path, field: HarmonicField) -> None:
    import numpy as np

    try:
        with path.open("wb") as fh:
            np.savez_compressed(fh, free=field.free, goal=np.array(field.goal), log_u=field.log_u)
    except OSError as exc:
        raise UnreadableInput(f"{path}: cannot be written ({exc.strerror or exc})") from exc


def _human(
    report: dict[str, Any], field: HarmonicField, loaded: LoadedMap, start: tuple[int, int] | None
) -> str:
    import numpy as np

    h, w = report["shape"]
    gr, gc = report["goal"]
    lines = [f"map       {report['map']}: {w}x{h} cells ({report['kind']})"]
    if loaded.obstacles is not None:
        lines.append(
            f"vision    {int(loaded.obstacles.edges.sum())} edge pixels, "
            f"{100 * loaded.obstacles.obstacle_fraction:.1f} % obstacles, "
            f"grown by {loaded.obstacles.grow_px:.1f} px"
        )
    lines.append(
        f"free      {report['free_cells']} cells, {report['reachable_cells']} connected to the goal"
    )
    goal_line = f"goal      cell ({gr}, {gc})"
    if loaded.geometry is not None:
        x, y = loaded.geometry.pixel_to_world(gr, gc)
        goal_line += f" = ({x:.2f}, {y:.2f}) m"
    lines.append(goal_line)
    lines.append(
        f"solve     {report['solve_ms']:.1f} ms (median of {report['repeat']}): factorize the map "
        f"{report['prepare_ms']:.1f} ms, then {report['goal_solve_ms']:.1f} ms per goal; "
        f"{report['scale_levels']} scale level(s); u falls to e^{report['log_u_min']:.1f}"
    )
    lines.append(
        f"guidance  {100 * report['guidance_success']:.2f} % of {report['starts_checked']} starts "
        f"reach the goal along the delta-L = 1 streamline ({report['trace_ms']:.0f} ms)"
    )
    for f in report["failures"][:5]:
        lines.append(f"  failed  from {tuple(f['start'])}: {f['outcome']}")
    if report["unreachable_count"]:
        lines.append(
            f"unreachable  {report['unreachable_count']} free cells are walled off from the goal "
            f"(guidance 0 there), e.g. {tuple(report['unreachable_starts'][0])}"
        )
    if start is not None:
        line = field.streamline(*start)
        length = float(np.sum(np.hypot(*np.diff(line.path, axis=0).T)))
        if loaded.geometry is not None:
            length_txt = f"{length * loaded.geometry.resolution_m:.2f} m"
        else:
            length_txt = f"{length:.0f} px"
        lines.append(
            f"path      from {start}: {line.outcome}, {len(line.path)} points, {length_txt}"
        )
    if "saved" in report:
        lines.append(f"saved     {report['saved']}")
    return "\n".join(lines)
