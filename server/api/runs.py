"""The stored runs: the list (a page at a time) and one run as JSON, CSV or MCAP.

A run may hold a million control steps, so a run is never read whole: it is streamed,
a batch of rows at a time, from a read-only connection of its own
(:class:`server.run_reader.RunReader`), which never waits for the store's writer. A short
run is read and encoded on worker threads (the event loop only passes the bytes on); a
long one by a child process (``ispace runs export ID --FORMAT -``, niced), whose CPU
work cannot hold the GIL the frame loop needs; those are made one at a time, another
meanwhile refused with ``export_busy`` (409).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import weakref
from collections.abc import AsyncIterator, Generator, Iterator
from pathlib import Path as FilePath
from typing import TYPE_CHECKING, Annotated, Any, Literal
from urllib.parse import urlencode

import anyio.to_thread
from fastapi import APIRouter, Path, Query, Response
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import RuntimeDep
from server.api.errors import error_responses
from server.errors import ExportBusy, NoRun, StoreUnavailable
from server.run_formats import csv_chunks, json_chunks
from server.run_reader import MAX_RUN_ID, RunReader
from shared.ids import UGV_ID_PATTERN

if TYPE_CHECKING:
    from server.runtime import ServerRuntime

# Under /api: the token dependency is the parent router's (server.app).
router = APIRouter(prefix="/runs", tags=["runs"])
MCAP_MEDIA_TYPE = "application/x-mcap"  # MCAP has no registered media type
# SQLite's INTEGER is 64-bit: a larger id cannot name a run.
RunId = Annotated[int, Path(ge=1, le=MAX_RUN_ID, description="a run's id", examples=[1])]
DEFAULT_PAGE, MAX_PAGE = 100, 1000  # runs per page of the list
# A run longer than this (control steps) is exported by a child process, niced below
# the server: made in the server's process, even on worker threads, its Python work
# contends with the frame loop for the GIL (a 1M-step MCAP export stalled /healthz up to
# 0.65 s, and the run going on 0.95 s). Shorter runs (2000 steps: 2 minutes at 15 fps)
# are made on worker threads; MCAP costs ten times what JSON and CSV do per step.
IN_PROCESS_STEPS = {"json": 20_000, "csv": 20_000, "mcap": 2_000}
EXPORT_NICE = 10
PIPE_READ_BYTES = 256 * 1024


# A run's row and its samples are the store's columns, which grow between releases: the
# models are open (extra="allow"), so a column added to the store is passed through, not
# dropped, before it is documented here.
class _Row(BaseModel):
    model_config = ConfigDict(extra="allow")


class RunRow(_Row):
    run_id: int
    ugv_id: str
    goal_x: float | None
    goal_y: float | None
    start_x: float | None
    start_y: float | None
    start_theta: float | None
    started_at: float = Field(description="Unix time, s")
    ended_at: float | None = Field(description="Unix time, s; null while the run goes on")
    end_state: str | None = Field(description="arrived, unreachable, cancelled, ...")
    metrics: dict[str, Any] | None = Field(
        description="the run's end metrics (duration, distance error, ...)"
    )


class RunSummary(RunRow):
    samples: int = Field(description="how many control steps are stored")


class Sample(_Row):
    """One control step (the store's columns)."""

    run_id: int
    t: float
    seq: int | None
    est_x: float | None
    est_y: float | None
    est_theta: float | None
    linear_x: float | None
    angular_z: float | None
    loop_delay_s: float | None
    rtt_s: float | None
    gain: float | None
    true_x: float | None
    true_y: float | None
    true_theta: float | None
    state: str | None
    processing_s: float | None
    camera_latency_s: float | None
    ref_x: float | None = Field(None, description="the reference point steered to, m")
    ref_y: float | None = None


class RunDetail(RunRow):
    samples: list[Sample]


@router.get("", response_model=list[RunSummary], responses=error_responses(503))
def runs(
    runtime: RuntimeDep,
    response: Response,
    limit: Annotated[
        int, Query(ge=1, le=MAX_PAGE, description=f"runs per page (at most {MAX_PAGE})")
    ] = DEFAULT_PAGE,
    before: Annotated[
        int | None,
        Query(
            ge=1,
            le=MAX_RUN_ID,
            description="only runs of lower ids: the next page begins below the last id of "
            'this one (the `Link: rel="next"` header gives it)',
        ),
    ] = None,
    ugv_id: Annotated[
        str | None, Query(pattern=UGV_ID_PATTERN, description="only this UGV's runs")
    ] = None,
) -> list[RunSummary]:
    """The stored runs, newest first, with their sample counts and end metrics: a page
    of ``limit`` (100 by default). When there are more, the ``Link`` header (RFC 8288)
    gives the next page, ``rel="next"``."""
    page = runtime.store.runs(limit=limit + 1, before=before, ugv_id=ugv_id)
    if len(page) > limit:
        page = page[:limit]
        query = {"limit": limit, "before": page[-1]["run_id"]}
        if ugv_id is not None:
            query["ugv_id"] = ugv_id
        response.headers["Link"] = f'</api/runs?{urlencode(query)}>; rel="next"'
    return [RunSummary.model_validate(row) for row in page]


@router.get(
    "/{run_id}",
    # JSON, CSV or MCAP, so the route answers with the row as it is; the document
    # shows it as a RunDetail (the contract test checks that it is one).
    response_model=None,
    responses={
        200: {
            "description": "The run and its samples (JSON), its samples as CSV, or the "
            "run as an MCAP recording in Foxglove's schemas (docs/foxglove.md); streamed",
            "model": RunDetail,
            "content": {
                "text/csv": {"schema": {"type": "string"}},
                MCAP_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}},
            },
        },
        **error_responses(404, 409, 503),
    },
)
def run(
    run_id: RunId, runtime: RuntimeDep, format: Literal["json", "csv", "mcap"] = "json"
) -> StreamingResponse:
    """One run: JSON (its row and samples), CSV (its samples) or MCAP (a recording).
    A long run's is made by a child process, one at a time: 409 ``export_busy`` while
    another is being made."""
    with runtime.store.reader() as reader:  # it sees every sample buffered until now
        row = reader.run_row(run_id)
        if row is None:
            raise NoRun(f"no run {run_id}")
        steps = reader.sample_count(run_id)
    if steps > IN_PROCESS_STEPS[format]:
        body = _in_child(runtime, run_id, format)
    else:
        body = _in_threads(runtime, run_id, format, row)
    if format == "mcap":
        disposition = f'attachment; filename="run-{run_id}.mcap"'
        return StreamingResponse(
            body, media_type=MCAP_MEDIA_TYPE, headers={"Content-Disposition": disposition}
        )
    media = "text/csv; charset=utf-8" if format == "csv" else "application/json"
    return StreamingResponse(body, media_type=media)


