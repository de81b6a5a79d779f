"""How a simulated run is scored: one module for one UGV and for a fleet.

Only a simulation knows the truth, so these judge it: the clearance of each UGV's body
to the true static obstacles, its contacts with the movers and with the other UGVs,
the paper's distance error, and the GSM's check of its own predictions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from camera_sim.scenes import Pose, Scene, clearance_map, distance_to
from server.nav_states import NavState
from server.navigator import Navigator
from server.planning.path_error import distance_to_path
from shared.wire import CommandMsg
from ugv_client.kinematics import DiffDrive


@dataclass
class Sample:
    """One control step, as the server saw it and as it truly was."""

    t: float
    true_pose: Pose
    estimate: Pose | None
    linear_x: float
    angular_z: float
    steps: int
    distance_error_m: float | None
    state: str
    gain: float = 1.0


class Clearance:
    """Distance from the UGV's body to the true static obstacles (negative: collision)."""

    def __init__(self, scene: Scene, radius_m: float, scale: int = 4) -> None:
        self.dist, self.pixel_m = clearance_map(scene, scale)
        self.radius_m = radius_m
        self.height_m = scene.geometry.height * scene.geometry.resolution_m

    def __call__(self, x: float, y: float) -> float:
        r = int((self.height_m - y) / self.pixel_m)
        c = int(x / self.pixel_m)
        if not (0 <= r < self.dist.shape[0] and 0 <= c < self.dist.shape[1]):
            return -self.radius_m
        return float(self.dist[r, c]) - self.radius_m


@dataclass
class Contacts:
    """The UGV's contacts with the movers' true geometry, judged as each begins.

    A contact is the UGV's fault (``collided``) when, as it begins, the UGV's velocity
    has a component toward the mover; otherwise the mover ran into a UGV that stood or
    drew away (``struck``). A contact that goes on is judged once.
    """

    scene: Scene
    radius_m: float
    touching: set[int] = field(default_factory=set)
    collided: bool = False
    struck: bool = False

    def clearance(self, t: float, x: float, y: float, vx: float, vy: float) -> float:
        """The least clearance to a mover at time ``t``, judging contacts that begin."""
        least = math.inf
        for k, shape in enumerate(self.scene.movers_at(t)):
            d, nx, ny = distance_to(shape, x, y)
            gap = d - self.radius_m
            least = min(least, gap)
            if gap >= 0:
                self.touching.discard(k)
            elif k not in self.touching:
                self.touching.add(k)
                if vx * nx + vy * ny > 1e-3:  # moving toward it, faster than 1 mm/s
                    self.collided = True
                else:
                    self.struck = True
        return least


@dataclass
class PeerContacts:
    """UGV-UGV contacts on the true poses: two bodies closer than the sum of their
    radii are a contact, counted once while it lasts."""

    radius_m: float
    touching: set[tuple[int, int]] = field(default_factory=set)
    found: list[tuple[float, str, str]] = field(default_factory=list)  # (t, id, id)

    def judge(self, t: float, ugvs: list[tuple[str, float, float]]) -> None:
        """``ugvs``: (id, x, y) of every UGV at time ``t``."""
        for i, (a, ax, ay) in enumerate(ugvs):
            for j in range(i + 1, len(ugvs)):
                b, bx, by = ugvs[j]
                pair = (i, j)
                if math.hypot(ax - bx, ay - by) >= 2 * self.radius_m:
                    self.touching.discard(pair)
                elif pair not in self.touching:
                    self.touching.add(pair)
                    self.found.append((t, a, b))


def step_sample(
    t: float,
    navigator: Navigator,
    body: DiffDrive,
    command: CommandMsg,
    reference: npt.NDArray[np.float64] | None,
) -> Sample:
    """The simulation's own record of a control step: the truth at the frame (which
    only a simulation knows), beside what the server estimated and sent."""
    error = None
    if reference is not None and navigator.state == NavState.NAVIGATING:
        error = distance_to_path((body.state.x, body.state.y), reference)
    est, out = navigator.pose, navigator.last_output
    return Sample(
        t,
        body.state.pose,
        (est.x, est.y, est.theta) if est is not None else None,
        command.linear_x,
        command.angular_z,
        out.steps if out is not None else 0,
        error,
        navigator.state.value,
        command.gain,
    )


def error_stats(samples: list[Sample]) -> dict[str, float]:
    """The paper's distance error over a run's samples: mean, median and max, in cm."""
    errors = [s.distance_error_m for s in samples if s.distance_error_m is not None]
    if not errors:
        return {"mean": 0.0, "median": 0.0, "max": 0.0}
    return {
        "mean": 100 * float(np.mean(errors)),
        "median": 100 * float(np.median(errors)),
        "max": 100 * float(np.max(errors)),
    }


def prediction_stats(navigator: Navigator) -> dict[str, float] | None:
    """How far the GSM's pose predictions were from the poses later seen (cm)."""
    gsm = navigator.gsm
    if gsm is None or not gsm.options.predict or gsm.check.checked == 0:
        return None
    check = gsm.check
    return {"mean": round(check.total_cm / check.checked, 3), "max": round(check.worst_cm, 3)}
