"""A stored run as an MCAP recording, in the schemas and on the topics of the live
Foxglove view (:mod:`server.viz.messages`), so that a layout made live opens it too.

Each message's log time is its sample's time (Unix s as ns): the command's, for what a
control step estimated, sent and later learned (truth, delays); the run's start for
its map and ideal path; the capture for a recorded frame. A shell: it reads the run
store and writes through the SDK's MCAP writer.

A run may hold a million control steps (seven messages each): the recording is made
as a stream, never whole in memory. :func:`mcap_chunks` reads the rows a batch at a
time (:class:`server.run_reader.RunReader`) and yields the bytes the writer has finished
after each batch; the memory it needs is a batch's and a chunk's, whatever the run.
"""

from __future__ import annotations

import heapq
import io
from collections.abc import Generator, Iterator
from typing import Any

import foxglove
from foxglove.mcap import MCAPWriteOptions

from server.errors import NoRun
from server.run_reader import READ_BATCH, RunReader
from server.store import MAP, PLAN, RunStore, unpack_map, unpack_path
from server.viz import messages as fm
from server.viz.channels import Topics

RUN_TOPIC = "/run"
CHUNK_BYTES = 1024 * 1024  # of messages per MCAP chunk, before compression
# (time, 0 for a frame or 1 for a sample, the frame's JPEG or the sample's row)
_Event = tuple[float, int, bytes | dict[str, Any]]
RUN_SCHEMA: dict[str, Any] = {
    "title": "ispace.Run",
    "description": "The run's row in the run store (GET /api/runs/ID without its samples)",
    "type": "object",
    "properties": {
        "run_id": {"type": "integer"},
        "ugv_id": {"type": "string"},
        "goal_x": {"type": ["number", "null"]},
        "goal_y": {"type": ["number", "null"]},
        "started_at": {"type": "number"},
        "ended_at": {"type": ["number", "null"]},
        "end_state": {"type": ["string", "null"]},
        "metrics": {"type": ["object", "null"]},
    },
}


class Spool(io.RawIOBase):
    """The writer's output, handed on a piece at a time: the SDK's MCAP writer seeks
    back only to patch the header of the chunk it has just written, never before it, so
    every byte before the target of its last backward seek is final and can go.
    A write before what was handed on would be a writer that patches older records: it
    fails loudly (``io.UnsupportedOperation``) rather than yield a corrupt file."""

    def __init__(self) -> None:
        super().__init__()
        self._buf = bytearray()
        self._base = 0  # the offset of _buf[0] in the file
        self._pos = 0
        self._final = 0  # everything before it is final

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        at = self._pos - self._base
        if at < 0:
            raise io.UnsupportedOperation(
                f"the MCAP writer went back to offset {self._pos}, before the "
                f"{self._base} bytes already sent"
            )
        view = memoryview(data).cast("B")
        if at > len(self._buf):
            self._buf.extend(bytes(at - len(self._buf)))
        self._buf[at : at + len(view)] = view
        self._pos += len(view)
        return len(view)

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        end = self._base + len(self._buf)
        target = {io.SEEK_SET: offset, io.SEEK_CUR: self._pos + offset, io.SEEK_END: end + offset}
        to = target[whence]
        if to < self._pos:  # the patch of the chunk that starts at `to`
            self._final = max(self._final, to)
        self._pos = to
        return to

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def take(self, everything: bool = False) -> bytes:
        """The bytes that are final (all of them once the writer is closed)."""
        upto = len(self._buf) if everything else max(0, self._final - self._base)
        out = bytes(self._buf[:upto])
        del self._buf[:upto]
        self._base += upto
        return out


def mcap_chunks(
    reader: RunReader, run_id: int, batch: int = READ_BATCH, chunk_bytes: int = CHUNK_BYTES
) -> Generator[bytes, None, None]:
    """The stored run ``run_id`` as MCAP, in pieces as they are written: its row, run
    data (PLAN, MAP), samples and the frames it spans, in time order. NoRun if there is
    no such run (raised by the first ``next``). All of it is read in one snapshot of
    the file, whatever the server writes meanwhile."""
    with reader.snapshot():
        run = reader.run_row(run_id)
        if run is None:
            raise NoRun(f"no run {run_id}")
        yield from mcap_body(reader, run, batch, chunk_bytes)


