"""One UGV's control session, sans-I/O: the glue between the Navigator and the wire.

The server's runtime and the virtual-time harness both drive this class, so that every
experiment is about the glue the server runs. It touches no socket, store or clock:
every method that needs the time takes ``now`` (seconds on the server's clock).

Calling contract:

Events in, actions out, as h11 and websockets' protocol objects do: each input returns
the :data:`Action` list the shell is to carry out, and the shells (the runtime, the
simulation) only carry them out:

* :meth:`Session.on_frame` for each camera frame: :class:`Send` the numbered command
  (nothing when the GSM dropped the frame). Once it is sent, the Navigator's
  ``world_job`` looks at the live world the frame shows (on the world worker) and
  :meth:`Session.world_finished` takes its result. Each command echoes the newest
  acknowledgement, so that the UGV can put the server's clock on its own
  (``ugv_client.intake``).
* :meth:`Session.on_ack` for each acknowledgement: :class:`StoreSample` the run's
  sample it completes, and :class:`CloseRun` a run that waited for it.
* :meth:`Session.tick` now and then: :class:`StoreSample` each sample whose
  acknowledgement did not come in time (without truth), and :class:`CloseRun` each
  ended run whose samples are all in or waited long enough.
* Runs: :meth:`start_run` once a goal's run is recorded; the session ends the run by
  itself when the Navigator arrives or gives up (the end-of-run rule, in
  :meth:`_after_frame`), and :meth:`end_run` ends it for outside reasons (a new goal,
  a cancel, a new map). After a :class:`CloseRun`, call :meth:`run_closed` once the
  run is stored, or :meth:`retry_later` if the store could not take it.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from server.actions import Action, CloseRun, ClosingRun, SampleRecord, Send, StoreSample
from server.errors import LinkTooSlow, WorkspaceReplaced
from server.fleet import Peer, priority_key
from server.link import LinkState
from server.nav_states import Command, NavState
from server.navigator import Navigator
from server.navigator_factory import NavigatorSpec, Workspace
from server.plan_job import PlanJob, PlanResult
from server.planning.interfaces import Plan
from server.planning.path_error import distance_to_path
from server.pose_gate import PoseGate
from server.status import Point, Pose, Reference, UGVStatus
from server.vision.localize import PoseEstimate, UGVNotFound
from server.world import WorldResult
from shared.clock import ClockSync
from shared.wire import AckMsg, CommandMsg, Verdict

# Commands whose send time is kept for their acknowledgement: over 8 s at 30 Hz, for a
# command link whose round trip is the designed 5 s (ugv_client.intake) plus jitter.
SENT_LOG = 256
ACK_WAIT_S = 0.5  # a sample waits this long for its ack; then it is stored without truth
ACK_WAIT_MAX_S = 2.0
STORE_RETRY_S = 1.0  # a run the store could not complete is tried again this much later
SPEED_SMOOTHING_S = 0.3
LINK_VERDICTS = 3  # acknowledgements in a row that make a link too slow, or fast again
# The states in which a run ends by itself: the Navigator arrived or gave up.
ENDING_STATES = frozenset({NavState.ARRIVED, NavState.UNREACHABLE})


@dataclass(frozen=True, slots=True)
class SentCommand:
    t_sent: float  # on our clock
    t_capture: float  # the frame's capture, on our clock


@dataclass
class Session:
    """The server's view of one UGV: see the module docstring for the contract."""

    ugv_id: str
    spec: NavigatorSpec  # how its Navigators are made, one per map
    workspace: Workspace  # the map they are made on
    marker: int | None = None  # the fiducial marker on its top (None: the disc marking)
    run_id: int | None = None
    # The command link, as this session alone records it; each Navigator reads it.
    link: LinkState = field(default_factory=LinkState)
    # When each command went out, and the capture of the frame it was made from, by seq.
    sent: OrderedDict[int, SentCommand] = field(default_factory=OrderedDict)
    rtt_s: float | None = None
    loop_delay_s: float | None = None
    last_command: CommandMsg | None = None
    true_pose: tuple[float, float, float] | None = None
    gain: float = 1.0
    rejected: int = 0  # commands the UGV refused (stale or out of order)
    camera_latency_s: float | None = None
    # the UGV's clock, from each command and its acknowledgement (an NTP exchange)
    clock: ClockSync = field(default_factory=ClockSync)
    # samples waiting for their command's acknowledgement, by seq
    unacked: OrderedDict[int, SampleRecord] = field(default_factory=OrderedDict)
    closing: list[ClosingRun] = field(default_factory=list)
    speed_mps: float | None = None  # from successive pose estimates, smoothed
    command_seq: int = 0  # the number of the last command sent
    # The newest acknowledgement (seq, when it arrived): echoed in every command.
    last_ack: tuple[int, float] | None = None
    stale_in_a_row: int = 0  # acknowledgements refusing commands as too old ...
    fresh_in_a_row: int = 0  # ... and accepting them, to tell a slow link from a blip
    command_age_s: float | None = None  # the UGV's bound on the newest command's age
    # When the oldest command sent since the last acknowledgement went out: a UGV
    # acknowledges every command, so a long silence means it takes none of them.
    awaiting_ack_since: float | None = None
    plan_version: int = 0
    # Where the UGV may be seen next, from where it was and the commands it was sent:
    # the session's, since it outlives a map; each Navigator asks it of each detection.
    gate: PoseGate = field(init=False)
    _last_seen: tuple[float, float, float] | None = None  # (t_capture, x, y)
    _plan_cache: tuple[Plan, npt.NDArray[np.float64]] | None = None
    _run_reference: npt.NDArray[np.float64] | None = None  # the ideal path of the run
    navigator: Navigator = field(init=False)
    _snapshot: UGVStatus | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.gate = PoseGate(self.spec.params.pose_gate)
        self.navigator = self._make_navigator(None)

    def _make_navigator(self, pose: PoseEstimate | None) -> Navigator:
        return self.spec.build(
            self.workspace, self.link, priority_key(self.ugv_id), pose, gate=self.gate
        )

    # -- the link's events ------------------------------------------------------------
    def use_workspace(self, workspace: Workspace, now: float, keep_pose: bool = True) -> None:
        """A new map (an upload, or frames of another size): the run ends, and a new
        Navigator steers on it, with this session's link. With ``keep_pose`` (the same
        grid) it starts from where the UGV was last seen."""
        self._changed()
        running = self.run_id is not None
        self.end_run("workspace_replaced", now)
        self.workspace = workspace
        self.navigator = self._make_navigator(self.navigator.pose if keep_pose else None)
        self._changed()  # built by end_run, with the old Navigator
        if running:
            self.navigator.interrupted(
                WorkspaceReplaced(
                    "a new workspace image replaced the map mid-run, so the UGV stopped; "
                    "set the goal again"
                )
            )

    def link_opened(self, marker: int | None) -> None:
        """A command connection for this UGV opened; it carries ``marker``."""
        self._changed()
        self.marker = marker
        self.link.up = True
        self.link.synced = False  # a new connection: the UGV learns our clock again
        self.navigator.on_link_up()

    def link_closed(self) -> None:
        self._changed()
        self.link.up = False
        self.navigator.on_link_down()

    def set_goal(self, goal_xy: tuple[float, float]) -> PlanJob | None:
        """A new goal (:meth:`Navigator.set_goal`): the planning job to run now, None
        until the UGV has been seen on a map. A goal is also the operator's word that
        the UGV is where the camera shows it: a pose gate that refuses is re-armed."""
        self._changed()
        self.gate.rearm()
        self.navigator.set_goal(goal_xy)
        return self.navigator.next_job()

    def next_job(self) -> PlanJob | None:
        return self.navigator.next_job()

    def cancel(self) -> None:
        self._changed()
        self.navigator.cancel()

    def frames_stopped(self, silent_s: float | None = None) -> None:
        """The camera has gone quiet for ``silent_s`` (:meth:`Navigator.on_frames_stopped`)."""
        self._changed()
        self.navigator.on_frames_stopped(silent_s)

    def see_peers(self, peers: tuple[Peer, ...]) -> None:
        self.navigator.see_peers(peers)

    def silence_handled(self) -> None:
        """The shell has acted on the silence :meth:`silent_s` measured (it dropped the
        connection): it is not reported again."""
        self.awaiting_ack_since = None

    # -- frames in, commands out ------------------------------------------------------
    def on_frame(
        self,
        image: npt.NDArray[np.uint8],
        frame_seq: int,
        t_capture: float,
        now: float,
        source: int = 0,
        seen: PoseEstimate | UGVNotFound | None = None,
    ) -> list[Action]:
        """The command for this frame, numbered, to send; nothing when the GSM dropped
        the frame. ``seen``: where the fleet's one pass over the frame found this UGV
        (see :meth:`Navigator.on_frame`)."""
        self._changed()
        nav = self.navigator
        before = nav.state
        # A frame cannot arrive before it was captured: a capture time that the clock
        # estimate puts after now is the estimate's error (up to half the round trip it
        # trusts, more on a loaded machine), so the frame is taken as captured now, and
        # no latency, loop delay or prediction horizon comes out negative.
        t_capture = min(t_capture, now)
        self.camera_latency_s = now - t_capture
        command = nav.on_frame(image, frame_seq, t_capture, now=now, source=source, seen=seen)
        if command is None:
            return []
        self._observe_pose(t_capture)
        self.gain = command.gain
        msg = self._number(command, t_capture, now)
        if self.run_id is not None:
            pose = nav.pose
            out = nav.last_output if nav.state == NavState.NAVIGATING else None
            # The sample waits (briefly) for this command's acknowledgement, which carries
            # the simulated UGV's true pose at the moment it applied the command: scoring
            # then compares estimate and truth at (nearly) the same instant.
            self.unacked[msg.seq] = SampleRecord(
                run_id=self.run_id,
                t=now,
                seq=msg.seq,
                t_capture=t_capture,
                est_x=pose.x if pose else None,
                est_y=pose.y if pose else None,
                est_theta=pose.theta if pose else None,
                linear_x=msg.linear_x,
                angular_z=msg.angular_z,
                gain=msg.gain,
                state=nav.state.value,
                camera_latency_s=self.camera_latency_s,
                ref_x=None if out is None else out.reference_xy[0],
                ref_y=None if out is None else out.reference_xy[1],
            )
        self._after_frame(before, now)
        return [Send(msg)]

    def world_finished(self, result: WorldResult, now: float) -> None:
        """Take a :class:`WorldJob`'s result (:meth:`Navigator.world_finished`), and end
        the run if the wait for a way ran out."""
        self._changed()
        nav = self.navigator
        before, plan = nav.state, nav.plan
        nav.world_finished(result, now)
        landed = nav.plan
        if landed is not plan and landed is result.plan and result.reference is not None:
            assert landed is not None
            self._cache_reference(landed, result.reference)
        self._after_frame(before, now)

    def plan_finished(
        self, result: PlanResult, reference: npt.NDArray[np.float64] | None = None
    ) -> None:
        """Take a goal's :class:`PlanJob` result (:meth:`Navigator.plan_finished`), with
        its plan's ideal path if the caller traced it off the event loop already (else
        it is traced here)."""
        self._changed()
        self.navigator.plan_finished(result)
        plan = self.navigator.plan
        if plan is not None and plan is result.plan:
            self._cache_reference(
                plan, reference if reference is not None else plan.reference_path()
            )

    def stop_command(self, now: float) -> Send:
        """A numbered zero command: to stop the UGV at once (its camera is gone)."""
        self._changed()
        return Send(self._number(None, now, now))

    def record_processing(self, seq: int, processing_s: float) -> None:
        """The shell's measure of frame received to command sent, for the sample."""
        sample = self.unacked.get(seq)
        if sample is not None:
            sample.processing_s = processing_s

    def _number(self, command: Command | None, t_capture: float, now: float) -> CommandMsg:
        # Commands are numbered here, not by the camera's frame number: a camera that
        # reconnects (or a forged frame) must not make the UGV's intake see old numbers.
        self.command_seq += 1
        msg = CommandMsg(
            seq=self.command_seq,
            t_capture=t_capture,
            t_sent=now,
            linear_x=0.0 if command is None else command.linear_x,
            angular_z=0.0 if command is None else command.angular_z,
            gain=self.gain if command is None else command.gain,
            ack_seq=None if self.last_ack is None else self.last_ack[0],
            t_ack_recv=None if self.last_ack is None else self.last_ack[1],
        )
        self.last_command = msg
        if self.link.up:
            self.gate.commanded(msg.seq, now, msg.linear_x, msg.angular_z)
            if self.awaiting_ack_since is None:
                self.awaiting_ack_since = now
            self.sent[msg.seq] = SentCommand(now, t_capture)
            while len(self.sent) > SENT_LOG:
                self.sent.popitem(last=False)
        return msg

    def _after_frame(self, before: NavState, now: float) -> None:
        """The end-of-run rule: a run ends when the Navigator arrives or gives up."""
        state = self.navigator.state
        if self.run_id is not None and state in ENDING_STATES and state != before:
            self.end_run(state.value, now)

    # -- acknowledgements in, samples out ---------------------------------------------
    def on_ack(self, ack: AckMsg, now: float) -> list[Action]:
        """Take the UGV's acknowledgement: store the sample it completes, if any, and
        close a run that waited for it."""
        self._changed()
        sent = self.sent.pop(ack.seq, None)
        self.gate.acknowledged(ack.seq, now)
        if sent is not None:
            self.last_ack = (ack.seq, now)
            self.awaiting_ack_since = None
            self.clock.add(sent.t_sent, ack.t_recv, ack.t_apply, now)
            self.rtt_s = now - sent.t_sent
            # Half a round trip: how late a command acts, for inflating what moves.
            self.link.command_delay_s = self.rtt_s / 2
            if self.navigator.gsm is not None:
                self.navigator.gsm.on_rtt(self.rtt_s)
            # Any command's acknowledgement measures that command's loop, from its
            # frame's capture: on a command link slower than a frame, an ack is never
            # for the newest command (only those were once measured, so the figure
            # stuck at an old value, or stayed None).
            self.loop_delay_s = self.clock.to_local(ack.t_apply) - sent.t_capture
        if ack.accepted:
            self.link.synced = True
        if not ack.accepted and ack.verdict != Verdict.UNSYNCED:
            # Refused as stale or out of order; a command refused before the UGV knew
            # our clock (the first of a connection) says nothing about the link.
            self.rejected += 1
        self.command_age_s = ack.age_s
        self._judge_link(ack)
        if ack.true_x is not None and ack.true_y is not None and ack.true_theta is not None:
            self.true_pose = (ack.true_x, ack.true_y, ack.true_theta)
        sample = self.unacked.pop(ack.seq, None)
        if sample is None:
            return []
        sample.rtt_s = None if sent is None else now - sent.t_sent
        sample.loop_delay_s = self.clock.to_local(ack.t_apply) - sample.t_capture
        sample.true_x, sample.true_y, sample.true_theta = ack.true_x, ack.true_y, ack.true_theta
        return [StoreSample(sample), *self._ready_runs(now)]

    def _judge_link(self, ack: AckMsg) -> None:
        """A link whose commands the UGV keeps refusing as too old is too slow to drive
        on; a few accepted in a row make it usable again (one odd ack changes nothing)."""
        if ack.verdict == Verdict.STALE:
            self.stale_in_a_row, self.fresh_in_a_row = self.stale_in_a_row + 1, 0
        elif ack.accepted:
            self.stale_in_a_row, self.fresh_in_a_row = 0, self.fresh_in_a_row + 1
        link = self.link
        if self.stale_in_a_row >= LINK_VERDICTS and link.too_slow is None:
            age = "" if ack.age_s is None else f" may be {ack.age_s:.2f} s old and"
            link.too_slow = LinkTooSlow(
                f"the UGV refuses the commands: they{age} are older than its limit "
                "(ISPACE_UGV_MAX_AGE_S); it stays stopped until the link is faster"
            )
            self.navigator.on_link_too_slow(link.too_slow)
        elif self.fresh_in_a_row >= LINK_VERDICTS and link.too_slow is not None:
            link.too_slow = None
            self.navigator.on_link_fast()

    def silent_s(self, now: float) -> float:
        """How long commands have gone unacknowledged (0 when none is waiting)."""
        return 0.0 if self.awaiting_ack_since is None else now - self.awaiting_ack_since

    def ack_wait_s(self) -> float:
        """How long a sample waits for its acknowledgement: a little longer than a round
        trip, so that under injected delay samples still get their truth; never so long
        that a kill loses much."""
        return min(ACK_WAIT_MAX_S, max(ACK_WAIT_S, 1.5 * (self.rtt_s or 0.0)))

    def tick(self, now: float, force: bool = False) -> list[Action]:
        """What time alone calls for: store each sample whose acknowledgement has not
        come in time (without truth), and close each ended run whose samples are all
        in, whose wait is up, or (``force``: the server stops) any ended run now."""
        older_than = now - self.ack_wait_s()
        out: list[Action] = []
        while self.unacked:
            seq, sample = next(iter(self.unacked.items()))
            if sample.t > older_than:
                break
            del self.unacked[seq]
            out.append(StoreSample(sample))
        return out + self._ready_runs(now, force)

    # -- runs -------------------------------------------------------------------------
    def start_run(self, run_id: int) -> None:
        self._changed()
        self.run_id = run_id
        # The run is scored against the ideal path of its start: the live world's later
        # plans start wherever the UGV was then, and would score it against themselves.
        self._run_reference = self.reference_path()

    def end_run(self, state: str, now: float) -> None:
        """End the run (if one is under way) as ``state``; it is handed over by
        :meth:`ready_runs` once its commands in flight are acknowledged."""
        if self.run_id is None:
            return
        self._changed()
        self.closing.append(
            ClosingRun(
                run_id=self.run_id,
                state=state,
                reference=self._run_reference
                if self._run_reference is not None
                else self.reference_path(),
                final=self.snapshot().model_dump(),
                deadline=now + self.ack_wait_s(),
            )
        )
        self.run_id = None
        self._run_reference = None
        self._changed()  # the final status above was built with the run

    def _ready_runs(self, now: float, force: bool = False) -> list[Action]:
        """Ended runs ready to be stored, each with its last samples (removed from
        those waiting): when every sample is acknowledged, at the deadline, or now
        with ``force``."""
        out: list[Action] = []
        for run in self.closing:
            waiting = [seq for seq, s in self.unacked.items() if s.run_id == run.run_id]
            if not force and (now < run.retry_at or (waiting and now < run.deadline)):
                continue
            out.append(CloseRun(run, [self.unacked.pop(seq) for seq in waiting]))
        return out

    def run_closed(self, run: ClosingRun) -> None:
        self.closing.remove(run)

    def retry_later(self, run: ClosingRun, now: float) -> None:
        run.retry_at = now + STORE_RETRY_S

    @property
    def pending(self) -> bool:
        """Whether anything is under way: a run, or samples and runs not yet stored."""
        return self.run_id is not None or bool(self.unacked) or bool(self.closing)

    # -- what the session knows ---------------------------------------------------------
    def _observe_pose(self, t_capture: float) -> None:
        """Update the speed estimate from the newest pose (an EMA over ~0.3 s)."""
        pose = self.navigator.pose
        if pose is None:
            self._last_seen = None
            return
        if self._last_seen is not None:
            t0, x0, y0 = self._last_seen
            dt = t_capture - t0
            if dt > 1e-3:
                speed = math.hypot(pose.x - x0, pose.y - y0) / dt
                a = min(1.0, dt / SPEED_SMOOTHING_S)
                self.speed_mps = (
                    speed
                    if self.speed_mps is None
                    else (self.speed_mps + a * (speed - self.speed_mps))
                )
        self._last_seen = (t_capture, pose.x, pose.y)

    def _cache_reference(self, plan: Plan, path: npt.NDArray[np.float64]) -> None:
        self._plan_cache = (plan, path)
        self.plan_version += 1

    def reference_path(self) -> npt.NDArray[np.float64] | None:
        """The current plan's ideal path, traced when the plan landed (never here)."""
        plan, cache = self.navigator.plan, self._plan_cache
        if plan is None or cache is None or cache[0] is not plan:
            return None
        return cache[1]

    def cached_reference(self) -> npt.NDArray[np.float64] | None:
        """The ideal path last computed (of the current plan or an earlier one), without
        computing one: the way the UGV means to go, as the fleet's others see it."""
        return None if self._plan_cache is None else self._plan_cache[1]

    def distance_error_m(self) -> float | None:
        path, pose = self._run_reference, self.navigator.pose
        if path is None:
            path = self.reference_path()
        if path is None or pose is None or len(path) == 0:
            return None
        return distance_to_path((pose.x, pose.y), path)

    # -- the status ---------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """Whether the UGV's command link is up (a shell with sockets knows better)."""
        return self.link.up

    def _changed(self) -> None:
        self._snapshot = None

    def snapshot(self) -> UGVStatus:
        """The UGV's status now: immutable, built at most once per change of state (a
        frame, an acknowledgement, a plan landing, a link event), and cheap to build:
        the ideal path was traced when its plan landed."""
        if self._snapshot is None:
            self._snapshot = self._build_snapshot()
        return self._snapshot

    def _build_snapshot(self) -> UGVStatus:
        nav = self.navigator
        pose, goal, gsm = nav.pose, nav.goal_xy, nav.gsm
        out = nav.last_output if nav.state == NavState.NAVIGATING else None
        return UGVStatus(
            id=self.ugv_id,
            marker=self.marker,
            connected=self.connected,
            synced=self.link.synced,
            state=nav.state.value,
            pose=None if pose is None else Pose(x=pose.x, y=pose.y, theta=pose.theta),
            goal=None if goal is None else Point(x=goal[0], y=goal[1]),
            distance_to_goal_m=None
            if pose is None or goal is None
            else math.hypot(pose.x - goal[0], pose.y - goal[1]),
            last_command=self.last_command,
            rtt_s=self.rtt_s,
            loop_delay_s=self.loop_delay_s,
            gain=self.gain,
            commands_rejected=self.rejected,
            poses_refused=self.gate.refused,
            command_age_s=self.command_age_s,
            camera_latency_s=self.camera_latency_s,
            ugv_clock_offset_s=self.clock.offset_s,
            estimated_loop_delay_s=None if gsm is None else gsm.loop_delay_s,
            prediction_error_cm=None if gsm is None else gsm.prediction_error_cm,
            run_id=self.run_id,
            error=None if nav.last_error is None else str(nav.last_error),
            speed_mps=self.speed_mps,
            distance_error_m=self.distance_error_m(),
            plan_version=self.plan_version if self.reference_path() is not None else None,
            reference=None
            if out is None
            else Reference(
                x=out.reference_xy[0],
                y=out.reference_xy[1],
                steps=out.steps,
                lookahead_m=out.lookahead_m,
                curvature=out.curvature,
            ),
            true_pose=None
            if self.true_pose is None
            else Pose(x=self.true_pose[0], y=self.true_pose[1], theta=self.true_pose[2]),
            live=nav.live_status(),
        )
