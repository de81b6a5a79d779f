"""The launcher's children: started at the priority asked for, and always stopped."""

import os

from experiments.launcher import Children, free_port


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
