"""A stored run as MCAP (server.viz.recording), read back with the ``mcap`` reader and
compared with the run store's samples."""

from __future__ import annotations

import math
import tracemalloc
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.actions import SampleRecord
from server.store import MAP, PLAN, RunStore, pack_map, pack_path
from server.viz.recording import mcap_chunks, run_mcap
from tests.foxglove_decode import grid_cells, read_mcap, yaw


def sample(run_id: int, k: int, t0: float, truth: bool = True) -> SampleRecord:
    """The k-th control step of a run that started at ``t0`` and drives along +x."""
    return SampleRecord(
        run_id=run_id,
        t=t0 + 1 + k / 15,
        seq=k + 1,
        t_capture=t0 + 1 + k / 15 - 0.01,
        est_x=0.5 + 0.01 * k,
        est_y=1.0,
        est_theta=0.1 * k,
        linear_x=0.2,
        angular_z=-0.05 * k,
        gain=1.0 - 0.01 * k,
        state="navigating",
        camera_latency_s=0.01,
        processing_s=0.002,
        loop_delay_s=0.03 if truth else None,
        rtt_s=0.02 if truth else None,
        true_x=0.5 + 0.01 * k + 0.002 if truth else None,
        true_y=1.001 if truth else None,
        true_theta=0.1 * k if truth else None,
        ref_x=0.9 + 0.01 * k,
        ref_y=1.0,
    )


@pytest.fixture
def store(tmp_path: Path):
    made = RunStore(tmp_path / "runs.sqlite3")
    yield made
    made.close()


def stored_run(store: RunStore, frames: bool = False) -> int:
    run_id = store.start_run("ugv1", (3.0, 1.0), (0.5, 1.0, 0.0))
    t0 = store.run(run_id)["started_at"]  # type: ignore[index]
    obstacles = np.zeros((6, 8), bool)
    obstacles[0, :] = True
    store.add_run_data(run_id, MAP, t0 + 0.5, pack_map(obstacles, ~obstacles, 0.5))
    path = np.column_stack((np.linspace(0.5, 3.0, 11), np.ones(11)))
    store.add_run_data(run_id, PLAN, t0 + 0.5, pack_path(path))
    for k in range(20):
        store.add_sample(sample(run_id, k, t0, truth=k % 4 != 3))  # some never acknowledged
        if frames and k % 3 == 0:
            store.add_frame(t0 + 1 + k / 15 - 0.01, b"\xff\xd8frame%d" % k)
    store.end_run(run_id, "arrived", {"samples": 20}, ended_at=t0 + 3)
    return run_id


def test_a_run_as_mcap_holds_every_control_step_as_stored(store: RunStore) -> None:
    run_id = stored_run(store)
    started = store.run(run_id)["started_at"]  # type: ignore[index]
    data = run_mcap(store, run_id)
    assert data is not None and data.startswith(b"\x89MCAP")
    topics = read_mcap(data)
    samples = store.samples(run_id)

    poses = topics["/ugv/ugv1/pose"]
    assert len(poses) == len(samples) == 20
    for (log_time, schema, pose), s in zip(poses, samples, strict=True):
        assert schema == "foxglove.PoseInFrame" and pose.frame_id == "world"
        assert log_time == round(s["t"] * 1e9)  # the log time is the sample's
        assert (pose.pose.position.x, pose.pose.position.y) == (s["est_x"], s["est_y"])
        assert yaw(pose.pose.orientation) == pytest.approx(s["est_theta"])

    acknowledged = [s for s in samples if s["true_x"] is not None]
    truths = topics["/ugv/ugv1/true_pose"]
    assert len(truths) == len(acknowledged) == 15
    for (_, _, pose), s in zip(truths, acknowledged, strict=True):
        assert (pose.pose.position.x, pose.pose.position.y) == (s["true_x"], s["true_y"])

    commands = [m for _, _, m in topics["/ugv/ugv1/command"]]
    assert [(c["seq"], c["linear_x"], c["angular_z"], c["gain"]) for c in commands] == [
        (s["seq"], s["linear_x"], s["angular_z"], s["gain"]) for s in samples
    ]
    delays = [m for _, _, m in topics["/ugv/ugv1/delays"]]
    assert [d["loop_delay_s"] for d in delays] == [s["loop_delay_s"] for s in samples]
    assert [d["rtt_s"] for d in delays] == [s["rtt_s"] for s in samples]

    references = [m for _, _, m in topics["/ugv/ugv1/reference"]]
    spheres = [{e.id: e.spheres[0].pose.position for e in scene.entities} for scene in references]
    assert [(p["ugv1/reference"].x, p["ugv1/reference"].y) for p in spheres] == [
        (s["ref_x"], s["ref_y"]) for s in samples
    ]
    assert all((p["ugv1/goal"].x, p["ugv1/goal"].y) == (3.0, 1.0) for p in spheres)

    # Estimate and truth are frames of the tree too.
    children = [tf.child_frame_id for _, _, tf in topics["/tf"]]
    assert children.count("ugv1") == 20 and children.count("ugv1/truth") == 15

    ((_, _, grid),) = topics["/map"]
    cells = grid_cells(grid)
    assert cells["obstacle"].shape == (6, 8) and cells["obstacle"][-1].all()  # the top row
    assert cells["obstacle"].sum() == 8 and grid.cell_size.x == 0.5
    ((_, schema, path),) = topics["/ugv/ugv1/ideal_path"]
    assert schema == "foxglove.PosesInFrame" and len(path.poses) == 11
    assert path.poses[-1].position.x == 3.0
    ((log_time, _, row),) = topics["/run"]
    assert row["run_id"] == run_id and row["end_state"] == "arrived"
    assert log_time == round(started * 1e9)
    assert "/camera" not in topics  # frame recording was off


