"""Live obstacles on real rendered camera frames (noise, blur, JPEG round trip)."""

import dataclasses
import math
from typing import Any

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from camera_sim.camera import Camera, CameraParams
from camera_sim.scenes import Pose, Scene, scene_from_scenario
from server.vision.edges import detect_edges
from server.vision.live import PENDING_FRAMES, LiveObstacles, LiveParams, LiveView
from server.vision.obstacles import Disc, ObstacleMap, build_obstacle_map
from shared.scenario import parse_scenario

FPS = 15.0
UGV_R_PX = 0.10 / 0.0125


def scenario(*movers: dict[str, Any]) -> Scene:
    return scene_from_scenario(
        parse_scenario(
            {
                "name": "live",
                "obstacles": [{"box": [2.0, 1.5, 0.4, 0.6]}, {"disc": [1.0, 2.4, 0.2]}],
                "movers": list(movers),
                "ugvs": [{"id": "ugv1", "start": [0.3, 0.3, 0], "goal": [3.7, 2.0]}],
            }
        )
    )


def jpeg(image: np.ndarray) -> np.ndarray:
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    return cv2.imdecode(data, cv2.IMREAD_COLOR)


class Rig:
    """A scene's camera, its empty background (no movers, no UGV) and static map."""

    def __init__(self, scene: Scene, seed: int = 1, noise_sigma: float = 3.0) -> None:
        self.scene = scene
        self.geo = scene.geometry
        still = dataclasses.replace(scene, movers=())
        self.background = jpeg(Camera(still, seed=seed + 100).frame(None))
        self.static: ObstacleMap = build_obstacle_map(detect_edges(self.background), self.geo)
        self.camera = Camera(scene, seed=seed)

    def live(self, params: LiveParams | None = None, **kw: Any) -> LiveObstacles:
        return LiveObstacles(self.background, self.static, params, **kw)

    def frame(self, t: float, pose: Pose | None = None) -> np.ndarray:
        return jpeg(self.camera.frame(pose, t))

    def disc(self, pose: Pose) -> Disc:
        row, col = self.geo.world_to_pixel(pose[0], pose[1])
        return Disc(row, col, UGV_R_PX)

    def cell(self, x: float, y: float) -> tuple[int, int]:
        return self.geo.cell_of(*self.geo.world_to_pixel(x, y))


STANDING = {"disc": 0.15, "path": [[0, 3.0, 2.3]]}
CROSSING = {"disc": 0.15, "path": [[0, 0.4, 0.7], [6, 3.4, 0.7]]}  # 0.5 m/s along +x


def test_params_are_frozen_and_strict() -> None:
    p = LiveParams()
    with pytest.raises(ValidationError):
        LiveParams(bogus=1)  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        p.persistence = 5  # type: ignore[misc]
    with pytest.raises(ValidationError):
        LiveParams(persistence=0)


@pytest.mark.parametrize("persistence", [1, 3, 5])
def test_new_obstacle_is_blocked_after_persistence_frames_and_not_before(persistence: int) -> None:
    rig = Rig(scenario(STANDING))
    live = rig.live(LiveParams(persistence=persistence))
    centre = rig.cell(3.0, 2.3)
    later_changes = 0
    for k in range(1, persistence + 31):
        view = live.update(rig.frame(k / FPS), k / FPS, [], 0.3)
        if k < persistence:
            assert not view.blocked.any() and not view.obstacles.any(), k
            assert not view.changed
        else:
            assert view.blocked[centre] and not view.free[centre]
            if k == persistence:
                assert view.changed
            else:
                later_changes += view.changed
    # The rim of a still obstacle holds (hysteresis): the free space seldom changes.
    assert later_changes <= 4
    # What it sees is the disc: close to the truth, and grown by radius + margin.
    truth = rig.scene.truth_mask(t_s=0.0) & ~rig.scene.truth_mask()
    assert (view.obstacles & truth).sum() / truth.sum() > 0.9
    assert (view.obstacles & ~truth).sum() < 0.1 * truth.sum()
    grow_m = 0.13
    assert view.blocked[rig.cell(3.0 + 0.15 + grow_m - 0.02, 2.3)]
    assert not view.blocked[rig.cell(3.0 + 0.15 + grow_m + 0.03, 2.3)]
    (track,) = view.tracks
    assert math.hypot(track.x - 3.0, track.y - 2.3) < 0.01
    assert track.radius_m == pytest.approx(0.15, abs=0.015)
    assert track.speed_mps < 0.05


