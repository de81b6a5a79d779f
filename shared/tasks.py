"""How the process commands (``ispace ugv``, ``ispace camera``) run their tasks and end:
every task they start is over, its connection closed, before the event loop closes.

A task left pending when ``asyncio.run`` returns is cancelled by the loop's clean-up,
and a WebSocket send it was in the middle of is finalized after its connection is gone:
asyncio then printed a 20-line traceback ("aclose(): asynchronous generator is already
running") before the camera's one-line refusal of its token. A shell (asyncio).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Coroutine
from typing import Any


async def until_first_ends(*coros: Coroutine[Any, Any, Any]) -> None:
    """Run each coroutine as a task until the first one ends (returns or raises); then
    cancel the others and wait until each has ended. What the first raised is raised as
    it is (a ``TaskGroup`` would wrap it in an ``ExceptionGroup``, and the command's
    one-line error would become a traceback). Cancelled from outside (Ctrl-C), every
    task is cancelled and waited for too."""
    tasks = [asyncio.ensure_future(coro) for coro in coros]
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        await cancel_and_wait(*tasks)
    for task in tasks:
        failed = task in done and not task.cancelled() and task.exception()
        if failed:
            raise failed


async def cancel_and_wait(*tasks: asyncio.Future[Any] | None) -> None:
    """Cancel the tasks not yet done, and wait until all have ended, whatever they
    raise (the caller has its own reason to stop)."""
    pending = [task for task in tasks if task is not None]
    for task in pending:
        task.cancel()
    for task in pending:
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task


def run_until_interrupted(main: Coroutine[Any, Any, None]) -> None:
    """``asyncio.run(main)``; Ctrl-C ends it quietly, once ``main``'s tasks have ended.

    ``asyncio.run`` turns the first SIGINT into a cancellation of ``main`` and then into
    ``KeyboardInterrupt``; but if ``main`` was cancelled more than once by then (a
    cancellation inside it that arrived as the signal did), it raises the
    ``CancelledError`` itself, which nothing above caught: a traceback on Ctrl-C.
    """
    with contextlib.suppress(KeyboardInterrupt, asyncio.CancelledError):
        asyncio.run(main)
