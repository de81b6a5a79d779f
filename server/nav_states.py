"""The Navigator's vocabulary: its states and the one table of its transitions, the way
h11 keeps its whole state machine in one place (a reader who wants to know when the UGV
moves, stops or gives up reads this table and nothing else; every (state, event) pair
is a transition, :data:`TRANSITIONS`, ignored, :data:`IGNORED`, or a bug), its
parameters, and the command it gives for each frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from server.control.quadratic import Twist
from server.errors import InvalidTransition
from server.planning.hpf import HarmonicPlanner
from server.planning.interfaces import Planner
from server.pose_gate import PoseGateParams
from server.vision.live import LiveParams
from shared.geometry import GridGeometry

PlannerFactory = Callable[[npt.NDArray[np.bool_], GridGeometry], Planner]


class NavState(StrEnum):
    IDLE = "idle"
    PLANNING = "planning"
    NAVIGATING = "navigating"
    ARRIVED = "arrived"
    UNREACHABLE = "unreachable"
    UGV_LOST = "ugv_lost"
    LINK_TOO_SLOW = "link_too_slow"
    BLOCKED = "blocked"  # no way to the goal now: stopped, waiting for one to open
    YIELDING = "yielding"  # out of a higher-priority UGV's way (server.fleet), then waits


# A run is under way in these states (a lost UGV's run resumes when it is seen again,
# one whose link is too slow when the link is fast enough again, a blocked one when a
# way opens).
ACTIVE_STATES = frozenset(
    {
        NavState.PLANNING,
        NavState.NAVIGATING,
        NavState.UGV_LOST,
        NavState.LINK_TOO_SLOW,
        NavState.BLOCKED,
        NavState.YIELDING,
    }
)
# What the fleet's other UGVs treat as under way: it will move, and it may yield.
MOVING_STATES = frozenset(
    {NavState.NAVIGATING, NavState.BLOCKED, NavState.YIELDING, NavState.LINK_TOO_SLOW}
)
# A run is steered by the live world in these states.
LIVE_STATES = (NavState.NAVIGATING, NavState.BLOCKED, NavState.YIELDING)


class Event(StrEnum):
    GOAL_SET = "goal_set"
    PLAN_READY = "plan_ready"
    PLAN_UNREACHABLE = "plan_unreachable"
    ARRIVED = "arrived"
    UGV_LOST = "ugv_lost"
    UGV_FOUND = "ugv_found"
    LINK_TOO_SLOW = "link_too_slow"
    LINK_FAST = "link_fast"
    PATH_BLOCKED = "path_blocked"
    PATH_CLEAR = "path_clear"
    WAIT_EXPIRED = "wait_expired"
    YIELD = "yield"
    CANCEL = "cancel"


S, E = NavState, Event
TRANSITIONS: dict[tuple[NavState, Event], NavState] = {
    (S.IDLE, E.GOAL_SET): S.PLANNING,
    (S.PLANNING, E.GOAL_SET): S.PLANNING,
    (S.PLANNING, E.PLAN_READY): S.NAVIGATING,
    (S.PLANNING, E.PLAN_UNREACHABLE): S.UNREACHABLE,
    (S.NAVIGATING, E.ARRIVED): S.ARRIVED,
    (S.NAVIGATING, E.UGV_LOST): S.UGV_LOST,
    (S.UGV_LOST, E.UGV_FOUND): S.NAVIGATING,
    (S.NAVIGATING, E.LINK_TOO_SLOW): S.LINK_TOO_SLOW,
    (S.LINK_TOO_SLOW, E.LINK_FAST): S.NAVIGATING,
    (S.LINK_TOO_SLOW, E.UGV_LOST): S.UGV_LOST,
    (S.LINK_TOO_SLOW, E.GOAL_SET): S.PLANNING,
    (S.NAVIGATING, E.GOAL_SET): S.PLANNING,
    (S.UGV_LOST, E.GOAL_SET): S.PLANNING,
    (S.ARRIVED, E.GOAL_SET): S.PLANNING,
    (S.UNREACHABLE, E.GOAL_SET): S.PLANNING,
    (S.NAVIGATING, E.PATH_BLOCKED): S.BLOCKED,
    (S.BLOCKED, E.PATH_CLEAR): S.NAVIGATING,
    (S.BLOCKED, E.WAIT_EXPIRED): S.UNREACHABLE,
    (S.BLOCKED, E.UGV_LOST): S.UGV_LOST,
    (S.BLOCKED, E.GOAL_SET): S.PLANNING,
    (S.NAVIGATING, E.YIELD): S.YIELDING,
    (S.BLOCKED, E.YIELD): S.YIELDING,
    (S.YIELDING, E.PATH_CLEAR): S.NAVIGATING,
    (S.YIELDING, E.UGV_LOST): S.UGV_LOST,
    (S.YIELDING, E.LINK_TOO_SLOW): S.LINK_TOO_SLOW,
    (S.YIELDING, E.GOAL_SET): S.PLANNING,
    (S.YIELDING, E.PATH_BLOCKED): S.BLOCKED,
    (S.LINK_TOO_SLOW, E.LINK_TOO_SLOW): S.LINK_TOO_SLOW,  # still too slow: says why again
    **{(state, E.CANCEL): S.IDLE for state in NavState},
}
# Events a state takes and stays as it was, doing nothing: what they report does not
# concern it (a UGV lost while it plans has nothing to pause; a way that is still
# clear). Any other pair missing from TRANSITIONS is a bug in the caller.
_STILL = (S.IDLE, S.PLANNING, S.ARRIVED, S.UNREACHABLE)
IGNORED: frozenset[tuple[NavState, Event]] = frozenset(
    {
        *((state, E.UGV_LOST) for state in (*_STILL, S.UGV_LOST)),
        *((state, E.UGV_FOUND) for state in NavState if state != S.UGV_LOST),
        *((state, E.LINK_TOO_SLOW) for state in (*_STILL, S.UGV_LOST, S.BLOCKED)),
        *((state, E.LINK_FAST) for state in NavState if state != S.LINK_TOO_SLOW),
        *((state, E.WAIT_EXPIRED) for state in NavState if state != S.BLOCKED),
        (S.YIELDING, E.YIELD),
        (S.NAVIGATING, E.PATH_CLEAR),
        (S.BLOCKED, E.PATH_BLOCKED),
    }
)


def step(state: NavState, event: Event) -> NavState | None:
    """The state ``event`` leads to from ``state``; None when the state ignores it
    (:data:`IGNORED`). InvalidTransition for a pair the table does not name."""
    if (state, event) in TRANSITIONS:
        return TRANSITIONS[(state, event)]
    if (state, event) in IGNORED:
        return None
    raise InvalidTransition(f"event {event} in state {state}")


@dataclass(frozen=True, slots=True)
class Command:
    """A velocity command for one frame; seq and t_capture let the loop measure delay."""

    seq: int
    t_capture: float
    linear_x: float
    angular_z: float
    state: NavState
    gain: float = 1.0

    @property
    def twist(self) -> Twist:
        return Twist(self.linear_x, self.angular_z)


class NavigatorParams(BaseModel):
    """The Navigator's own parameters (the controller and the GSM have theirs)."""

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)

    goal_tolerance_m: float = Field(0.05, gt=0.0, description="goal reached within this")
    make_planner: PlannerFactory = HarmonicPlanner
    live: LiveParams | None = Field(
        default_factory=LiveParams,
        description="obstacles from every frame; None: the map of the upload or the "
        "first frame only (the paper's frozen world)",
    )
    reaction_s: float = Field(
        0.5,
        ge=0.0,
        le=10.0,
        description="what the UGV needs to react to a mover and stop: each mover is "
        "inflated by where it can be this much after its command acts, too",
    )
    peer_guard: bool = Field(
        True,
        description="hold a command that would drive into another UGV sooner than "
        "stopping would (server.fleet.closing_in), whatever the plan, which may lag",
    )
    pose_gate: PoseGateParams = Field(
        default_factory=PoseGateParams,
        description="how far a detection may be from the last believed pose "
        "(server.pose_gate): a copy of the UGV's marking elsewhere is refused",
    )
    blocked_wait_s: float = Field(
        30.0,
        gt=0.0,
        description="how long a UGV with no way to its goal waits for one to open before "
        "the goal is given up as unreachable",
    )