@pytest.mark.parametrize("sigma", [3.0, 8.0])
def test_no_false_obstacle_on_200_noisy_empty_frames(sigma: float) -> None:
    scene = scenario()
    rig = Rig(scene)
    rig.camera = Camera(scene, CameraParams(noise_sigma=sigma), seed=2)
    live = rig.live()
    for k in range(200):
        view = live.update(rig.frame(k / FPS), k / FPS, [], 0.5)
        assert not view.blocked.any(), k
        assert not view.changed and not view.tracks
        assert np.array_equal(view.free, rig.static.free)


def _drive(rig: Rig, live: LiveObstacles, frames: int) -> list[LiveView]:
    """The UGV drives a loop around the workspace; the views of every frame."""
    views = []
    for k in range(frames):
        t = k / FPS
        a = 2 * math.pi * t / 8.0
        pose = (2.0 + 1.5 * math.cos(a), 1.5 + 1.15 * math.sin(a), a + math.pi / 2)
        views.append(live.update(rig.frame(t, pose), t, [rig.disc(pose)], 0.5))
    return views


def test_the_ugv_is_never_an_obstacle_to_itself() -> None:
    rig = Rig(scenario())
    views = _drive(rig, rig.live(), 120)
    assert not any(v.blocked.any() for v in views)
    # Control: not masked, a UGV standing still is an obstacle (its blue half is dark).
    pose = (3.0, 0.6, 0.0)
    live = rig.live()
    for k in range(5):
        view = live.update(rig.frame(k / FPS, pose), k / FPS, [], 0.5)
    assert view.blocked[rig.cell(pose[0] - 0.05, pose[1])]
    masked = rig.live()
    for k in range(5):
        view = masked.update(rig.frame(k / FPS, pose), k / FPS, [rig.disc(pose)], 0.5)
    assert not view.blocked.any()


def test_a_ugv_in_the_background_image_leaves_no_ghost() -> None:
    rig = Rig(scenario())
    start = (0.5, 0.4, 0.0)
    first = rig.frame(0.0, start)  # the server's background: the first frame, UGV in it
    static = build_obstacle_map(detect_edges(first), rig.geo, ugv=rig.disc(start))
    ghosted = LiveObstacles(first, static)
    live = LiveObstacles(first, static, background_ugvs=[rig.disc(start)])
    for k in range(1, 40):
        t = k / FPS
        pose = (0.5 + 0.3 * t, 0.4, 0.0)  # drives away from where it stood
        ghost = ghosted.update(rig.frame(t, pose), t, [rig.disc(pose)], 0.5)
        view = live.update(rig.frame(t, pose), t, [rig.disc(pose)], 0.5)
        assert not view.blocked.any(), k
    assert ghost.blocked[rig.cell(0.5, 0.4)]  # the control: the old spot differs


def _crossing(horizon_s: float, until_s: float) -> tuple[Rig, list[LiveView]]:
    rig = Rig(scenario(CROSSING))
    live = rig.live()
    views = []
    for k in range(round(until_s * FPS) + 1):
        views.append(live.update(rig.frame(k / FPS), k / FPS, [], horizon_s))
    return rig, views