def mcap_body(
    reader: RunReader,
    run: dict[str, Any],
    batch: int = READ_BATCH,
    chunk_bytes: int = CHUNK_BYTES,
) -> Generator[bytes, None, None]:
    """The run of row ``run`` as MCAP (as :func:`mcap_chunks`), read in the reader's
    current snapshot. The writer holds up to ``chunk_bytes`` of messages (uncompressed)
    before it compresses them as a chunk."""
    run_id = int(run["run_id"])
    t0, t1 = reader.span(run_id)
    spool = Spool()
    context = foxglove.Context()  # its own: a live server's channels stay out of it
    # One thread for compression: the export must leave the other core to the server.
    options = MCAPWriteOptions(compression_threads=0, chunk_size=chunk_bytes)
    writer = foxglove.open_mcap(spool, context=context, writer_options=options)
    topics = Topics(context)
    try:
        _write_head(topics, run, reader.run_data(run_id))
        ugv = str(run["ugv_id"])
        goal = None if run.get("goal_x") is None else (float(run["goal_x"]), float(run["goal_y"]))
        # Samples and frames, merged by time (each comes in time order already; a
        # frame before a sample of the same time, as the camera saw it first).
        frames: Iterator[_Event] = ((t, 0, jpeg) for t, jpeg in reader.frames(t0, t1))
        samples: Iterator[_Event] = ((float(s["t"]), 1, s) for s in reader.samples(run_id, batch))
        events = heapq.merge(frames, samples, key=lambda e: (e[0], e[1]))
        for n, (t, _, item) in enumerate(events, 1):
            if isinstance(item, bytes):
                topics.log(fm.CAMERA_TOPIC, fm.compressed_image(item, t), t)
            else:
                _sample(topics, ugv, goal, item, t)
            if n % batch == 0 and (piece := spool.take()):
                yield piece
        writer.write_metadata(
            "ispace.run", {k: "" if v is None else str(v) for k, v in run.items()}
        )
    finally:
        topics.close()
        writer.close()
    yield spool.take(everything=True)


def _write_head(topics: Topics, run: dict[str, Any], data: dict[str, tuple[float, bytes]]) -> None:
    """The run's row, its map and its ideal path, at the run's start."""
    ugv, started = str(run["ugv_id"]), float(run["started_at"])
    topics.log_json(RUN_TOPIC, RUN_SCHEMA, run, started)
    if MAP in data:
        t, packed = data[MAP]
        obstacles, free, resolution_m = unpack_map(packed)
        topics.log(fm.MAP_TOPIC, fm.map_grid(obstacles, free, resolution_m, t), t)
    if PLAN in data:
        t, packed = data[PLAN]
        topics.log(fm.ugv_topic(ugv, fm.IDEAL_PATH), fm.ideal_path(unpack_path(packed), t), t)


def _sample(
    topics: Topics,
    ugv: str,
    goal: tuple[float, float] | None,
    s: dict[str, Any],
    t: float,
) -> None:
    """One control step: its estimate and truth (poses and transforms), its command,
    its delays and where it steered."""
    for name, frame, keys in (
        (fm.POSE, fm.ugv_frame(ugv), ("est_x", "est_y", "est_theta")),
        (fm.TRUE_POSE, fm.truth_frame(ugv), ("true_x", "true_y", "true_theta")),
    ):
        x, y, theta = (s.get(k) for k in keys)
        if x is None or y is None or theta is None:
            continue
        topics.log(fm.ugv_topic(ugv, name), fm.pose_in_frame(x, y, theta, t), t)
        topics.log(fm.TF_TOPIC, fm.frame_transform(frame, x, y, theta, t), t)
    command = fm.command_json(
        int(s["seq"]), float(s["linear_x"]), float(s["angular_z"]), float(s["gain"]), t_sent=t
    )
    topics.log_json(fm.ugv_topic(ugv, fm.COMMAND), fm.COMMAND_SCHEMA, command, t)
    delays = fm.delays_json(
        s.get("loop_delay_s"),
        s.get("rtt_s"),
        s.get("camera_latency_s"),
        s.get("processing_s"),
        s.get("state"),
    )
    topics.log_json(fm.ugv_topic(ugv, fm.DELAYS), fm.DELAYS_SCHEMA, delays, t)
    ref_x, ref_y = s.get("ref_x"), s.get("ref_y")
    reference = None if ref_x is None or ref_y is None else (float(ref_x), float(ref_y))
    topics.log(fm.ugv_topic(ugv, fm.REFERENCE), fm.reference_scene(ugv, reference, goal, t), t)


def run_mcap(store: RunStore, run_id: int) -> bytes | None:
    """The stored run ``run_id`` as MCAP bytes, whole (for a short run: a test, a
    script); None if there is no such run."""
    with store.reader() as reader:
        try:
            return b"".join(mcap_chunks(reader, run_id))
        except NoRun:
            return None
