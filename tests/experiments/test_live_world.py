"""The live world in the virtual-time harness: movers, contacts, blocked and resumed."""

import math

import pytest

from camera_sim.scenes import Round, Scene, scene_by_name, scene_from_scenario
from experiments.catalog.moving import cases, door
from experiments.harness import run
from experiments.run_types import RunConfig
from experiments.scoring import Contacts
from server.control.gsm import GsmOptions
from shared.scenario import parse_scenario

SERVER_LOOP = GsmOptions(schedule=True, predict=True)


def scene_of(raw) -> Scene:
    return scene_from_scenario(parse_scenario(raw))


def test_contact_is_the_ugvs_fault_only_when_it_moves_toward_the_mover():
    raw = {
        "name": "one",
        "movers": [{"disc": 0.2, "path": [[0, 2.0, 1.5], [10, 2.0, 1.5]]}],
        "ugvs": [{"id": "u", "start": [1.0, 1.5, 0], "goal": [3.0, 1.5]}],
    }
    toward = Contacts(scene_of(raw), 0.1)
    assert toward.clearance(1.0, 1.65, 1.5, 0.2, 0.0) == pytest.approx(0.05)
    toward.clearance(1.0, 1.75, 1.5, 0.2, 0.0)  # driving into it
    assert toward.collided and not toward.struck
    # Standing still (or drawing away) while it comes: struck, not the UGV's fault.
    for vx in (0.0, -0.2):
        still = Contacts(scene_of(raw), 0.1)
        assert still.clearance(1.0, 1.75, 1.5, vx, 0.0) < 0
        assert still.struck and not still.collided
    # A contact that goes on is judged once, as it began.
    still.clearance(1.1, 1.76, 1.5, 0.3, 0.0)
    assert not still.collided


def test_the_scene_knows_where_each_mover_is():
    scene = scene_of(cases(0.1)["crossing-0.5"][0])
    (start,) = scene.movers_at(0.0)
    (later,) = scene.movers_at(30.0)
    assert isinstance(start, Round) and start.r == 0.18
    assert later.y == pytest.approx(-0.4)  # held after its last keyframe, out of view
    assert scene.truth_mask(1, t_s=5.65).sum() > scene.truth_mask(1).sum()


def test_a_closing_door_blocks_the_ugv_which_waits_and_then_goes_through():
    result = run(RunConfig(scene_of(door()), delay_s=0.1, gsm=SERVER_LOOP, max_time_s=60))
    s = result.summary()
    assert s["arrived"] and not s["collided"] and not s["struck"], s
    # Closed from 4 s to 14 s; the UGV reaches it after about 3 s, and waits.
    assert 5.0 < s["blocked_s"] < 12.0, s
    assert s["replans"] > 0 and s["replan_ms"]["p95"] is not None
    assert s["min_clearance_cm"] > 0
    states = [x.state for x in result.samples]
    assert "blocked" in states and states[-1] == "arrived"


def test_the_static_map_drives_into_the_door():
    result = run(
        RunConfig(scene_of(door()), delay_s=0.1, gsm=SERVER_LOOP, max_time_s=60, live=False)
    )
    assert result.collided and result.final_state == "collided"
    assert result.replans == 0


def test_a_way_that_never_opens_is_given_up_after_the_wait_limit():
    raw = door()
    raw["movers"][0]["path"] = [[0, 2.0, 1.55]]  # shut for good
    result = run(
        RunConfig(scene_of(raw), delay_s=0.1, gsm=SERVER_LOOP, max_time_s=60, blocked_wait_s=4.0)
    )
    assert result.final_state == "unreachable" and not result.collided
    assert "blocked_wait_s" in (result.error or "")
    assert 4.0 <= result.blocked_s < 6.0


def test_a_crossing_mover_is_avoided_where_the_static_map_collides():
    raw = cases(0.6)["crossing-0.5"][0]
    live = run(RunConfig(scene_of(raw), delay_s=0.6, gsm=SERVER_LOOP, max_time_s=60))
    static = run(RunConfig(scene_of(raw), delay_s=0.6, gsm=SERVER_LOOP, max_time_s=60, live=False))
    assert static.collided
    assert live.arrived and not live.collided, live.summary()
    assert live.replans > 0 and math.isfinite(live.min_clearance_cm)


def test_a_crossing_mover_is_avoided_while_re_solves_lag_half_a_second():
    """On a busy machine each re-solve lands half a second late (15 frames): the live
    model still sees every frame (it collided when it saw only those of the jobs), and
    movers are swept further by the lag."""
    scene = scene_by_name("crossing")
    lagging = run(RunConfig(scene, gsm=SERVER_LOOP, max_time_s=60, world_lag_s=0.5))
    assert lagging.arrived and not lagging.collided, lagging.summary()
    assert 0 < lagging.replans < 30  # one job at a time: far fewer than frames


def test_a_world_job_is_one_at_a_time_and_a_stale_one_changes_no_plan():
    from camera_sim.camera import Camera
    from experiments.harness import navigator_for
    from server.maps import image_map
    from shared.images import decode_image

    scene = scene_of(cases(0.1)["crossing-0.5"][0])
    camera = Camera(scene)
    nav = navigator_for(RunConfig(scene))
    empty = decode_image(camera.jpeg_of(camera.empty_frame()))
    nav.set_obstacle_map(image_map(empty, scene.geometry.size_m).obstacles, background=empty)

    def frame(t):
        image = decode_image(camera.jpeg(scene.start, t))
        nav.on_frame(image, int(t * 15), t, now=t)
        return image

    frame(0.0)
    nav.set_goal(scene.goal_xy)
    nav.plan_finished(nav.next_job().run())
    static_plan = nav.plan
    t = 5.0  # the person is in the room, near the UGV's way
    for _ in range(4):  # a few frames, for the persistence rule
        image = frame(t)
        nav.see(image, t, t)
        t += 1 / 15
    assert nav.replans > 0 and nav.plan is not static_plan
    image = frame(t)
    work = nav.world_job(image, t, t)
    job = work.job
    assert job is not None and work.offer is not None
    again = nav.world_job(image, t, t)
    assert again.job is None and again.offer is not None  # one job at a time; every offer
    nav.set_goal(scene.goal_xy)  # meanwhile a new goal: the job's field is for the old one
    before = nav.plan
    work.offer.run()
    nav.world_finished(job.run(), t)
    assert nav.plan is before and nav.state.value == "planning"
    assert nav.world_job(image, t, t).job is not None  # free again