def test_velocity_of_a_mover_crossing_at_half_a_meter_per_second() -> None:
    rig, views = _crossing(0.5, 4.0)
    errors = []
    for k, view in enumerate(views):
        t = k / FPS
        if t < 1.0:  # entering the image, then a few frames for the estimate to settle
            continue
        (track,) = view.tracks
        x, y = rig.scene.movers_at(t)[0].x, rig.scene.movers_at(t)[0].y
        assert math.hypot(track.x - x, track.y - y) < 0.015
        errors.append(math.hypot(track.vx - 0.5, track.vy) / 0.5)
    assert max(errors) < 0.15
    assert np.mean(errors) < 0.05
    assert views[-1].tracks[0].id == views[15].tracks[0].id  # one track all along


def test_frames_only_observed_still_confirm_and_measure_a_mover() -> None:
    """A busy server wants a view of one frame in eight (its re-solve is out meanwhile;
    eight is as many as wait, PENDING_FRAMES). Fed only those, the model never confirms
    the mover (its pixels are not foreground three frames in a row); offered the rest,
    it tracks it as before."""
    rig = Rig(scenario(CROSSING))
    decimated, observed, every = rig.live(), rig.live(), rig.live()
    for k in range(4 * PENDING_FRAMES + 1):  # about 2 s
        t, frame = k / FPS, rig.frame(k / FPS)
        view = every.update(frame, t, [], 0.5)
        observed.offer(frame, t, [])
        if k % PENDING_FRAMES == 0:
            sparse = decimated.update(frame, t, [], 0.5)
            full = observed.newest_view(0.5)
    assert not sparse.tracks and not sparse.blocked.any()
    (track,) = full.tracks
    mover = rig.scene.movers_at(t)[0]
    assert math.hypot(track.x - mover.x, track.y - mover.y) < 0.015
    assert math.hypot(track.vx - 0.5, track.vy) < 0.05
    # Offered frames are observed, in order: the same model as one viewed every frame.
    assert full.tracks == view.tracks and np.array_equal(full.free, view.free)


def test_a_shared_model_observes_each_frame_once_and_sweeps_per_horizon(monkeypatch) -> None:
    """A fleet's Navigators each offer every frame and each want a view now and then,
    with a horizon of its own: the frame is observed once, in order, and each view is
    what a model of its own would have shown."""
    rig = Rig(scenario(CROSSING))
    shared, own = rig.live(), rig.live()
    observed: list[float] = []
    real = shared._observe

    def counting(image, t, ugvs):
        observed.append(t)
        real(image, t, ugvs)

    monkeypatch.setattr(shared, "_observe", counting)
    assert shared.newest_view(0.5) is None  # nothing offered yet
    for k in range(round(2.0 * FPS) + 1):
        t, frame = k / FPS, rig.frame(k / FPS)
        for _ in range(3):  # three Navigators, one frame
            shared.offer(frame, t, [])
        mine = own.update(frame, t, [], 0.8)
        if k % 4 == 0:  # one of them re-solves now and then
            last_view = k
            near, far = shared.newest_view(0.2), shared.newest_view(0.8)
            assert near is not None and far is not None
            assert np.array_equal(far.free, mine.free) and far.tracks == mine.tracks
            assert near.free.sum() >= far.free.sum()  # swept less far
    assert observed == [j / FPS for j in range(last_view + 1)]  # each frame, once, in order


def test_the_sweep_blocks_ahead_of_the_mover_and_not_behind() -> None:
    horizon = 0.6  # 0.3 m ahead at 0.5 m/s
    reach = 0.15 + 0.13  # the disc's radius + robot radius + margin
    rig, views = _crossing(horizon, 2.0)
    _, still = _crossing(0.0, 2.0)
    x = rig.scene.movers_at(2.0)[0].x
    swept, now = views[-1].blocked, still[-1].blocked
    ahead_near = rig.cell(x + reach + 0.1, 0.7)
    ahead_far = rig.cell(x + reach + 0.3 - 0.03, 0.7)
    beyond = rig.cell(x + reach + 0.3 + 0.05, 0.7)
    behind = rig.cell(x - reach - 0.04, 0.7)
    assert swept[ahead_near] and swept[ahead_far]
    assert not now[ahead_near]  # without the horizon, only where it is now
    assert not swept[beyond] and not swept[behind]
    assert now[rig.cell(x, 0.7)] and swept[rig.cell(x, 0.7)]
    # Sideways, the sweep is as wide as the disc grown, no wider.
    assert swept[rig.cell(x + 0.15, 0.7 + reach - 0.03)]
    assert not swept[rig.cell(x + 0.15, 0.7 + reach + 0.04)]


