"""The harness drives the glue the server runs: the same frames and acknowledgements
through the live runtime (in process) and through the harness give the same commands
and the same sample records, for one UGV and for a fleet."""

import asyncio
import json
import math
from dataclasses import dataclass

from camera_sim.camera import Camera
from camera_sim.scenes import builtin_scenario, scene_by_name, scene_from_scenario
from experiments.harness import Simulation, fleet_simulation
from experiments.run_types import RunConfig
from server.control.gsm import GsmOptions
from server.pose_gate import GateMode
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
    # The frames' UGV drives its arc whatever it is sent: bounded by its top speed.
    gsm = GsmOptions(schedule=True, predict=True)
    sim = Simulation(RunConfig(scene, gsm=gsm, pose_gate=GateMode.TOP_SPEED))
    clock = Clock()
    settings = ServerSettings(
        token="t", db_path=tmp_path / "runs.sqlite3", gsm=True, predict=True, pose_gate="top_speed"
    )
    runtime = ServerRuntime(settings, clock=clock)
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
            await runtime.world_settled()  # the simulation's job lands within its frame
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


def fleet_frames(camera: Camera, starts, n: int):
    """Two UGVs with markers, each creeping from its start toward the other."""
    for k in range(n):
        poses = [
            ((x + 0.01 * k * math.cos(th), y + 0.01 * k * math.sin(th), th), marker)
            for marker, (x, y, th) in enumerate(starts)
        ]
        yield k + 1, camera.jpeg_ugvs(poses)


def test_a_fleet_gets_the_same_commands_samples_and_runs_from_both(tmp_path):
    """Two UGVs under one camera: the runtime's frame loop (its fleet glue, each UGV's
    session and its live world) and the simulation give each UGV the same commands,
    the same samples and the same run record."""
    spec = builtin_scenario("fleet-corridor")
    scene = scene_from_scenario(spec)
    config = RunConfig(scene, gsm=GsmOptions(schedule=True, predict=True))
    sim = fleet_simulation(spec, config)
    camera = Camera(scene, config.camera, seed=config.seed)  # the simulation's twin
    empty = camera.jpeg_of(camera.empty_frame())  # the image the simulation mapped
    clock = Clock()
    runtime = ServerRuntime(
        ServerSettings(token="t", db_path=tmp_path / "runs.sqlite3", gsm=True, predict=True),
        clock=clock,
    )
    outboxes = [Outbox(), Outbox()]
    links = [
        runtime.ugv_connected(a.ugv_id, box, marker=a.entry.marker)
        for a, box in zip(sim.agents, outboxes, strict=True)
    ]
    source = runtime.new_camera_source()
    ugv_live = [CommandIntake(), CommandIntake()]
    ugv_sim = [CommandIntake(), CommandIntake()]
    starts = [a.entry.start for a in sim.agents]

    async def main() -> None:
        await runtime.upload_workspace(empty)
        for seq, jpeg in fleet_frames(camera, starts, 45):
            t_capture = clock.t
            now = t_capture + CAMERA_S
            clock.t = now
            await runtime.on_frame(encode_frame(seq, t_capture, jpeg), None, source)
            await runtime.world_settled()
            sim.on_frame(now, (seq, t_capture, jpeg))
            if seq == 2:
                for a in sim.agents:
                    await runtime.set_goal(a.ugv_id, a.entry.goal_xy)
                sim.on_goal(now, None)
            arrival = now + COMMAND_S
            acks = []
            for k, a in enumerate(sim.agents):
                live, simulated = outboxes[k].sent[-1], a.commands[-1]
                acks.append(
                    (
                        ugv_live[k].take(live, arrival, (0.3, 0.3, 0.0)),
                        ugv_sim[k].take(simulated, arrival, (0.3, 0.3, 0.0)),
                    )
                )
            clock.t = arrival + COMMAND_S
            for link, a, (ack_live, ack_sim) in zip(links, sim.agents, acks, strict=True):
                runtime.on_ack(link, ack_live)
                sim.on_ack(clock.t, (a, ack_sim))
            clock.t = t_capture + 1.0 / FPS

    try:
        asyncio.run(main())
        for k, a in enumerate(sim.agents):
            assert len(outboxes[k].sent) == len(a.commands) == 45
            assert outboxes[k].sent == a.commands, a.ugv_id
            assert len([c for c in a.commands if c.linear_x != 0.0]) > 10, a.ugv_id
        # The fleet glue was at work: each UGV saw the other as a peer.
        assert all(link.navigator.peers for link in links)
        for link, a in zip(links, sim.agents, strict=True):
            link.end_run("cancelled", clock.t)
            a.session.end_run("cancelled", clock.t)
        runtime.finish_runs(force=True)
        sim._store_ready(clock.t, force=True)
        for a in sim.agents:
            stored = runtime.store.samples(a.run_id)
            records = [r.as_dict() for r in a.records]
            assert len(stored) == len(records) > 20, a.ugv_id
            for row, record in zip(stored, records, strict=True):
                record.pop("t_capture")
                row.pop("processing_s"), record.pop("processing_s")
                assert row == record, a.ugv_id
            assert runtime.store.run(a.run_id)["end_state"] == "cancelled"
    finally:
        runtime.close()
