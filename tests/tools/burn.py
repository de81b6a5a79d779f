"""A bounded CPU burner, to prove that the suite holds on a busy machine.

``python -m tests.tools.burn --seconds 900 --procs 2`` keeps two processes spinning
for at most 900 s (or until interrupted), each as busy as one core. Run it beside the
tests (``python -m tests.tools.burn --seconds 900 & python -m pytest -m integration``)
and the tests meet two competitors for the machine's two cores. It always ends: the
bound is the point, so that a forgotten burner never outlives the run it was for.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import signal
import sys
import time

MAX_SECONDS = 3600.0  # a burner is for one test run, not for ever


def spin(until: float) -> None:
    """Busy arithmetic until the monotonic clock reaches ``until``."""
    x = 0
    while time.monotonic() < until:
        for _ in range(10_000):
            x = (x * 1_103_515_245 + 12_345) & 0xFFFFFFFF


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.tools.burn", description=__doc__)
    parser.add_argument("--seconds", type=float, required=True, help="how long to burn")
    parser.add_argument("--procs", type=int, default=2, help="busy processes (default 2)")
    args = parser.parse_args(argv)
    if not 0 < args.seconds <= MAX_SECONDS:
        parser.error(f"--seconds must be in (0, {MAX_SECONDS:.0f}]")
    if not 1 <= args.procs <= 64:
        parser.error("--procs must be in [1, 64]")
    until = time.monotonic() + args.seconds
    workers = [multiprocessing.Process(target=spin, args=(until,)) for _ in range(args.procs)]
    for w in workers:
        w.start()

    def stop(signum: int, frame: object) -> None:
        for w in workers:
            w.terminate()
        sys.exit(128 + signum)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(
        f"burning {args.procs} processes for {args.seconds:.0f} s (pid {os.getpid()})",
        file=sys.stderr,
        flush=True,
    )
    for w in workers:
        w.join()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
