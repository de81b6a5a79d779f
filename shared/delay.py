"""Network delay shaped like Linux ``tc qdisc ... netem``, as a pure, seeded sampler.

netem draws a delay as ``delay + jitter * z``, where z comes from a distribution table
(uniform, normal, pareto or paretonormal) indexed by a uniform random number, and
``correlation`` mixes each uniform number with the previous one:
``u_n = (1 - rho) * fresh + rho * u_(n-1)``. This module does the same, without the
tables: the inverse distribution functions are evaluated directly.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

Distribution = Literal["uniform", "normal", "pareto", "paretonormal"]

_PARETO_ALPHA = 3.0
_PARETO_MEAN = _PARETO_ALPHA / (_PARETO_ALPHA - 1.0)
_PARETO_STD = math.sqrt(_PARETO_ALPHA / ((_PARETO_ALPHA - 1.0) ** 2 * (_PARETO_ALPHA - 2.0)))


class DelaySpec(BaseModel):
    """One direction of one link: ``delay`` +- ``jitter``, seconds."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    delay_s: float = Field(0.0, ge=0.0, le=60.0)
    jitter_s: float = Field(0.0, ge=0.0, le=60.0)
    correlation: float = Field(0.0, ge=0.0, le=1.0)
    distribution: Distribution = "uniform"


def standard_variate(distribution: Distribution, u: float, u2: float) -> float:
    """z with zero mean (unit scale) from uniform numbers in (0, 1).

    uniform gives z in [-1, 1], as netem's default jitter does; normal and pareto have
    unit standard deviation; paretonormal mixes them 1:3 as netem's table does.
    """
    if distribution == "uniform":
        return 2.0 * u - 1.0
    # Here, not at the top: a tool that only parses its options (netem --help) should
    # not load SciPy.
    from scipy.special import ndtri

    if distribution == "normal":
        return float(ndtri(u))
    tail = 1.0 - u2 if distribution == "paretonormal" else 1.0 - u
    pareto = (math.pow(tail, -1.0 / _PARETO_ALPHA) - _PARETO_MEAN) / _PARETO_STD
    if distribution == "pareto":
        return pareto
    return 0.25 * float(ndtri(u)) + 0.75 * pareto


class DelayModel:
    """Draws successive delays for one link direction; deterministic for a seed."""

    def __init__(self, spec: DelaySpec, seed: int = 0) -> None:
        self.spec = spec
        self._rng = np.random.default_rng(seed)
        self._last = float(self._rng.random())

    def sample(self) -> float:
        s = self.spec
        if s.jitter_s == 0.0:
            return s.delay_s
        fresh = float(self._rng.random())
        u = (1.0 - s.correlation) * fresh + s.correlation * self._last
        self._last = u
        u = min(max(u, 1e-12), 1.0 - 1e-12)
        u2 = min(max(float(self._rng.random()), 1e-12), 1.0 - 1e-12)
        return max(0.0, s.delay_s + s.jitter_s * standard_variate(s.distribution, u, u2))


class OrderedLink:
    """A byte-stream link (TCP): each message arrives after its delay, but never before
    the one sent ahead of it, so jitter shows up as head-of-line blocking."""

    def __init__(self, model: DelayModel) -> None:
        self.model = model
        self._last_arrival = -math.inf

    def arrival(self, t_send: float) -> float:
        t = max(t_send + self.model.sample(), self._last_arrival)
        self._last_arrival = t
        return t