def test_recorded_frames_are_in_the_run_s_recording(store: RunStore) -> None:
    run_id = stored_run(store, frames=True)
    topics = read_mcap(run_mcap(store, run_id) or b"")
    images = topics["/camera"]
    assert [m.data for _, _, m in images] == [b"\xff\xd8frame%d" % k for k in range(0, 20, 3)]
    assert all(schema == "foxglove.CompressedImage" for _, schema, _ in images)
    times = [t for t, _, _ in images]
    started = store.run(run_id)["started_at"]  # type: ignore[index]
    assert times == sorted(times) and math.isclose(times[0] / 1e9, started + 1 - 0.01)


def test_no_such_run(store: RunStore) -> None:
    assert run_mcap(store, 7) is None


def long_run(store: RunStore, steps: int) -> int:
    run_id = store.start_run("ugv1", (3.0, 1.0), (0.5, 1.0, 0.0))
    t0 = store.run(run_id)["started_at"]  # type: ignore[index]
    for k in range(steps):
        store.add_sample(sample(run_id, k, t0))
    store.end_run(run_id, "arrived", {})
    return run_id


def test_a_recording_is_sent_as_it_is_read(store: RunStore) -> None:
    """The export of a 1M-step run was built whole in memory (+1.53 GB)."""
    run_id = long_run(store, 3000)
    drawn: list[int] = []
    with store.reader() as reader:
        samples = reader.samples

        def counted(run: int, batch: int = 100) -> Iterator[dict[str, Any]]:
            for k, s in enumerate(samples(run, batch), 1):
                drawn.append(k)
                yield s

        reader.samples = counted  # type: ignore[method-assign]
        pieces, read_at = [], []
        for piece in mcap_chunks(reader, run_id, batch=100):
            pieces.append(piece)
            read_at.append(len(drawn))
    assert len(pieces) > 2 and read_at[0] < 3000  # a piece went before the last row came
    topics = read_mcap(b"".join(pieces))
    assert [m["seq"] for _, _, m in topics["/ugv/ugv1/command"]] == list(range(1, 3001))


@pytest.mark.slow
def test_a_recording_s_memory_does_not_grow_with_the_run(tmp_path: Path) -> None:
    peaks = []
    for steps in (400, 1600):
        store = RunStore(tmp_path / f"runs{steps}.sqlite3", flush_interval_s=3600)
        try:
            run_id = long_run(store, steps)
            with store.reader() as reader:
                tracemalloc.start()
                for _ in mcap_chunks(reader, run_id, batch=50, chunk_bytes=32 * 1024):
                    pass
                peaks.append(tracemalloc.get_traced_memory()[1])
                tracemalloc.stop()
        finally:
            store.close()
    assert peaks[1] < 1.3 * peaks[0], peaks  # 4 times the steps, not 4 times the memory


def test_an_export_reads_while_the_server_writes(store: RunStore) -> None:
    """The export holds no lock of the store's: a run starts and ends meanwhile."""
    run_id = long_run(store, 3000)
    with store.reader() as reader:
        chunks = mcap_chunks(reader, run_id, batch=100)
        first = next(chunks)
        other = store.start_run("ugv2", (1.0, 1.0), None)
        store.add_sample(sample(other, 0, 0.0))
        store.end_run(other, "arrived", {})
        rest = b"".join(chunks)
    topics = read_mcap(first + rest)
    assert len(topics["/ugv/ugv1/pose"]) == 3000 and "/ugv/ugv2/pose" not in topics
    assert store.run(other)["end_state"] == "arrived"  # type: ignore[index]
