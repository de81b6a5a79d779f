import numpy as np
import pytest

from server.planning.fast_marching import FastMarchingPlanner, arrival_time, descend, resample
from shared.errors import GoalOccupied, GoalOutOfBounds, GoalUnreachable
from shared.geometry import GridGeometry


def test_arrival_time_is_distance_in_open_space():
    free = np.ones((21, 41), bool)
    t = arrival_time(free, (10, 20))
    assert t[10, 20] == 0.0
    assert t[10, 35] == pytest.approx(15.0, abs=0.6)
    assert t[0, 20] == pytest.approx(10.0, abs=0.6)


def test_arrival_time_goes_around_walls_and_marks_unreachable():
    free = np.ones((30, 30), bool)
    free[5:30, 15] = False  # a wall with a gap at the top
    t = arrival_time(free, (25, 5))
    assert t[25, 25] > 40  # the way round, not the 20 px straight line
    free[:, 15] = False
    assert np.isinf(arrival_time(free, (25, 5))[25, 25])


def test_descend_reaches_goal_and_stays_free():
    free = np.ones((30, 40), bool)
    free[10:25, 20] = False
    t = arrival_time(free, (15, 35))
    path = descend(t, (15, 5))
    assert tuple(path[-1]) == (15.0, 35.0)
    cells = np.rint(path).astype(int)
    assert free[cells[:, 0], cells[:, 1]].all()
    assert np.all(np.diff(t[cells[:, 0], cells[:, 1]]) <= 0.5)


def test_resample_spacing():
    pts = resample(np.array([[0.0, 0.0], [0.0, 10.0]]), 0.5)
    assert len(pts) == 21 and np.allclose(np.diff(pts[:, 1]), 0.5)


def test_plan_and_tracker_on_a_small_map():
    free = np.ones((40, 80), bool)
    geo = GridGeometry(40, 80, 0.05)
    plan = FastMarchingPlanner(free, geo, step_m=0.05).plan((0.5, 1.0), (3.5, 1.0))
    path = plan.reference_path()
    assert np.allclose(path[0], (0.5, 1.0), atol=0.036)  # the centre of the start cell
    assert np.allclose(path[-1], plan.goal_xy)
    assert np.allclose(np.hypot(*np.diff(path, axis=0).T)[:-1], 0.05, atol=1e-9)
    # Nearest point, then 4 steps of G_D along the path.
    x, y = plan.reference_point(1.0, 1.2, 4)
    assert x == pytest.approx(1.2, abs=0.06) and y == pytest.approx(1.0, abs=0.05)
    assert plan.work == [1, len(path)]  # N checks for one cycle
    assert plan.reference_point(3.5, 1.0, 10) == pytest.approx(plan.goal_xy)


def test_planner_errors():
    free = np.ones((20, 40), bool)
    free[:, 20] = False
    free[2, 2] = False
    geo = GridGeometry(20, 40, 0.05)
    planner = FastMarchingPlanner(free, geo)
    with pytest.raises(GoalUnreachable, match="barrier"):
        planner.plan((0.3, 0.5), (1.7, 0.5))
    with pytest.raises(GoalOccupied):
        planner.plan((0.3, 0.5), (0.125, 0.875))
    with pytest.raises(GoalOutOfBounds):
        planner.plan((0.3, 0.5), (5.0, 0.5))
