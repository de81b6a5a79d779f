"""How a UGV's Navigator is made: one recipe for the server and the simulation.

The runtime (from its settings) and the virtual-time simulation (from a run's config)
both describe a UGV's steering as a :class:`NavigatorSpec`, and the map every UGV under
the camera shares as a :class:`Workspace`; the Session alone calls
:meth:`NavigatorSpec.build`, passing its record of the link in. So the two runtimes
cannot build their Navigators differently, and no one edits a Navigator once made.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from server.control.gsm import DriveModel, GainScheduler, GsmOptions, Schedule
from server.control.quadratic import Controller, QuadraticCurveController, QuadraticParams
from server.fleet import Priority
from server.link import LinkState
from server.nav_states import NavigatorParams
from server.navigator import Navigator
from server.planning.interfaces import Planner
from server.pose_gate import PoseGate
from server.vision.live import LiveObstacles
from server.vision.localize import PoseEstimate
from server.vision.obstacles import ObstacleMap
from shared.geometry import GridGeometry


@dataclass(frozen=True)
class Workspace:
    """The map the UGVs under one camera plan on. ``obstacles`` None: the first frame
    each Navigator sees is its map. ``background`` is the empty workspace that live
    frames are compared with; ``live`` the one live model they share (None with a
    background: each Navigator makes its own); ``planner`` one made for the map already
    (the HPF's factorization, made once at upload)."""

    geometry: GridGeometry
    obstacles: ObstacleMap | None = None
    background: npt.NDArray[np.uint8] | None = None
    live: LiveObstacles | None = None
    planner: Planner | None = None


@dataclass(frozen=True)
class NavigatorSpec:
    """A UGV's steering: its controller's limits (saturated to its drive), its Gain
    Scheduler Middleware (None: none), and the Navigator's own parameters."""

    limits: QuadraticParams = field(default_factory=QuadraticParams)
    params: NavigatorParams = field(default_factory=NavigatorParams)
    gsm: GsmOptions | None = None
    gsm_schedule: Schedule | None = None  # None: the packaged table
    drive: DriveModel | None = None  # the GSM predictor's model of the drive
    # A controller to use instead of one made from ``limits`` (to instrument it); only
    # for a single UGV, since a controller keeps state.
    controller: Controller | None = None

    def build(
        self,
        workspace: Workspace,
        link: LinkState,
        priority: Priority = (),
        pose: PoseEstimate | None = None,
        gate: PoseGate | None = None,
    ) -> Navigator:
        gsm = None
        if self.gsm is not None:
            gsm = GainScheduler(self.gsm_schedule, self.gsm, self.limits, self.drive)
        nav = Navigator(
            workspace.geometry,
            self.controller or QuadraticCurveController(self.limits),
            self.params,
            gsm=gsm,
            link=link,
            priority=priority,
            pose=pose,
            gate=gate,
        )
        if workspace.obstacles is not None:
            nav.set_obstacle_map(
                workspace.obstacles,
                background=workspace.background,
                live=workspace.live,
                planner=workspace.planner,
            )
        return nav
