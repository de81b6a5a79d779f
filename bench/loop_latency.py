"""Loop latency of the real networked system on loopback, with no injected delay.

    python -m bench.loop_latency [--seconds 20] [--scenario FILE]
    python -m bench.loop_latency --ugvs 4 [--seconds 20]
    python -m bench.loop_latency --foxglove [--repeat 3] [--seconds 20] [--scenario FILE]

Starts the server, the UGV and the camera as processes, drives to the scene's goal, and
reads every control step from the run store. It does so twice in one run: in the still
default scene (the baseline) and in a live scene whose movers keep the field replanning
(the built-in ``patrol`` scenario, or ``--scenario``), and prints the ratio of the two.

* processing: the server's time from a frame received to its command sent;
* end to end: from the frame's capture (camera clock) to the command applied at the
  UGV (UGV clock; one machine, so one clock).

Targets at 320 x 240 and 15 fps: processing <= 2 ms p99, end to end <= 10 ms p99. The
baseline beside them is the frame period (66.7 ms), the budget one cycle has.

With ``--ugvs N`` it measures a fleet instead: N UGV processes under one camera in the
built-in ``fleet-swap`` scene (640 x 480, a marker each), swapping corners, against one
UGV with a marker in the same scene, in the same run. A frame's processing is then from
the frame received to the last of its N commands sent (the largest of its UGVs'); the
target is p99 <= 2x that of one UGV.

With ``--foxglove`` it measures what a Foxglove viewer costs the loop: the live scene
twice in one run, first with the server's Foxglove port off, then with it on and a
protocol client subscribed to every channel (camera, map, fields, poses, ...), reading
all it is sent (``--repeat N``: N such pairs, alternated); the target is a processing
p99 ratio near 1.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from camera_sim.scenes import SCENARIO_DIR
from experiments.launcher import free_port
from experiments.rig import System


class Subscriber(threading.Thread):
    """A Foxglove protocol client that subscribes to every channel advertised and
    reads everything it is sent, as a viewer with every panel open would."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.messages = 0
        self.bytes = 0
        self.stop = threading.Event()
        self.ready = threading.Event()

    def run(self) -> None:
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        offered = [Subprotocol("foxglove.websocket.v1"), Subprotocol("foxglove.sdk.v1")]
        with connect(self.url, subprotocols=offered, proxy=None, max_size=None) as ws:
            next_id = 1
            while not self.stop.is_set():
                try:
                    message = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(message, str):
                    op = json.loads(message)
                    if op["op"] == "advertise":
                        subs = []
                        for channel in op["channels"]:
                            subs.append({"id": next_id, "channelId": channel["id"]})
                            next_id += 1
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        self.ready.set()
                elif message[0] == 1:  # messageData
                    self.messages += 1
                    self.bytes += len(message)


