"""The Session's acknowledgement handling over a slow command link, in virtual time."""

import pytest

from camera_sim.scenes import scene_by_name
from experiments.harness import Simulation
from experiments.run_types import RunConfig
from shared.delay import DelayModel, DelaySpec, OrderedLink


def one_way_command_link(delay_s: float, jitter_s: float) -> Simulation:
    """15 fps frames with no delay; commands ``delay_s`` +- ``jitter_s`` late on their
    way to the UGV, the acknowledgements back at once (netem on one direction)."""
    config = RunConfig(
        scene_by_name("several-boxes"),
        delay_s=delay_s,
        jitter_s=jitter_s,
        link="command",
        max_time_s=5.0,
        seed=2,
    )
    sim = Simulation(config)
    assert config.camera.fps == 15
    sim.agents[0].ack_link = OrderedLink(DelayModel(DelaySpec(), 0))
    return sim


def watched(sim: Simulation) -> list[tuple[float, float | None, float]]:
    """Run ``sim``; after each acknowledgement from t = 0 on: (the true loop delay of
    its command, the session's ``loop_delay_s``, the clock's uncertainty)."""
    out: list[tuple[float, float | None, float]] = []
    on_ack = sim.on_ack

    def watch(t, payload):
        agent, ack = payload
        on_ack(t, payload)
        if t < 0:
            return
        command = next(c for c in reversed(agent.commands) if c.seq == ack.seq)
        # One virtual clock for all: the truth is when the UGV applied it, less the
        # capture of the frame it was made from.
        truth = ack.t_apply - command.t_capture
        out.append((truth, agent.session.loop_delay_s, agent.session.clock.uncertainty_s))

    sim.on_ack = watch  # type: ignore[method-assign]
    sim.run()
    return out


@pytest.mark.parametrize("delay_s", [0.1, 0.3, 0.6])
def test_loop_delay_follows_each_acknowledgement_on_a_slow_command_link(delay_s):
    # Once the command link's one-way delay is over a frame (66.7 ms), every
    # acknowledgement comes in after newer commands went out: loop_delay_s used to be
    # measured only for an acknowledgement of the newest command, and stayed None.
    seen = watched(one_way_command_link(delay_s, jitter_s=0.1 * delay_s))
    assert len(seen) > 40
    for truth, measured, uncertainty in seen:
        assert measured is not None
        # What a two-way exchange cannot tell (all of the delay is one way) is within
        # the clock's uncertainty, half a round trip.
        assert abs(measured - truth) <= uncertainty + 1e-9
