"""The harness drives the glue the server runs: the same frames and acknowledgements
through the live runtime (in process) and through the harness give the same commands
and the same sample records."""

import asyncio
import json
from dataclasses import dataclass

from camera_sim.camera import Camera
from camera_sim.scenes import scene_by_name
from experiments.harness import RunConfig, Simulation
from server.control.gsm import GsmOptions
from server.runtime import ServerRuntime
from server.settings import ServerSettings
from shared.wire import CommandMsg, encode_frame
from ugv_client.intake import CommandIntake

FPS = 15.0
CAMERA_S = 0.1  # camera link, one way
COMMAND_S = 0.05  # command link, each way


@dataclass
class Clock:
    t: float = 1000.0

    def __call__(self) -> float:
        return self.t


class Outbox:
    def __init__(self) -> None:
        self.sent: list[CommandMsg] = []

    def put_latest(self, slot: str, data: str) -> None:
        self.sent.append(CommandMsg.model_validate(json.loads(data)))

    def drop(self, reason: str, kind: str) -> None:
        raise AssertionError(f"dropped: {reason}")


def frames(n: int):
    """A UGV driving a gentle arc from the scene's start, seen at 15 fps."""
    scene = scene_by_name("several-boxes")
    camera = Camera(scene, seed=3)
    x, y, theta = scene.start
    for k in range(n):
        yield k + 1, camera.jpeg((x + 0.012 * k, y + 0.002 * k * k / 10, theta + 0.01 * k))


def test_the_same_frames_give_the_same_commands_and_samples(tmp_path):
    scene = scene_by_name("several-boxes")
    sim = Simulation(RunConfig(scene, gsm=GsmOptions(schedule=True, predict=True)))
    clock = Clock()
    runtime = ServerRuntime(
        ServerSettings(token="t", db_path=tmp_path / "runs.sqlite3", gsm=True, predict=True),
        clock=clock,
    )
    outbox = Outbox()
    link = runtime.ugv_connected("ugv1", outbox)
    source = runtime.new_camera_source()
    ugv_live, ugv_sim = CommandIntake(), CommandIntake()  # the UGV's, one per side

    async def main() -> None:
        for seq, jpeg in frames(60):
            t_capture = clock.t
            now = t_capture + CAMERA_S
            clock.t = now
            await runtime.on_frame(encode_frame(seq, t_capture, jpeg), None, source)
            sim.on_frame(now, (seq, t_capture, jpeg))
            if seq == 2:  # once the UGV has been seen: the goal, planned at once
                await runtime.set_goal("ugv1", scene.goal_xy)
                sim.on_goal(now, scene.goal_xy)
            # Each side's new command reaches its UGV, whose acknowledgement comes back.
            live, simulated = outbox.sent[-1], sim.commands[-1]
            arrival = now + COMMAND_S
            ack_live = ugv_live.take(live, arrival, (0.3, 0.3, 0.0))
            ack_sim = ugv_sim.take(simulated, arrival, (0.3, 0.3, 0.0))
            clock.t = arrival + COMMAND_S
            runtime.on_ack(link, ack_live)
            sim.on_ack(clock.t, (sim.agents[0], ack_sim))
            clock.t = t_capture + 1.0 / FPS

    try:
        asyncio.run(main())
        assert len(outbox.sent) == len(sim.commands) == 60
        for live, simulated in zip(outbox.sent, sim.commands, strict=True):
            assert live == simulated
        moving = [c for c in outbox.sent if c.linear_x != 0.0]
        assert len(moving) > 20 and outbox.sent[-1].ack_seq is not None
        runtime.finish_runs(force=True)
        sim._store_ready(clock.t, force=True)
        stored = runtime.store.samples(1)
        records = [r.as_dict() for r in sim.records]
        assert len(stored) == len(records) > 20
        for row, record in zip(stored, records, strict=True):
            record.pop("t_capture")
            row.pop("processing_s"), record.pop("processing_s")  # the shell's own timing
            assert row == record
    finally:
        runtime.close()
