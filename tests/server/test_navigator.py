import math

import pytest

from camera_sim.camera import Camera
from camera_sim.scenes import scene_by_name
from server.link import LinkState
from server.nav_states import TRANSITIONS, Event, InvalidTransition, NavigatorParams, NavState
from server.navigator import Navigator
from server.pose_gate import GateMode, PoseGateParams
from shared.errors import GoalOccupied
from shared.images import decode_image


class Rig:
    """A navigator and a camera on one scene; frames at poses we choose."""

    def __init__(self, name="several-boxes", gate=GateMode.COMMANDS):
        self.scene = scene_by_name(name)
        self.camera = Camera(self.scene, seed=1)
        self.link = LinkState()  # the session's record, which the Navigator reads
        params = NavigatorParams(pose_gate=PoseGateParams(mode=gate))
        self.nav = Navigator(self.scene.geometry, link=self.link, params=params)
        self.seq = 0

    def frame(self, pose):
        self.seq += 1
        image = decode_image(self.camera.jpeg(pose))
        return self.nav.on_frame(image, self.seq, 0.1 * self.seq)

    def plan(self):
        job = self.nav.next_job()
        assert job is not None
        self.nav.plan_finished(job.run())


def test_idle_planning_navigating_arrived():
    rig = Rig(gate=GateMode.OFF)  # it shows the UGV at the start, then at the goal
    start = rig.scene.start
    assert rig.frame(start).state == NavState.IDLE
    rig.nav.set_goal(rig.scene.goal_xy)
    held = rig.frame(start)
    assert held.state == NavState.PLANNING and (held.linear_x, held.angular_z) == (0.0, 0.0)
    rig.plan()
    assert rig.nav.next_job() is None  # one job per goal
    assert rig.nav.state == NavState.NAVIGATING
    cmd = rig.frame(start)
    assert cmd.state == NavState.NAVIGATING and cmd.linear_x > 0
    assert (cmd.seq, cmd.t_capture) == (3, pytest.approx(0.3))
    gx, gy = rig.scene.goal_xy
    done = rig.frame((gx + 0.01, gy, 0.0))
    assert done.state == NavState.ARRIVED and done.linear_x == 0.0


def test_unreachable_goal_holds_still():
    rig = Rig("barrier")
    rig.nav.set_goal(rig.scene.goal_xy)
    rig.frame(rig.scene.start)
    rig.plan()
    assert rig.nav.state == NavState.UNREACHABLE
    assert "barrier" in str(rig.nav.last_error)
    cmd = rig.frame(rig.scene.start)
    assert (cmd.linear_x, cmd.angular_z) == (0.0, 0.0)


def test_lost_and_found():
    rig = Rig()
    rig.nav.set_goal(rig.scene.goal_xy)
    rig.frame(rig.scene.start)
    rig.plan()
    lost = rig.frame(None)
    assert lost.state == NavState.UGV_LOST and lost.linear_x == 0.0
    assert rig.frame(rig.scene.start).state == NavState.NAVIGATING


def test_goal_in_obstacle_is_refused_with_reason():
    rig = Rig()
    box = rig.scene.shapes[0]
    rig.nav.set_goal((box.x, box.y))
    rig.frame(rig.scene.start)
    rig.plan()
    assert rig.nav.state == NavState.IDLE
    assert isinstance(rig.nav.last_error, GoalOccupied)


def test_stale_plan_result_is_ignored():
    rig = Rig()
    rig.nav.set_goal(rig.scene.goal_xy)
    rig.frame(rig.scene.start)
    job = rig.nav.next_job()
    rig.nav.set_goal((3.7, 0.9))  # the user changed their mind while planning
    rig.nav.plan_finished(job.run())
    assert rig.nav.state == NavState.PLANNING
    rig.plan()
    assert rig.nav.state == NavState.NAVIGATING
    assert rig.nav.plan.goal_xy == pytest.approx((3.7, 0.9), abs=0.01)


def test_cancel_from_anywhere_and_invalid_events():
    assert all((state, Event.CANCEL) in TRANSITIONS for state in NavState)
    rig = Rig()
    rig.nav.set_goal(rig.scene.goal_xy)
    rig.nav.cancel()
    assert rig.nav.state == NavState.IDLE and rig.nav.next_job() is None
    with pytest.raises(InvalidTransition):
        rig.nav._fire(Event.ARRIVED)