def measure(
    seconds: float, scenario: Path | None, foxglove: bool = False
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The samples of one run of ``seconds``, and the UGV's status at its end; with
    ``foxglove``, a Foxglove subscriber on every channel meanwhile (what it read, in
    the status under ``foxglove``)."""
    with tempfile.TemporaryDirectory() as tmp:
        system = System(Path(tmp), scenario=scenario)
        subscriber = None
        if foxglove:
            port = free_port()
            system.env["ISPACE_SERVER_FOXGLOVE_PORT"] = str(port)
            subscriber = Subscriber(f"ws://127.0.0.1:{port}/?token={system.token}")
        try:
            system.start_all()
            system.upload()
            if subscriber is not None:
                subscriber.start()
                if not subscriber.ready.wait(30):
                    raise RuntimeError("the Foxglove subscriber got no channels")
            run_id = system.set_goal()["run_id"]
            time.sleep(seconds)
            status = system.status()
            run = system.http.get(f"/api/runs/{run_id}", headers=system.auth).json()
        finally:
            if subscriber is not None:
                subscriber.stop.set()
                subscriber.join(timeout=5)
            system.close()
    if subscriber is not None:
        status["foxglove"] = {"messages": subscriber.messages, "bytes": subscriber.bytes}
    return run["samples"], status


def _p99(samples: list[dict[str, Any]], key: str) -> float:
    return float(np.percentile([1e3 * s[key] for s in samples if s[key] is not None], 99))


def foxglove_main(seconds: float, scenario: Path, repeat: int) -> None:
    """Runs without and with a subscriber, alternated ``repeat`` times (so that the
    machine's moods fall on both alike); the table pools each condition's steps."""
    without: list[dict[str, Any]] = []
    with_fox: list[dict[str, Any]] = []
    ratios, messages, size = [], 0, 0
    for _ in range(repeat):
        a, _ = measure(seconds, scenario)
        b, status = measure(seconds, scenario, foxglove=True)
        without += a
        with_fox += b
        messages += status["foxglove"]["messages"]
        size += status["foxglove"]["bytes"]
        ratios.append(_p99(b, "processing_s") / _p99(a, "processing_s"))
    print(
        f"live scene {scenario.stem}, {repeat} x {seconds:.0f} s each way, 15 fps, 320 x 240: "
        f"{len(without)} control steps without a Foxglove subscriber, {len(with_fox)} with one "
        f"on every channel ({messages} messages, {size / 1e6:.1f} MB); processing p99 "
        f"ratio of each pair: {', '.join(f'{r:.2f}' for r in ratios)}\n"
    )
    print(
        "| measure | without p50 (ms) | without p99 (ms) | with p50 (ms) | with p99 (ms) "
        "| p99 with / without |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for name, key in (
        ("server processing", "processing_s"),
        ("end to end (capture to applied)", "loop_delay_s"),
    ):
        a = 1e3 * np.array([s[key] for s in without if s[key] is not None])
        b = 1e3 * np.array([s[key] for s in with_fox if s[key] is not None])
        a50, a99 = np.percentile(a, [50, 99])
        b50, b99 = np.percentile(b, [50, 99])
        print(f"| {name} | {a50:.2f} | {a99:.2f} | {b50:.2f} | {b99:.2f} | {b99 / a99:.2f} |")


def measure_fleet(
    seconds: float, n: int, rig_nice: int = 0
) -> tuple[list[float], list[float], int]:
    """Per frame of a run of ``n`` UGVs under one camera: processing (frame received to
    its last command sent) and end to end (the largest of its UGVs'), in ms; and the
    replans the UGVs made."""
    from camera_sim.scenes import builtin_scenario, scene_from_scenario
    from experiments.launcher import LocalSystem, UGVLaunch, fleet_of

    spec = builtin_scenario("fleet-swap")
    spec = spec.model_copy(update={"ugvs": spec.ugvs[:n]})
    ugvs = [UGVLaunch(u.ugv_id, u.start, k) for k, u in enumerate(fleet_of(spec))]
    system = LocalSystem(
        scene_from_scenario(spec), prefix="ispace-bench-", ugvs=ugvs, rig_nice=rig_nice
    )
    try:
        with system.client() as http:
            system.prepare(http)
            runs = []
            for entry in spec.ugvs:
                r = http.post(
                    f"/api/ugvs/{entry.id}/goal", json={"x": entry.goal[0], "y": entry.goal[1]}
                )
                r.raise_for_status()
                runs.append(r.json()["run_id"])
            time.sleep(seconds)
            listed = http.get("/api/ugvs").json()["ugvs"]
            samples = [s for k in runs for s in http.get(f"/api/runs/{k}").json()["samples"]]
    finally:
        system.stop()
    frames: dict[float, tuple[float, float]] = {}
    for s in samples:
        if s["processing_s"] is None or s["loop_delay_s"] is None:
            continue
        # The frame's capture time (samples keep when the command went out, and how
        # old the frame was then): the same for all of a frame's UGVs, to rounding.
        frame = round(s["t"] - s["camera_latency_s"], 4)
        p0, e0 = frames.get(frame, (0.0, 0.0))
        frames[frame] = (max(p0, s["processing_s"]), max(e0, s["loop_delay_s"]))
    replans = sum((u.get("live") or {}).get("replans", 0) for u in listed)
    return [1e3 * p for p, _ in frames.values()], [1e3 * e for _, e in frames.values()], replans


def fleet_main(seconds: float, n: int, rig_nice: int = 0) -> None:
    one_p, one_e, one_r = measure_fleet(seconds, 1, rig_nice)
    many_p, many_e, many_r = measure_fleet(seconds, n, rig_nice)
    rig = f", the simulated camera and UGVs at nice {rig_nice}" if rig_nice else ""
    print(
        f"fleet-swap at 640 x 480, 15 fps, {seconds:.0f} s each{rig}: 1 UGV ({len(one_p)} "
        f"frames, {one_r} replans) against {n} UGVs ({len(many_p)} frames, {many_r} replans)\n"
    )
    print(
        f"| measure, per frame | 1 UGV p50 (ms) | 1 UGV p99 (ms) | {n} UGVs p50 (ms) "
        f"| {n} UGVs p99 (ms) | p99 ratio | target |"
    )
    print("|---|---:|---:|---:|---:|---:|---|")
    for name, a, b, target in (
        ("server processing", one_p, many_p, "ratio <= 2"),
        ("end to end (capture to applied)", one_e, many_e, "-"),
    ):
        a50, a99 = np.percentile(a, [50, 99])
        b50, b99 = np.percentile(b, [50, 99])
        print(
            f"| {name} | {a50:.2f} | {a99:.2f} | {b50:.2f} | {b99:.2f} | {b99 / a99:.2f} "
            f"| {target} |"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--scenario", type=Path, default=SCENARIO_DIR / "patrol.json")
    p.add_argument("--ugvs", type=int, default=None, help="measure a fleet of N (2-16)")
    p.add_argument(
        "--rig-nice",
        type=int,
        default=0,
        help="with --ugvs: run the simulated camera and UGVs this much below the server in "
        "priority (real ones have processors of their own)",
    )
    p.add_argument(
        "--foxglove",
        action="store_true",
        help="measure the loop without and with a Foxglove subscriber on every channel",
    )
    p.add_argument(
        "--repeat", type=int, default=1, help="with --foxglove: pairs of runs to alternate"
    )
    args = p.parse_args()
    if args.foxglove:
        foxglove_main(args.seconds, args.scenario, args.repeat)
        return
    if args.ugvs is not None:
        fleet_main(args.seconds, args.ugvs, args.rig_nice)
        return
    still, _ = measure(args.seconds, None)
    samples, status = measure(args.seconds, args.scenario)
    live = status.get("live") or {}
    print(
        f"still scene: {len(still)} control steps; live scene {args.scenario.stem}: "
        f"{len(samples)} control steps, {live.get('replans', 0)} replans "
        f"(re-solve {live.get('replan_ms')}); {args.seconds:.0f} s each, 15 fps, 320 x 240\n"
    )
    print(
        "| measure | still p50 (ms) | still p99 (ms) | live p50 (ms) | live p99 (ms) "
        "| live max (ms) | p99 live / still | target p99 (ms) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, key, target in (
        ("server processing", "processing_s", "2 (still), 1.5x still (live)"),
        ("end to end (capture to applied)", "loop_delay_s", "10 (still)"),
    ):
        a = 1e3 * np.array([s[key] for s in still if s[key] is not None])
        b = 1e3 * np.array([s[key] for s in samples if s[key] is not None])
        a50, a99 = np.percentile(a, [50, 99])
        b50, b99 = np.percentile(b, [50, 99])
        print(
            f"| {name} | {a50:.2f} | {a99:.2f} | {b50:.2f} | {b99:.2f} | {b.max():.2f} "
            f"| {b99 / a99:.2f} | {target} |"
        )
    # Where the worst steps fall in the run: a stall at one moment, or noise throughout.
    timed = [s for s in samples if s["loop_delay_s"] is not None]
    worst = sorted(timed, key=lambda s: s["loop_delay_s"], reverse=True)[:3]
    print("\nworst end-to-end steps:")
    for s in worst:
        print(
            f"  {s['t'] - samples[0]['t']:6.2f} s into the run (step {s['seq']}): "
            f"{1e3 * s['loop_delay_s']:.1f} ms end to end, "
            f"{1e3 * (s['processing_s'] or 0):.2f} ms processing"
        )


if __name__ == "__main__":
    main()
