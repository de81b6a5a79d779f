"""The loop through a tilted camera: seen in perspective, rectified by the calibration."""

from __future__ import annotations

from camera_sim.perspective import Perspective
from camera_sim.scenes import scene_by_name
from experiments.harness import run
from experiments.run_types import RunConfig
from server.control.gsm import GsmOptions


def test_a_run_through_a_tilted_camera_meets_the_papers_targets():
    """The paper's figures at 0.3 s of delay (mean 1 cm, max under 5 cm; we hold mean
    under 2 cm) still hold when the camera sees the workspace as a trapezoid and the
    server gets frames rectified with the mount's calibration."""
    config = RunConfig(
        scene_by_name("several-boxes"),
        delay_s=0.3,
        gsm=GsmOptions(schedule=True, predict=True),
        mount=Perspective.tilted(),
    )
    result = run(config)
    assert result.arrived and not result.collided
    assert result.distance_error_cm["mean"] < 2.0
    assert result.distance_error_cm["max"] < 5.0
