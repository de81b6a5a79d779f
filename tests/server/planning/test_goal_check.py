"""Where a goal may lie: the map is closed, so a point on its edge is on it (the API's
document says 0 <= x <= width, 0 <= y <= height, and means it)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.planning.goal_check import goal_cell, map_cell
from shared.errors import GoalOccupied, GoalOutOfBounds, StartOutOfBounds
from shared.geometry import GridGeometry

GEO = GridGeometry.from_workspace_size(240, 320, (4.0, 3.0))


@pytest.mark.parametrize(
    ("xy", "cell"),
    [
        ((0.0, 0.0), (239, 0)),  # the bottom-left corner
        ((4.0, 3.0), (0, 319)),  # the top-right corner
        ((4.0, 0.0), (239, 319)),
        ((0.0, 3.0), (0, 0)),
        ((2.0, 0.0), (239, 160)),  # the middle of the bottom edge
        ((0.00625, 2.99375), (0, 0)),  # a cell's centre
    ],
)
def test_a_point_on_the_edge_of_the_map_is_on_the_map(
    xy: tuple[float, float], cell: tuple[int, int]
) -> None:
    assert map_cell(GEO, xy, "goal") == cell


@pytest.mark.parametrize("xy", [(-1e-6, 1.0), (4.0 + 1e-6, 1.0), (1.0, -1e-6), (1.0, 3.0 + 1e-6)])
def test_a_point_beyond_the_edge_is_off_the_map(xy: tuple[float, float]) -> None:
    with pytest.raises(GoalOutOfBounds, match=r"off the 4\.00 x 3\.00 m map"):
        map_cell(GEO, xy, "goal")
    with pytest.raises(StartOutOfBounds):
        map_cell(GEO, xy, "start")


@given(
    st.floats(0.0, 4.0, allow_nan=False),
    st.floats(0.0, 3.0, allow_nan=False),
    st.sampled_from([(240, 320), (120, 160), (60, 80), (480, 640), (6, 8)]),
)
def test_every_point_of_the_closed_map_has_a_cell(
    x: float, y: float, shape: tuple[int, int]
) -> None:
    # Images in the workspace's aspect, as cameras make them. One up to 1 % off it
    # (which GridGeometry allows) has a grid up to 0.5 % smaller than the workspace on
    # one side; the points in that sliver lie in the map's wall band anyway.
    geo = GridGeometry.from_workspace_size(*shape, (4.0, 3.0))
    row, col = map_cell(geo, (x, y), "goal")
    assert 0 <= row < geo.height and 0 <= col < geo.width


def test_the_edge_of_the_map_is_a_wall_for_the_goal() -> None:
    """The corners are on the map, and refused as what they are: too near its edge for
    the UGV's centre (the obstacle map's border is a wall), not off it."""
    free = np.zeros((240, 320), bool)
    free[10:-10, 10:-10] = True
    with pytest.raises(GoalOccupied, match="edge of the map"):
        goal_cell(free, GEO, (0.0, 0.0))
    assert goal_cell(free, GEO, (2.0, 1.5)) == (120, 160)  # x.5 rounds to even
