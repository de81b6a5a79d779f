"""Live obstacles: what is new in every camera frame, tracked, and swept ahead in time.

The static map (:mod:`server.vision.obstacles`) comes from one image. This module keeps
the planner's free space up to date with what has changed since: a person walking
across, a door sliding shut, a box put down. It is a pure core: frames in, a
:class:`LiveView` out.

Per frame (:meth:`LiveObstacles.update`), in order:

1. **Difference.** The frame in gray against a gray background model; a pixel is
   *foreground* when it differs by more than ``diff_threshold`` gray levels. The UGVs'
   own discs (plus ``ugv_mask_margin_px``) are never foreground, so a UGV is never an
   obstacle, to itself or to the others (avoiding each other is the planner's business).
   A small opening removes isolated noisy pixels.
2. **Persistence.** Each pixel counts the frames in a row it has been foreground. A
   connected foreground blob is an obstacle only when at least ``min_blob_px`` of its
   pixels have been foreground ``persistence`` frames in a row; then the whole blob as
   it is now counts (hysteresis: persistent pixels anchor the blob, the current frame
   gives its extent, so a mover's leading edge is not lost to the persistence rule).
   One noisy frame can therefore never block a corridor.
3. **Tracks.** Blobs are matched to tracks by nearest centroid (the track's position
   predicted to this frame) within ``gate_m``; a track's velocity is the finite
   difference of its centroid between sightings, smoothed exponentially (0 until seen
   twice). Tracks unseen for ``max_track_age_s`` are dropped; until then an unseen
   track keeps blocking where its last blob would be now (``coast_unseen``), so a mover
   hidden for a moment (in front of a dark obstacle, say) is not forgotten.
4. **Sweep and grow.** Each blob blocks its own pixels and, for a track moving faster
   than ``min_sweep_speed_mps``, those pixels translated along its velocity for every
   time in ``[0, horizon_s]``: where it can be when the command being computed acts.
   The swept set is grown by ``robot_radius_m + margin_m`` with the same exact distance
   transform the static map uses (:func:`server.vision.obstacles.grow`).
5. **Background learning.** Pixels that are far from any foreground and from the UGVs
   follow the frame slowly (``background_rate`` per frame, an exponential average): it
   absorbs lighting drift and averages the background image's own noise away.
   Foreground pixels are never learned, except that, with ``absorb_after_s`` > 0, a
   pixel foreground that long in a row is copied into the background: a parked object
   then becomes part of the background and stops being a live obstacle (it is not added
   to the static map either; that is the caller's choice to make).

Pixels of the background image that a UGV covered (``background_ugvs``) are unknown:
they are never foreground, and are copied from the first frame that shows them
uncovered.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Self

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.vision.obstacles import Disc, ObstacleMap, grow

BoolGrid = npt.NDArray[np.bool_]
# Frames offered while views lag: enough in a row to confirm a mover (persistence) and
# measure its speed, few enough that a lagging re-solve is not made to lag more.
PENDING_FRAMES = 8
_MAX_SWEEP_COPIES = 64  # copies are then at most ~4 px apart: under 0.2 px of scallop


class LiveParams(BaseModel):
    """How camera frames become live configuration-space obstacles.

    ``diff_threshold`` (40 gray levels): the difference of two noisy JPEG frames has a
    gray-level spread of about 3 levels at the reference noise (sigma 3, single pixels
    reach ~15) and about 8 at sigma 8, while the obstacles and movers the camera shows
    are 90+ levels darker than the floor: 40 is over 5 sigma of noise at sigma 8 and
    under half the contrast of anything that should count.

    ``hold_threshold`` (20 gray levels): a pixel that was foreground in the last frame
    stays foreground while it differs by more than this (hysteresis in time). The rim
    of a still obstacle, half-covered pixels that differ by about the threshold, would
    otherwise flicker in and out with the noise and change the free space, and so
    force a new plan, in every frame. Noise does not hold: a pixel over the threshold
    by chance is back under 20 in the next frame all but ~1 % of the time at sigma 8.
    Equal to ``diff_threshold``: no hysteresis.

    ``persistence`` (3 frames, 0.2 s at 15 fps): frames in a row a pixel must be
    foreground before it counts, so that one noisy frame cannot block a corridor. It
    adds ``persistence - 1`` frames to the detection latency of a new obstacle; 1 turns
    the rule off. A mover is still seen if it covers a pixel that long, that is if its
    length along its motion exceeds ``persistence`` frames of travel (0.36 m at 15 fps:
    up to 1.8 m/s).

    ``opening_px`` (3): side of the square opening applied to the foreground, which
    removes isolated noisy pixels and 1-2 px slivers (a JPEG ringing edge); obstacles
    thinner than this (under 4 cm) are not seen. 1 or less: no opening.

    ``min_blob_px`` (12): persistent pixels a blob needs to count; smaller specks are
    noise. 12 px is a 4 cm disc.

    ``ugv_mask_margin_px`` (4): added to each UGV disc's radius when masking, for the
    marking's blur and the pose estimate's error.

    ``robot_radius_m`` (0.10) and ``margin_m`` (0.03): as in
    :class:`~server.vision.obstacles.ObstacleParams`: live obstacles grow by the same
    amount as static ones.

    ``gate_m`` (0.25): the farthest a blob's centroid may lie from a track's predicted
    position to continue it; at 15 fps a person walking at 1.5 m/s moves 0.1 m a
    frame, and a blob's centroid jumps when it enters the image or a mask.

    ``velocity_smoothing`` (0.3): weight of the newest finite difference in the velocity
    estimate (an exponential average; 1 = no smoothing). One pixel of centroid noise is
    0.19 m/s in one frame's difference, and 0.3 reduces the spread about 2.4 times while
    following a change of speed within ~7 frames.

    ``max_speed_mps`` (2.0): velocity estimates are clamped to this speed, so that a
    blob that splits or merges cannot sweep the whole workspace.

    ``min_sweep_speed_mps`` (0.05): tracks slower than this are still: not swept (the
    centroid of a still blob wobbles by ~0.02 m/s).

    ``max_track_age_s`` (0.5): a track unseen this long is dropped.

    ``coast_unseen`` (True): an unseen track (younger than ``max_track_age_s``) still
    blocks its last blob, moved to where its velocity takes it by now, and swept.

    ``max_blobs`` (32): at most this many blobs, the largest, count in a frame; the
    rest are ignored. A frame that falls apart into more is noise or a lighting change,
    not a crowd, and tracking them all would cost tens of ms.

    ``background_rate`` (0.02 per frame, a ~3 s time constant at 15 fps): how fast
    background pixels that are far (3 px) from any foreground follow the frame. 0: the
    background image is kept as given.

    ``absorb_after_s`` (0 = never): a pixel foreground this long in a row is copied
    into the background, so that a parked object stops being a live obstacle. Off by
    default: a parked object stays an obstacle until it leaves.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    diff_threshold: float = Field(40.0, gt=0.0, le=255.0)
    hold_threshold: float = Field(20.0, gt=0.0, le=255.0)
    persistence: int = Field(3, ge=1, le=250)
    opening_px: int = Field(3, ge=0, le=15)
    min_blob_px: int = Field(12, ge=1)
    ugv_mask_margin_px: float = Field(4.0, ge=0.0)
    robot_radius_m: float = Field(0.10, ge=0.0)
    margin_m: float = Field(0.03, ge=0.0)
    gate_m: float = Field(0.25, gt=0.0)
    velocity_smoothing: float = Field(0.3, gt=0.0, le=1.0)
    max_speed_mps: float = Field(2.0, gt=0.0)
    min_sweep_speed_mps: float = Field(0.05, ge=0.0)
    max_track_age_s: float = Field(0.5, ge=0.0)
    coast_unseen: bool = True
    max_blobs: int = Field(32, ge=1)
    background_rate: float = Field(0.02, ge=0.0, le=1.0)
    absorb_after_s: float = Field(0.0, ge=0.0)

    @model_validator(mode="after")
    def _hold_below_threshold(self) -> Self:
        if self.hold_threshold > self.diff_threshold:
            raise ValueError("hold_threshold must not exceed diff_threshold")
        return self


