"""The guidance arrows of a field plan (the paper's Fig. 5 arrows), sampled in one place
for the two routes that show them: the plan's JSON and the field image."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from server.planning.interfaces import FieldPlan, Plan

DEFAULT_STEP = 12


class Arrow(NamedTuple):
    """The field's unit direction (drow, dcol) at the centre of cell (row, col)."""

    row: int
    col: int
    drow: float
    dcol: float


def field_arrows(plan: Plan | None, step: int = DEFAULT_STEP) -> list[Arrow]:
    """The direction at every ``step``-th cell, from ``step // 2``, row by row, where
    the field gives one; none for a plan without a field (or no plan)."""
    if not isinstance(plan, FieldPlan):
        return []
    first = step // 2
    sampled = plan.field.directions[first::step, first::step]
    rows, cols = np.nonzero((sampled[..., 0] != 0) | (sampled[..., 1] != 0))
    return [
        Arrow(first + int(r) * step, first + int(c) * step, float(dr), float(dc))
        for r, c, (dr, dc) in zip(rows, cols, sampled[rows, cols], strict=True)
    ]