def test_a_mover_that_leaves_frees_its_cells_again() -> None:
    gone_at = 1.0
    box = {
        "box": [0.3, 0.3],
        "path": [[0, 3.0, 2.3], [gone_at, 3.0, 2.3], [gone_at + 0.01, 3.0, 9]],
    }
    rig = Rig(scenario(box))
    params = LiveParams()
    live = rig.live(params)
    centre = rig.cell(3.0, 2.3)
    views = [live.update(rig.frame(k / FPS), k / FPS, [], 0.5) for k in range(40)]
    times = [k / FPS for k in range(40)]
    assert all(v.blocked[centre] for v, t in zip(views, times, strict=True) if 0.2 < t < gone_at)
    freed = [t for v, t in zip(views, times, strict=True) if t > gone_at and v.free[centre]]
    assert freed, "never freed"
    # Freed once the track has aged out (it coasts for max_track_age_s), and then at once.
    assert freed[0] <= gone_at + params.max_track_age_s + 2 / FPS
    k = times.index(freed[0])
    assert views[k].changed and not views[k - 1].free[centre]
    assert np.array_equal(views[k].free, rig.static.free)
    assert not any(v.changed for v in views[k + 1 :])


def test_static_obstacles_are_untouched() -> None:
    scene = scene_from_scenario(
        parse_scenario(
            {
                "name": "crossing-like",
                "obstacles": [{"box": [2.0, 1.5, 0.4, 0.6]}, {"disc": [1.0, 2.2, 0.2]}],
                "movers": [
                    {"disc": 0.18, "path": [[0, 2.0, 3.4], [8, 2.0, -0.4]]},
                    {"box": [0.6, 0.1], "path": [[0, 1.0, 1.8], [2, 1.0, 1.8], [4, 1.0, 1.2]]},
                ],
                "ugvs": [{"id": "ugv1", "start": [0.3, 0.3, 0], "goal": [3.7, 2.0]}],
            }
        )
    )
    rig = Rig(scene)
    live = rig.live()
    assert live.last is None
    for k in range(0, 120, 2):
        t = k / FPS
        view = live.update(rig.frame(t), t, [], 0.5)
        assert live.last is view
        assert not (view.free & ~rig.static.free).any()
        assert np.array_equal(view.free, rig.static.free & ~view.blocked)
    assert any(v.speed_mps > 0.2 for v in view.tracks)


def test_a_parked_object_is_absorbed_only_when_asked() -> None:
    rig = Rig(scenario(STANDING))
    never, soon = rig.live(), rig.live(LiveParams(absorb_after_s=1.0))
    centre = rig.cell(3.0, 2.3)
    for k in range(40):
        t = k / FPS
        frame = rig.frame(t)
        a, b = never.update(frame, t, [], 0.5), soon.update(frame, t, [], 0.5)
    assert a.blocked[centre]
    assert not b.blocked.any()  # absorbed after 1 s, and its track aged out


def test_wrong_image_size_is_refused() -> None:
    rig = Rig(scenario())
    with pytest.raises(ValueError):
        LiveObstacles(rig.background[:100], rig.static)
    with pytest.raises(ValueError):
        rig.live().update(rig.background[:, :100], 0.0, [], 0.5)
    with pytest.raises(ValueError):
        rig.live().update(rig.background, 0.0, [], -1.0)