@dataclass(frozen=True)
class Track:
    """One moving or new obstacle blob, tracked across frames (world frame)."""

    id: int
    x: float  # centroid, meters
    y: float
    vx: float  # velocity, m/s: the centroid's finite differences, smoothed
    vy: float
    radius_m: float  # the largest distance from the centroid to a blob pixel
    seen_t: float  # t_capture of the last frame it was seen in

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.vx, self.vy)


@dataclass(frozen=True)
class LiveView:
    """What :meth:`LiveObstacles.update` sees in one frame (pixel grids, camera size).

    ``obstacles``: the new physical obstacles seen now. ``blocked``: the
    configuration-space cells they block (each grown by robot radius plus margin, each
    moving track also swept along its velocity over the horizon). ``free``: the static
    free space less ``blocked``, what the planner should use now. ``changed``: whether
    ``free`` differs from the previous update's (the first update compares with the
    static free space).
    """

    obstacles: BoolGrid
    blocked: BoolGrid
    free: BoolGrid
    tracks: tuple[Track, ...]
    changed: bool


@dataclass
class _TrackState:
    id: int
    row: float  # centroid, pixels
    col: float
    vrow: float  # pixels per second
    vcol: float
    radius_px: float
    seen_t: float
    sightings: int
    mask: BoolGrid  # the last blob, in its bounding box...
    top: int  # ...whose top-left pixel is (top, left)
    left: int