def test_obstacle_map_from_first_frame_masks_the_ugv():
    rig = Rig()
    x, y, _ = rig.scene.start
    rig.frame((x, y, math.pi / 3))
    cell = rig.scene.geometry.cell_of(*rig.scene.geometry.world_to_pixel(x, y))
    assert rig.nav.obstacles is not None and rig.nav.obstacles.free[cell]


def test_navigator_params_are_frozen_and_validated():
    import pydantic
    import pytest

    from server.nav_states import NavigatorParams

    with pytest.raises(pydantic.ValidationError):
        NavigatorParams(goal_tolerance_m=0.0)
    params = NavigatorParams()
    with pytest.raises(pydantic.ValidationError):
        params.goal_tolerance_m = 1.0  # type: ignore[misc]


def test_a_new_link_holds_the_ugv_still_until_it_acts_on_commands():
    """A UGV refuses every command until it has learned the server's clock: the server
    sends stops meanwhile (which complete the UGV's first exchange), so the GSM's
    predictor is never told of motion that cannot happen. An accepted acknowledgement
    (here, the record the session keeps of it) lets it drive."""
    from server.control.gsm import GainScheduler

    rig = Rig()
    rig.nav.gsm = GainScheduler()
    start = rig.scene.start
    rig.link.synced = False  # a (re)connection, as the session records it
    rig.nav.on_link_up()
    rig.frame(start)
    rig.nav.set_goal(rig.scene.goal_xy)
    rig.frame(start)
    rig.plan()
    held = rig.frame(start)
    assert held.state == NavState.NAVIGATING and (held.linear_x, held.angular_z) == (0.0, 0.0)
    assert {c.linear_x for c in rig.nav.gsm.preprocessor.sent} == {0.0}
    rig.link.synced = True
    assert rig.frame(start).linear_x > 0


def test_a_ugv_whose_plan_drives_into_a_peer_is_held_until_a_re_solve_catches_up():
    """Re-solves lag on a busy machine: a plan made before the other UGV came near still
    leads through it. The guard (fleet.closing_in) holds the command, says for whom,
    and tells the GSM's predictor the stop it sent, not the motion it refused."""
    from server.control.gsm import GainScheduler
    from server.fleet import Peer

    rig = Rig()
    rig.nav.gsm = GainScheduler()
    start = rig.scene.start
    rig.frame(start)
    rig.nav.set_goal(rig.scene.goal_xy)
    rig.frame(start)
    rig.plan()
    driving = rig.frame(start)
    assert driving.linear_x > 0
    x, y, theta = start
    ahead = (x + 0.3 * math.cos(theta), y + 0.3 * math.sin(theta))
    rig.nav.see_peers((Peer("ugv2", *ahead, theta + math.pi, 0.2, 0.0, 0.10, True),))
    held = rig.frame(start)
    assert held.state == NavState.NAVIGATING and (held.linear_x, held.angular_z) == (0.0, 0.0)
    assert rig.nav.held_by == ("ugv2",) and rig.nav.live_status().held_by == ["ugv2"]
    assert rig.nav.gsm.preprocessor.sent[-1].linear_x == 0.0
    rig.nav.see_peers(())  # it has gone
    assert rig.frame(start).linear_x > 0 and rig.nav.held_by == ()


def test_every_pair_is_a_transition_ignored_or_a_bug():
    """The table is the whole state machine: no state decides for itself in code."""
    from server.nav_states import IGNORED, step

    assert not set(TRANSITIONS) & IGNORED
    for state in NavState:
        for event in Event:
            if (state, event) in TRANSITIONS:
                assert step(state, event) == TRANSITIONS[(state, event)]
            elif (state, event) in IGNORED:
                assert step(state, event) is None
            else:
                with pytest.raises(InvalidTransition):
                    step(state, event)
    # A UGV lost while it plans, or told a way is clear while on its way, is unmoved.
    assert step(NavState.PLANNING, Event.UGV_LOST) is None
    assert step(NavState.NAVIGATING, Event.PATH_CLEAR) is None


def test_a_camera_gone_quiet_says_why_the_ugv_is_lost_until_it_is_seen():
    rig = Rig()
    rig.nav.set_goal(rig.scene.goal_xy)
    rig.frame(rig.scene.start)
    rig.plan()
    rig.nav.on_frames_stopped(0.6)
    assert rig.nav.state == NavState.UGV_LOST
    assert "no camera frame for 0.6 s" in str(rig.nav.last_error)
    assert rig.frame(rig.scene.start).state == NavState.NAVIGATING
    assert rig.nav.last_error is None
