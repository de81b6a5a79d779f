"""The pose gate: a detection is believed only where the UGV could have driven to
(server.pose_gate), for the ArUco markers and the disc marking alike."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camera_sim.camera import Camera
from camera_sim.scenes import scene_by_name
from server.fleet_loop import locate_fleet
from server.nav_states import NavigatorParams, NavState
from server.navigator_factory import NavigatorSpec, Workspace
from server.pose_gate import MAX_COMMANDS, GateMode, PoseGate, PoseGateParams
from server.session import Session
from shared.images import decode_image
from shared.wire import CommandMsg

FRAME_S = 1 / 15


def drive(gate: PoseGate, t: float, v: float, w: float = 0.0) -> int:
    """Send a command at ``t``; its number."""
    seq = len(gate._commands) + gate.refused + int(t * 1000) + 1
    gate.commanded(seq, t, v, w)
    return seq


def test_motion_the_commands_explain_is_believed_and_a_jump_is_not():
    gate = PoseGate()
    assert gate.check(1.0, 1.0, 0.0, 0.0) is None  # the first detection: nothing to bound it
    x = 1.0
    for k in range(1, 30):  # 0.3 m/s straight on, seen every frame
        drive(gate, (k - 1) * FRAME_S, 0.3)
        x += 0.3 * FRAME_S
        assert gate.check(x, 1.0, 0.0, k * FRAME_S) is None
    # The marker's copy, 1.5 m away, one frame later: 22 m/s.
    refused = gate.check(x + 1.5, 1.0, 0.0, 30 * FRAME_S)
    assert refused is not None and not refused.lost
    assert "1.50 m from where it was" in str(refused.error)
    assert gate.refused == 1


def test_a_few_refusals_in_a_row_make_the_ugv_lost_until_it_is_seen_within_reach():
    gate = PoseGate(PoseGateParams(refusals_to_lost=3))
    gate.check(2.0, 1.5, 0.0, 0.0)
    verdicts = [gate.check(0.5, 1.5, 0.0, k * FRAME_S) for k in (1, 2, 3)]
    assert [v is not None and v.lost for v in verdicts] == [False, False, True]
    assert gate.refusing and "held still" in str(verdicts[-1].error)  # type: ignore[union-attr]
    # Standing (no command sent), the UGV is where it was: believed there again.
    assert gate.check(2.01, 1.5, 0.0, 4 * FRAME_S) is None
    assert not gate.refusing and gate.refused == 3


def test_a_standing_ugv_may_not_move_beyond_the_margin():
    gate = PoseGate()
    gate.check(1.0, 1.0, 0.0, 0.0)
    drive(gate, 0.0, 0.0)  # stop commands only
    # However long between frames: no command could have moved it.
    assert gate.check(1.0 + 0.04, 1.0, 0.0, 30.0) is None
    assert gate.check(1.0 + 0.2, 1.0, 0.0, 60.0) is not None


def test_a_command_acts_long_after_it_is_sent_on_a_slow_link():
    """A command sent seconds ago may be applied only now (the UGV acts on commands up
    to its age limit): its speed still counts."""
    gate = PoseGate()
    gate.check(1.0, 1.0, 0.0, 10.0)
    drive(gate, 5.0, 0.3)  # sent 5 s before this frame, applied late
    drive(gate, 10.0, 0.0)
    assert gate.check(1.0 + 0.3 * 1.0, 1.0, 0.0, 11.0) is None


def test_the_heading_is_bounded_by_the_turn_rates_sent():
    gate = PoseGate()
    gate.check(1.0, 1.0, 0.0, 0.0)
    drive(gate, 0.0, 0.0, 0.0)
    refused = gate.check(1.0, 1.0, math.pi, FRAME_S)  # the copy, turned round
    assert refused is not None and "turned 180 degrees" in str(refused.error)
    gate = PoseGate()
    gate.check(1.0, 1.0, 0.0, 0.0)
    drive(gate, 0.0, 0.0, 2.0)  # spinning on the spot at 2 rad/s
    assert gate.check(1.0, 1.0, 1.0, 0.5) is None


def test_modes_top_speed_and_off():
    top = PoseGate(PoseGateParams(mode=GateMode.TOP_SPEED))
    top.check(1.0, 1.0, 0.0, 0.0)
    # No command sent (a UGV this server does not steer): bounded by the drive alone.
    assert top.check(1.2, 1.0, 0.0, 0.5) is None
    assert top.check(2.7, 1.0, 0.0, 0.5 + FRAME_S) is not None
    off = PoseGate(PoseGateParams(mode=GateMode.OFF))
    off.check(1.0, 1.0, 0.0, 0.0)
    assert off.check(3.5, 2.5, 3.0, FRAME_S) is None


def test_rearm_believes_the_next_detection_only_when_refusing():
    gate = PoseGate(PoseGateParams(refusals_to_lost=2))
    gate.check(1.0, 1.0, 0.0, 0.0)
    gate.rearm()  # not refusing: nothing changes
    assert gate.check(3.0, 1.0, 0.0, FRAME_S) is not None
    assert gate.check(3.0, 1.0, 0.0, 2 * FRAME_S) is not None and gate.refusing
    gate.rearm()  # the operator's word (a new goal)
    assert gate.check(3.0, 1.0, 0.0, 3 * FRAME_S) is None


def test_acknowledged_stop_commands_end_the_reach_however_long_the_ugv_is_refused():
    gate = PoseGate()
    gate.check(1.0, 1.0, 0.0, 0.0)
    go = drive(gate, 0.0, 0.3)
    gate.acknowledged(go, 0.1)
    stop = drive(gate, 0.2, 0.0)
    gate.acknowledged(stop, 0.3)  # it took the stop: the 0.3 m/s is over by 0.8 s
    assert gate.check(1.45, 1.0, 0.0, 100.0) is None  # 2 x 0.3 m/s x 0.8 s + 5 cm
    assert gate.check(1.45 + 1.5, 1.0, 0.0, 200.0) is not None
    # Unacknowledged, the same command could still act until its age limit ran out.
    slow = PoseGate()
    slow.check(1.0, 1.0, 0.0, 0.0)
    drive(slow, 0.0, 0.3)
    assert slow.check(4.0, 1.0, 0.0, 6.0) is None


def test_the_command_log_is_bounded_and_keeps_the_fastest():
    gate = PoseGate(PoseGateParams(refusals_to_lost=1))
    gate.check(1.0, 1.0, 0.0, 0.0)
    for k in range(5 * MAX_COMMANDS):  # a link that acknowledges nothing, for minutes
        gate.commanded(k + 1, k * FRAME_S / 100, 0.4 if k == 0 else 0.0, 0.0)
    assert len(gate._commands) <= MAX_COMMANDS
    assert gate._reach(0.0, FRAME_S)[0] == pytest.approx(2.0 * 0.4 * FRAME_S)


# -- a Session, with real frames --------------------------------------------------------


def run_frames(session: Session, camera: Camera, poses, marker: int | None, t0: float = 0.0):
    """Show each pose (None: the UGV out of view) in a frame, 15 a second; the commands
    each frame gave."""
    out: list[list[CommandMsg]] = []
    for k, pose in enumerate(poses):
        t = t0 + k * FRAME_S
        if marker is None:
            image = decode_image(camera.jpeg(pose))
            seen = None
        else:
            image = decode_image(camera.jpeg_ugvs([] if pose is None else [(pose, marker)]))
            seen = locate_fleet([session], image, camera.scene.geometry)[session.ugv_id]
        actions = session.on_frame(image, k + 1, t, t, seen=seen)
        out.append([a.msg for a in actions if hasattr(a, "msg")])
    return out


@pytest.mark.parametrize(
    ("scene", "marker"), [("several-boxes", None), ("fleet-swap", 0)], ids=["disc", "marker"]
)
def test_a_copy_of_the_marking_1_5_m_away_is_refused_and_the_ugv_held(scene, marker):
    """The real marking hidden, a copy shown 1.5 m away: the estimate stays where the
    UGV is, the status says why, and the UGV is held still."""
    sc = scene_by_name(scene)
    camera = Camera(sc, seed=3)
    session = Session("ugv1", NavigatorSpec(), Workspace(sc.geometry), marker=marker)
    x, y = sc.start[:2]
    here = (x, y, 0.0)
    run_frames(session, camera, [here], marker)
    job = session.set_goal(sc.goal_xy)
    assert job is not None
    session.plan_finished(job.run())
    run_frames(session, camera, [here], marker, t0=FRAME_S)
    before = session.snapshot()
    assert before.state == NavState.NAVIGATING.value
    assert before.pose is not None and before.poses_refused == 0
    copy = (x + 1.5, y, 0.0)
    out = run_frames(session, camera, [copy] * 5, marker, t0=2 * FRAME_S)
    status = session.snapshot()
    assert status.pose is not None
    assert math.hypot(status.pose.x - x, status.pose.y - y) < 0.02  # never moved to the copy
    assert status.poses_refused == 5
    # The first refusals send nothing (a glitch costs no jerk); then the UGV is lost,
    # held still, with the reason.
    assert out[0] == [] and out[1] == []
    assert all(m.linear_x == 0.0 and m.angular_z == 0.0 for msgs in out[2:] for m in msgs)
    assert status.state == NavState.UGV_LOST.value
    assert status.error is not None and "could have driven" in status.error
    # The real marking in view again, where the UGV stands: believed, and the error gone.
    run_frames(session, camera, [here], marker, t0=7 * FRAME_S)
    back = session.snapshot()
    assert back.error is None and back.pose is not None and abs(back.pose.x - x) < 0.02


def test_a_new_goal_re_arms_a_gate_that_refuses():
    sc = scene_by_name("several-boxes")
    camera = Camera(sc, seed=3)
    params = NavigatorParams(pose_gate=PoseGateParams(refusals_to_lost=1))
    session = Session("ugv1", NavigatorSpec(params=params), Workspace(sc.geometry))
    run_frames(session, camera, [(1.0, 1.0, 0.0)], None)
    job = session.set_goal(sc.goal_xy)
    assert job is not None
    session.plan_finished(job.run())
    run_frames(session, camera, [(2.5, 1.0, 0.0)], None, t0=FRAME_S)
    assert session.snapshot().state == NavState.UGV_LOST.value
    session.set_goal(sc.goal_xy)  # the operator says: it is where the camera shows it
    run_frames(session, camera, [(2.5, 1.0, 0.0)], None, t0=2 * FRAME_S)
    pose = session.snapshot().pose
    assert pose is not None and pose.x == pytest.approx(2.5, abs=0.02)


def test_frames_of_the_moving_ugv_are_believed_along_a_run():
    """The gate refuses nothing of a real run: the UGV driven by its commands."""
    sc = scene_by_name("several-boxes")
    camera = Camera(sc, seed=3)
    session = Session("ugv1", NavigatorSpec(), Workspace(sc.geometry))
    x, y, th = sc.start
    run_frames(session, camera, [(x, y, th)], None)
    job = session.set_goal(sc.goal_xy)
    assert job is not None
    session.plan_finished(job.run())
    t = FRAME_S
    for _ in range(60):  # the UGV drives exactly as commanded, a frame at a time
        msgs = run_frames(session, camera, [(x, y, th)], None, t0=t)[0]
        v, w = (msgs[0].linear_x, msgs[0].angular_z) if msgs else (0.0, 0.0)
        th += w * FRAME_S
        x, y = x + v * math.cos(th) * FRAME_S, y + v * math.sin(th) * FRAME_S
        t += FRAME_S
    status = session.snapshot()
    assert status.poses_refused == 0 and status.state == NavState.NAVIGATING.value
    assert np.hypot(status.pose.x - sc.start[0], status.pose.y - sc.start[1]) > 0.3  # type: ignore[union-attr]


def test_a_copy_cannot_creep_away_by_the_margin_frame_by_frame():
    gate = PoseGate()
    gate.check(1.0, 1.0, 0.0, 0.0)
    gate.acknowledged(drive(gate, 0.0, 0.0), 0.01)  # standing, and it knows
    verdicts = [gate.check(1.0 + 0.04 * k, 1.0, 0.0, k * FRAME_S) for k in range(1, 8)]
    assert verdicts[0] is None  # 4 cm: within the noise
    assert any(v is not None for v in verdicts)  # but not 4 cm every frame
    assert gate.check(1.02, 1.0, 0.0, 8 * FRAME_S) is None  # where it stands: still believed


def test_a_frame_that_shows_the_ugv_a_little_late_is_still_believed():
    """A camera that stalled draws the pose it had with a fresh capture time; the next
    frame catches up by more than the time between the two."""
    gate = PoseGate()
    gate.check(1.0, 1.0, 0.0, 0.0)
    for k in range(8):  # 0.3 m/s, sent and acknowledged every frame
        gate.acknowledged(drive(gate, k * FRAME_S, 0.3), k * FRAME_S + 0.01)
    stale = gate.check(1.0, 1.0, 0.0, 0.4)  # the stall: the old pose, a new time
    caught_up = gate.check(1.0 + 0.3 * 0.47, 1.0, 0.0, 0.47)  # 0.14 m in 0.07 s
    assert stale is None and caught_up is None
