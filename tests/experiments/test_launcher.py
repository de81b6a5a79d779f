"""The launcher's children: started at the priority asked for, and always stopped."""

import os

import pytest

from camera_sim.scenes import scene_by_name
from experiments.launcher import Children, LocalSystem, free_port
from shared.errors import InvalidParameter


def ugv_args() -> list[str]:
    # A UGV with no server keeps trying to connect: alive until it is stopped.
    server = f"ws://127.0.0.1:{free_port()}"
    return ["ugv", "--server", server, "--id", "u1", "--truth-port", str(free_port())]


def test_a_child_started_nice_runs_that_much_below_its_parent(tmp_path):
    base = os.getpriority(os.PRIO_PROCESS, 0)
    children = Children()
    try:
        plain = children.start(ugv_args(), dict(os.environ), tmp_path / "plain.log")
        niced = children.start(ugv_args(), dict(os.environ), tmp_path / "niced.log", nice=7)
        # Set between fork and exec: the child runs at it from its first instruction.
        assert os.getpriority(os.PRIO_PROCESS, plain.pid) == base
        assert os.getpriority(os.PRIO_PROCESS, niced.pid) == min(19, base + 7)
    finally:
        children.stop()
    assert plain.poll() is not None and niced.poll() is not None


def test_a_rig_above_the_server_is_refused_before_anything_starts():
    with pytest.raises(InvalidParameter, match="rig_nice must be >= 0"):
        LocalSystem(scene_by_name("several-boxes"), rig_nice=-5)
