import numpy as np
import pytest

from camera_sim.scenes import STILL_SCENES, scene_by_name
from experiments.harness import Simulation, run
from experiments.run_types import RunConfig
from server.control.gsm import GsmOptions
from ugv_client.kinematics import UGVParams


def test_deterministic_for_a_seed():
    scene = scene_by_name("mixed-shapes")
    cfg = RunConfig(scene, delay_s=0.3, jitter_s=0.05, seed=3, max_time_s=8.0)
    a, b = run(cfg), run(cfg)
    assert [s.true_pose for s in a.samples] == [s.true_pose for s in b.samples]
    assert np.array_equal(a.trajectory, b.trajectory)
    c = run(RunConfig(scene, delay_s=0.3, jitter_s=0.05, seed=4, max_time_s=8.0))
    assert not np.array_equal(a.trajectory, c.trajectory)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in STILL_SCENES if n != "barrier"])
@pytest.mark.parametrize("delay", [0.1, 1.2])
def test_every_scene_reaches_its_goal(name, delay):
    result = run(RunConfig(scene_by_name(name), delay_s=delay, seed=1))
    assert result.arrived and not result.collided, result.summary()
    assert result.min_clearance_cm > 0
    assert result.distance_error_cm["max"] < 15.0
    assert result.path_length_m > 0.9 * np.sum(np.hypot(*np.diff(result.reference_path, axis=0).T))


def test_barrier_scene_stays_put():
    result = run(RunConfig(scene_by_name("barrier"), delay_s=0.3))
    assert result.final_state == "unreachable" and not result.arrived
    assert result.path_length_m < 0.01
    assert "barrier" in (result.error or "")


def test_delay_shows_in_the_loop():
    # The goal is set at t = 0 with frames already in flight (the UGV was connected and
    # seen before), so the first command that moves the UGV is sent once the first
    # frame after the goal is in: it cannot act before the command link's half of the
    # loop delay has passed after that.
    scene = scene_by_name("several-boxes")
    sim = Simulation(RunConfig(scene, delay_s=1.0, max_time_s=3.0))
    result = sim.run()
    moved = [
        s.t for s in result.samples if np.hypot(s.true_pose[0] - 0.3, s.true_pose[1] - 0.3) > 1e-4
    ]
    first = next(c for c in sim.commands if c.linear_x or c.angular_z)
    assert first.t_sent > 0 and moved and moved[0] >= first.t_sent + 0.5
    # The estimate the command was made from is a loop delay older than the command:
    # half of it on the camera link.
    assert first.t_sent - first.t_capture == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("link", "camera_s", "rtt_s"),
    [("split", 0.4, 0.8), ("camera", 0.8, 0.0), ("command", 0.0, 1.6)],
)
def test_the_link_case_puts_the_delay_where_it_says(link, camera_s, rtt_s):
    """A 0.8 s loop delay: on both links, on the camera's alone, or on the command
    link's alone (each way, so its round trip is twice the delay). The GSM measures the
    same loop delay whichever link carries it."""
    cfg = RunConfig(
        scene_by_name("several-boxes"), delay_s=0.8, link=link, max_time_s=4.0, gsm=GsmOptions()
    )
    sim = Simulation(cfg)
    sim.run()
    gsm = sim.navigator.gsm
    assert gsm is not None and gsm.camera_latency.srtt is not None and gsm.rtt.srtt is not None
    assert gsm.camera_latency.srtt == pytest.approx(camera_s, abs=0.02)
    assert gsm.rtt.srtt == pytest.approx(rtt_s, abs=0.02)
    assert gsm.loop_delay_s == pytest.approx(0.8, abs=0.03)


def test_the_ugv_is_synced_before_the_goal_at_any_designed_delay():
    """The run starts as a deployed one does, with the UGV's clock already synced: not
    one command after the goal is refused as unsynced, even at a 2.5 s loop delay."""
    sim = Simulation(RunConfig(scene_by_name("several-boxes"), delay_s=2.5, max_time_s=6.0))
    refused: list[str] = []
    take = sim.intake.take

    def watch(cmd, now, pose=None):
        ack = take(cmd, now, pose)
        if now >= 0 and not ack.accepted:
            refused.append(ack.verdict)
        return ack

    sim.intake.take = watch  # type: ignore[method-assign]
    result = sim.run()
    assert refused == [] and result.path_length_m > 0.05


def test_the_prediction_is_checked_against_what_is_seen():
    """With prediction the run reports how far the predicted poses were from the poses
    later seen; a UGV unlike the model is predicted worse."""
    scene = scene_by_name("several-boxes")
    gsm = GsmOptions()
    exact = run(RunConfig(scene, delay_s=1.2, max_time_s=10.0, gsm=gsm))
    slow = UGVParams(speed_scale=0.85)
    slipping = run(RunConfig(scene, delay_s=1.2, max_time_s=10.0, gsm=gsm, ugv=slow))
    assert exact.prediction_cm is not None and slipping.prediction_cm is not None
    assert 0 < exact.prediction_cm["mean"] < 1.5
    assert slipping.prediction_cm["mean"] > 1.5 * exact.prediction_cm["mean"]
    off = run(RunConfig(scene, delay_s=1.2, max_time_s=4.0, gsm=None))
    assert off.prediction_cm is None