def _paint(canvas: BoolGrid, mask: BoolGrid, top: int, left: int) -> None:
    """OR ``mask`` into ``canvas`` with its top-left pixel at (top, left), clipped."""
    h, w = canvas.shape
    mh, mw = mask.shape
    r0, c0 = max(top, 0), max(left, 0)
    r1, c1 = min(top + mh, h), min(left + mw, w)
    if r1 <= r0 or c1 <= c0:
        return
    canvas[r0:r1, c0:c1] |= mask[r0 - top : r1 - top, c0 - left : c1 - left]


class LiveObstacles:
    """Live obstacles from a stream of frames of one workspace.

    Call :meth:`update` with every frame, in capture order; each call returns the
    :class:`LiveView` for that frame, which :attr:`last` also holds. Or :meth:`offer`
    every frame and ask for :meth:`newest_view` when a view is wanted: a frame whose
    view is not wanted must still be observed, since persistence and velocities count
    frames in a row (a model fed every tenth frame would confirm no mover at all).
    """

    def __init__(
        self,
        background: npt.NDArray[np.uint8],
        static: ObstacleMap,
        params: LiveParams | None = None,
        *,
        background_ugvs: Sequence[Disc] = (),
    ) -> None:
        """``background``: the empty workspace (BGR or gray uint8, the camera's size),
        such as the uploaded image or the first frame; ``static``: its obstacle map;
        ``background_ugvs``: where UGVs stand in ``background`` (their pixels are
        unknown until a frame shows them uncovered)."""
        self.params = params or LiveParams()
        self.static = static
        geo = static.geometry
        self._shape = (geo.height, geo.width)
        self._res = geo.resolution_m
        self._bg = self._gray(background).astype(np.float32)
        self._grow_px = (self.params.robot_radius_m + self.params.margin_m) / self._res
        self._count = np.zeros(self._shape, np.uint8)  # frames in a row foreground
        self._fg = np.zeros(self._shape, np.uint8)  # the last frame's foreground, 0/1
        self._since: npt.NDArray[np.float64] | None = None  # last time not foreground
        self._unknown: BoolGrid | None = None
        if background_ugvs:
            self._unknown = self._ugv_mask(background_ugvs)
        self._tracks: list[_TrackState] = []
        self._next_id = 1
        self._last: LiveView | None = None
        self._blobs_seen: list[tuple[tuple[float, float, float], BoolGrid, int, int]] = []
        self._seen_t: float | None = None  # the capture time of the frame observed last
        # Frames offered and not yet observed (see offer), and the newest offered.
        self._pending: deque[tuple[npt.NDArray[np.uint8], float, tuple[Disc, ...]]] = deque(
            maxlen=PENDING_FRAMES
        )
        self._offered_t: float | None = None
        k = self.params.opening_px
        self._open = np.ones((k, k), np.uint8) if k > 1 else None
        self._near = np.ones((7, 7), np.uint8)  # "far from foreground": 3 px

    @property
    def last(self) -> LiveView | None:
        """The view of the latest update (None before the first)."""
        return self._last

    def _gray(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        if image.shape[:2] != self._shape:
            raise ValueError(f"image {image.shape[:2]} is not the camera's {self._shape}")
        if image.ndim == 3:
            return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), np.uint8)
        return image

    def _ugv_mask(self, ugvs: Sequence[Disc]) -> BoolGrid:
        """True inside every UGV disc, grown by the margin."""
        out = np.zeros(self._shape, bool)
        h, w = self._shape
        for d in ugvs:
            r = d.radius_px + self.params.ugv_mask_margin_px
            r0, r1 = max(math.floor(d.row - r), 0), min(math.ceil(d.row + r) + 1, h)
            c0, c1 = max(math.floor(d.col - r), 0), min(math.ceil(d.col + r) + 1, w)
            if r1 <= r0 or c1 <= c0:
                continue
            rows, cols = np.ogrid[r0:r1, c0:c1]
            out[r0:r1, c0:c1] |= (rows - d.row) ** 2 + (cols - d.col) ** 2 <= r * r
        return out

    def update(
        self,
        image: npt.NDArray[np.uint8],
        t_capture: float,
        ugvs: Sequence[Disc],
        horizon_s: float,
    ) -> LiveView:
        """The live view of one frame.

        ``image``: the decoded camera frame (BGR or gray); ``t_capture``: when it was
        captured (seconds, rising from frame to frame); ``ugvs``: where the UGVs are in
        it (pixel discs: their footprint is masked); ``horizon_s``: how far ahead to
        sweep moving obstacles along their velocity (camera latency, command delay and
        a frame).
        """
        if horizon_s < 0:
            raise ValueError(f"horizon_s must be >= 0, got {horizon_s}")
        self._observe(image, t_capture, ugvs)
        return self._view(horizon_s)

    # -- one model for a fleet's Navigators: one camera, one frame, one observation ---
    def offer(self, image: npt.NDArray[np.uint8], t_capture: float, ugvs: Sequence[Disc]) -> None:
        """A frame for :meth:`newest_view`, from the frame loop. Each Navigator of a
        fleet offers every frame; the first offer of a capture time counts. The newest
        :data:`PENDING_FRAMES` wait, so that a model whose views lag (its re-solves are
        slow) still observes frames in a row."""
        if self._offered_t is not None and t_capture <= self._offered_t:
            return
        self._offered_t = t_capture
        self._pending.append((image, t_capture, tuple(ugvs)))

    def newest_view(self, horizon_s: float) -> LiveView | None:
        """The view of the newest frame offered, swept ``horizon_s`` ahead, once every
        frame offered before it is observed, in order (None: none offered yet). A
        fleet's re-solves, each with its own horizon, share the work of observing (each
        frame once) instead of each repeating it. Not thread-safe, and holds no lock:
        the shell runs every offer and view on its one world worker."""
        if horizon_s < 0:
            raise ValueError(f"horizon_s must be >= 0, got {horizon_s}")
        if self._pending:
            *older, newest = self._pending
            self._pending.clear()
            for frame in older:
                self._observe(*frame)
            self._observe(*newest)
        if self._seen_t is None:
            return None
        return self._view(horizon_s)

    def _view(self, horizon_s: float) -> LiveView:
        """4. Sweep and grow, for the frame observed last."""
        assert self._seen_t is not None
        p, t_capture = self.params, self._seen_t
        obstacles = np.zeros(self._shape, bool)
        for _, mask, top, left in self._blobs_seen:
            _paint(obstacles, mask, top, left)
        blocked = np.zeros(self._shape, bool)
        for tr in self._tracks:
            if tr.seen_t == t_capture or p.coast_unseen:
                self._block(blocked, tr, t_capture, horizon_s)
        free = self.static.free & ~blocked
        previous = self.static.free if self._last is None else self._last.free
        view = LiveView(
            obstacles=obstacles,
            blocked=blocked,
            free=free,
            tracks=tuple(self._public(tr) for tr in self._tracks),
            changed=not np.array_equal(free, previous),
        )
        self._last = view
        return view

    def _observe(
        self, image: npt.NDArray[np.uint8], t_capture: float, ugvs: Sequence[Disc]
    ) -> None:
        p = self.params
        gray = self._gray(image)
        gray_f = gray.astype(np.float32)
        ugv = self._ugv_mask(ugvs) if ugvs else None

        # 1. Difference against the background, masked and opened.
        if self._unknown is not None:
            seen = self._unknown.copy() if ugv is None else self._unknown & ~ugv
            self._bg[seen] = gray_f[seen]
            self._unknown &= ~seen
            if not self._unknown.any():
                self._unknown = None
        diff = cv2.absdiff(gray_f, self._bg)
        fg_raw = (diff > p.diff_threshold).view(np.uint8)
        if p.hold_threshold < p.diff_threshold:  # hysteresis in time: see LiveParams
            fg_raw |= (diff > p.hold_threshold).view(np.uint8) & self._fg
        if ugv is not None:
            fg_raw[ugv] = 0
        if self._unknown is not None:
            fg_raw[self._unknown] = 0
        fg = fg_raw
        if self._open is not None:
            fg = np.asarray(cv2.morphologyEx(fg_raw, cv2.MORPH_OPEN, self._open), np.uint8)

        self._fg = fg_raw
        # 2. Persistence: frames in a row each pixel has been foreground.
        self._count = np.asarray(cv2.multiply(cv2.add(self._count, fg), fg), np.uint8)
        persistent = self._count >= p.persistence

        # 5 (first, on this frame's foreground). Background learning and absorption.
        self._learn(gray_f, fg_raw, fg, ugv, t_capture)

        # 3. Confirmed blobs and their tracks.
        blobs = self._blobs(fg, persistent)
        self._associate(blobs, t_capture)
        self._tracks = [tr for tr in self._tracks if t_capture - tr.seen_t <= p.max_track_age_s]
        self._blobs_seen, self._seen_t = blobs, t_capture

    def _learn(
        self,
        gray_f: npt.NDArray[np.float32],
        fg_raw: npt.NDArray[np.uint8],
        fg: npt.NDArray[np.uint8],
        ugv: BoolGrid | None,
        t: float,
    ) -> None:
        p = self.params
        if p.background_rate > 0:
            keep = cv2.dilate(fg_raw, self._near)
            if ugv is not None:
                keep[ugv] = 1
            if self._unknown is not None:
                keep[self._unknown] = 1
            learn = (keep == 0).view(np.uint8)
            cv2.accumulateWeighted(gray_f, self._bg, p.background_rate, mask=learn)
        if p.absorb_after_s > 0:
            if self._since is None:
                self._since = np.full(self._shape, t, np.float64)
            np.copyto(self._since, t, where=fg == 0)
            absorb = (fg != 0) & (t - self._since >= p.absorb_after_s)
            if absorb.any():
                self._bg[absorb] = gray_f[absorb]
                self._count[absorb] = 0
                self._since[absorb] = t

    def _blobs(
        self, fg: npt.NDArray[np.uint8], persistent: BoolGrid
    ) -> list[tuple[tuple[float, float, float], BoolGrid, int, int]]:
        """The confirmed blobs: ((row, col, radius_px), mask in its box, top, left)."""
        p = self.params
        if np.count_nonzero(persistent) < p.min_blob_px:
            return []
        # Label only the bounding box of the foreground: the opening leaves little
        # besides the blobs, and labelling with statistics costs by the area.
        rows = np.flatnonzero(fg.any(axis=1))
        cols = np.flatnonzero(fg.any(axis=0))
        r0, c0 = int(rows[0]), int(cols[0])
        r1, c1 = int(rows[-1]) + 1, int(cols[-1]) + 1
        count, labels, stats, centroids = cv2.connectedComponentsWithStats(
            fg[r0:r1, c0:c1], connectivity=8
        )
        anchored = np.bincount(labels[persistent[r0:r1, c0:c1]], minlength=count)
        anchored[0] = 0  # the background label
        confirmed = np.flatnonzero(anchored >= p.min_blob_px)
        if confirmed.size > p.max_blobs:  # keep the largest
            areas = stats[confirmed, cv2.CC_STAT_AREA]
            confirmed = confirmed[np.argsort(-areas, kind="stable")[: p.max_blobs]]
        out = []
        for i in confirmed:
            left, top, w, h = (int(v) for v in stats[i, :4])
            mask = labels[top : top + h, left : left + w] == i
            col, row = float(centroids[i, 0]) + c0, float(centroids[i, 1]) + r0
            rr, cc = np.nonzero(mask)
            top, left = top + r0, left + c0
            radius = float(np.sqrt(((rr + top - row) ** 2 + (cc + left - col) ** 2).max()))
            out.append(((row, col, radius), mask, top, left))
        return out

    def _associate(
        self,
        blobs: list[tuple[tuple[float, float, float], BoolGrid, int, int]],
        t: float,
    ) -> None:
        """Greedy nearest-centroid matching of blobs to tracks, then the updates."""
        p = self.params
        gate_px = p.gate_m / self._res
        pairs = []
        for j, ((row, col, _), _, _, _) in enumerate(blobs):
            for k, tr in enumerate(self._tracks):
                dt = t - tr.seen_t
                d = math.hypot(row - tr.row - tr.vrow * dt, col - tr.col - tr.vcol * dt)
                if d <= gate_px:
                    pairs.append((d, j, k))
        pairs.sort()
        used_blobs: set[int] = set()
        used_tracks: set[int] = set()
        max_px = p.max_speed_mps / self._res
        for _, j, k in pairs:
            if j in used_blobs or k in used_tracks:
                continue
            used_blobs.add(j)
            used_tracks.add(k)
            (row, col, radius), mask, top, left = blobs[j]
            tr = self._tracks[k]
            dt = t - tr.seen_t
            if dt > 0:
                vr, vc = (row - tr.row) / dt, (col - tr.col) / dt
                a = 1.0 if tr.sightings == 1 else p.velocity_smoothing
                tr.vrow += a * (vr - tr.vrow)
                tr.vcol += a * (vc - tr.vcol)
                speed = math.hypot(tr.vrow, tr.vcol)
                if speed > max_px:
                    tr.vrow *= max_px / speed
                    tr.vcol *= max_px / speed
                tr.sightings += 1
            tr.row, tr.col, tr.radius_px, tr.seen_t = row, col, radius, t
            tr.mask, tr.top, tr.left = mask, top, left
        for j, ((row, col, radius), mask, top, left) in enumerate(blobs):
            if j in used_blobs:
                continue
            self._tracks.append(
                _TrackState(self._next_id, row, col, 0.0, 0.0, radius, t, 1, mask, top, left)
            )
            self._next_id += 1

    def _block(self, blocked: BoolGrid, tr: _TrackState, t: float, horizon_s: float) -> None:
        """Mark in ``blocked`` the cells the track's blob blocks over ``[t, t + horizon_s]``.

        The blob is moved where its velocity takes it in that time (from its last
        sighting: a coasting track is first moved to where it would be now), and the
        union of its copies grown by robot radius plus margin with :func:`grow`'s exact
        distance transform, in a box around them only.
        """
        p = self.params
        speed_px = math.hypot(tr.vrow, tr.vcol)
        still = speed_px * self._res < p.min_sweep_speed_mps
        vr, vc = (0.0, 0.0) if still else (tr.vrow, tr.vcol)
        age = t - tr.seen_t
        n = 0 if still else min(math.ceil(speed_px * horizon_s), _MAX_SWEEP_COPIES)
        times = [age + horizon_s * i / n for i in range(n + 1)] if n else [age]
        shifts = sorted({(round(vr * s), round(vc * s)) for s in times})
        dr = [d[0] for d in shifts]
        dc = [d[1] for d in shifts]
        pad = math.ceil(self._grow_px) + 1
        mh, mw = tr.mask.shape
        top = tr.top + min(dr) - pad
        left = tr.left + min(dc) - pad
        canvas = np.zeros(
            (mh + max(dr) - min(dr) + 2 * pad, mw + max(dc) - min(dc) + 2 * pad), bool
        )
        r0, c0 = shifts[0]
        _paint(canvas, tr.mask, tr.top + r0 - top, tr.left + c0 - left)
        if len(shifts) > 1:
            # Every copy in one dilation: a kernel point at anchor - d shifts by +d.
            a_r = max(abs(r - r0) for r in dr)
            a_c = max(abs(c - c0) for c in dc)
            kernel = np.zeros((2 * a_r + 1, 2 * a_c + 1), np.uint8)
            for sr, sc in shifts:
                kernel[a_r - (sr - r0), a_c - (sc - c0)] = 1
            moved = cv2.dilate(canvas.view(np.uint8), kernel, anchor=(a_c, a_r))
            canvas = np.asarray(moved, np.uint8).view(bool)
        near = ~grow(canvas, self._grow_px, border_is_wall=False)
        _paint(blocked, near, top, left)

    def _public(self, tr: _TrackState) -> Track:
        x, y = self.static.geometry.pixel_to_world(tr.row, tr.col)
        return Track(
            id=tr.id,
            x=x,
            y=y,
            vx=tr.vcol * self._res,
            vy=-tr.vrow * self._res,
            radius_m=tr.radius_px * self._res,
            seen_t=tr.seen_t,
        )