def export_argv(db: FilePath, run_id: int, format: str) -> list[str]:
    """The child process that exports a long run: ``ispace runs export`` to its stdout,
    below the server in priority."""
    return [
        sys.executable, "-m", "ispace_cli", "runs", "export", str(run_id),
        f"--{format}", "-", "--nice", str(EXPORT_NICE), "--db", str(db.resolve()),
    ]  # fmt: skip


def _in_child(runtime: ServerRuntime, run_id: int, format: str) -> AsyncIterator[bytes]:
    """The run exported by a child process (``export_argv``), its output passed on as it
    comes. Its failure to start is this request's error (503), not a cut-off stream."""
    if not runtime.export_slot.acquire(blocking=False):
        raise ExportBusy(
            "another long run is being exported, and the server makes one such export at "
            "a time (it leaves the UGVs their memory and CPU); try again when it is done"
        )
    export = _Export(runtime.export_slot)
    try:
        export.process = subprocess.Popen(
            export_argv(runtime.store.path, run_id, format),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            bufsize=0,
        )
        chunks = _piped(export.process, run_id)
        first = next(chunks, b"")
    except BaseException:
        export.close()
        raise
    return _streamed(_after(first, chunks), export)


def _in_threads(
    runtime: ServerRuntime, run_id: int, format: str, row: dict[str, Any]
) -> AsyncIterator[bytes]:
    """A short run's export, made a batch at a time on worker threads."""
    export = _Export(None)
    export.reader = reader = runtime.store.reader()
    if format == "mcap":
        from server.viz.recording import mcap_chunks  # the Foxglove SDK, when asked for

        return _streamed(mcap_chunks(reader, run_id), export)
    if format == "csv":
        return _streamed(_snapshot(reader, csv_chunks(reader.samples(run_id))), export)
    return _streamed(_snapshot(reader, json_chunks(row, reader.samples(run_id))), export)


class _Export:
    """What one streamed run holds (its reader or its child process, and the slot if it
    has one), given back once: when the stream ends, fails or is cut off, or is never
    started at all (a client that left before it began: then when it is collected)."""

    def __init__(self, slot: threading.BoundedSemaphore | None) -> None:
        self.reader: RunReader | None = None
        self.process: subprocess.Popen[bytes] | None = None
        self._slot = slot
        self._lock = threading.Lock()
        self._closed = False

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            if self.reader is not None:
                self.reader.close()
            if self.process is not None:
                if self.process.poll() is None:
                    self.process.kill()  # a client that left: the rest is not wanted
                self.process.wait()
                for pipe in (self.process.stdout, self.process.stderr):
                    if pipe is not None:
                        pipe.close()
        finally:
            if self._slot is not None:
                self._slot.release()


def _piped(process: subprocess.Popen[bytes], run_id: int) -> Generator[bytes, None, None]:
    """The child's output as it comes; StoreUnavailable (with its one line) if it fails."""
    assert process.stdout is not None and process.stderr is not None
    while chunk := process.stdout.read(PIPE_READ_BYTES):  # unbuffered: what is there
        yield chunk
    if process.wait() != 0:
        said = process.stderr.read().decode(errors="replace").strip().splitlines()
        why = said[-1] if said else f"it exited with status {process.returncode}"
        raise StoreUnavailable(f"the export of run {run_id} failed: {why}")


def _after(first: bytes, rest: Generator[bytes, None, None]) -> Generator[bytes, None, None]:
    try:
        yield first
        yield from rest
    finally:
        rest.close()


def _snapshot(reader: RunReader, chunks: Iterator[bytes]) -> Generator[bytes, None, None]:
    """``chunks``, all read in one snapshot of the store (the row agrees with them)."""
    with reader.snapshot():
        yield from chunks


def _streamed(chunks: Generator[bytes, None, None], export: _Export) -> AsyncIterator[bytes]:
    """``chunks`` for a StreamingResponse, each made on a worker thread: the event loop
    (the UGVs' frames and commands, /healthz) only passes the bytes on."""

    async def body() -> AsyncIterator[bytes]:
        try:
            while True:
                # Not abandoned on cancellation: a cut-off client waits for the batch
                # under way, so that nothing else runs the generator meanwhile.
                piece = await anyio.to_thread.run_sync(next, chunks, None)
                if piece is None:
                    return
                if piece:
                    yield piece
        finally:
            chunks.close()
            export.close()

    stream = body()
    weakref.finalize(stream, export.close)
    return stream
