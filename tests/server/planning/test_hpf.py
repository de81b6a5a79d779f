import numpy as np
import pytest
import scipy.sparse.linalg as spla

from server.planning.hpf import HarmonicPlanner, LaplaceMap
from server.planning.laplace import dirichlet_system
from shared.errors import GoalOccupied, GoalOutOfBounds, GoalUnreachable, NoFreeSpace
from shared.geometry import GridGeometry
from shared.gridmap import parse_octile_map
from shared.mazes import perfect_maze
from tests import fields


def random_map(rng, shape=(40, 50), density=0.25):
    free = rng.random(shape) > density
    free[shape[0] // 2, shape[1] // 2] = True
    return free


def spsolve_u(free, goal):
    A, b, index = dirichlet_system(free, goal)
    u = np.zeros(free.size)
    u[index.cells] = spla.spsolve(A, b)
    u = u.reshape(free.shape)
    u[goal] = 1.0
    return u


def relative_harmonic_residual(field):
    return fields.relative_harmonic_residual(field.log_u, field.goal)


def assert_no_local_maximum_but_goal(field):
    assert fields.local_maxima(field.log_u) == [list(field.goal)]


def test_matches_spsolve_on_random_maps(rng):
    for _ in range(5):
        free = random_map(rng)
        goal = (20, 25)
        field = LaplaceMap(free).field(goal)
        ref = spsolve_u(free, goal)
        u = np.exp(field.log_u)
        reach = field.reachable
        assert np.all(ref[~reach] == 0.0)
        assert np.max(np.abs(u[reach] - ref[reach]) / ref[reach]) < 1e-8


def test_matches_spsolve_on_shared_room(shared_map_path):
    free = parse_octile_map(shared_map_path("room-32-32-4").read_text())
    goal = (1, 3)
    field = LaplaceMap(free).field(goal)
    ref = spsolve_u(free, goal)
    reach = field.reachable
    u = np.exp(field.log_u[reach])
    assert np.max(np.abs(u - ref[reach]) / ref[reach]) < 1e-8
    assert_no_local_maximum_but_goal(field)


def test_goal_is_one_and_blocked_is_zero(rng):
    free = random_map(rng)
    field = LaplaceMap(free).field((20, 25))
    assert field.log_u[20, 25] == 0.0
    assert np.all(field.log_u[~free] == -np.inf)
    assert np.all(field.log_u[field.reachable] <= 0.0)


def test_one_pixel_maze_beyond_the_smallest_double():
    free = perfect_maze(40, 40, seed=2, algorithm="backtracker")
    field = LaplaceMap(free).field((1, 1))
    depth = field.log_u[field.reachable].min()
    assert depth < -1500  # u is far below 1e-308 = e^-709
    assert field.levels >= 3  # so the rescaled re-solves were exercised
    assert field.reachable.sum() == free.sum()
    assert relative_harmonic_residual(field).max() < 1e-9
    assert_no_local_maximum_but_goal(field)


def test_harmonic_residual_small_everywhere(rng):
    free = random_map(rng, (60, 60), 0.3)
    field = LaplaceMap(free).field((30, 30))
    assert relative_harmonic_residual(field).max() < 1e-10
    assert_no_local_maximum_but_goal(field)


def test_unreachable_region_is_reported():
    free = np.ones((20, 30), bool)
    free[:, 15] = False  # a barrier splitting the room in two
    laplace = LaplaceMap(free)
    field = laplace.field((10, 5))
    assert field.reachable[:, :15].all()
    assert not field.reachable[:, 16:].any()
    assert np.all(field.directions[:, 16:] == 0.0)
    assert field.direction(10, 20) == (0.0, 0.0)
    assert not laplace.connected((10, 5), (10, 20))
    assert field.reference_point(10.0, 20.0, 5) == (10.0, 20.0)  # stays where it is


def test_goal_errors():
    free = np.ones((10, 10), bool)
    free[5, 5] = False
    laplace = LaplaceMap(free)
    with pytest.raises(GoalOccupied, match="blocked"):
        laplace.field((5, 5))
    with pytest.raises(GoalOutOfBounds, match="outside"):
        laplace.field((10, 0))
    with pytest.raises(GoalOutOfBounds):
        laplace.field((-1, 3))
    with pytest.raises(NoFreeSpace):
        LaplaceMap(np.zeros((4, 4), bool))


def test_planner_reports_walled_off_goal():
    free = np.ones((24, 32), bool)
    free[:, 16] = False
    geo = GridGeometry(24, 32, 0.1)
    planner = HarmonicPlanner(free, geo)
    with pytest.raises(GoalUnreachable, match="barrier"):
        planner.plan((0.5, 1.2), (2.8, 1.2))
    with pytest.raises(GoalOutOfBounds, match="off the"):
        planner.plan((0.5, 1.2), (3.5, 1.2))
    with pytest.raises(GoalOccupied, match="obstacle"):
        planner.plan((0.5, 1.2), (1.65, 1.2))


def test_planner_world_guidance_points_to_goal():
    free = np.ones((30, 40), bool)
    geo = GridGeometry(30, 40, 0.1)
    plan = HarmonicPlanner(free, geo).plan((0.55, 1.45), (3.45, 1.45))
    vx, vy = plan.direction(1.0, 1.45)
    assert vx > 0.99 and abs(vy) < 0.05
    path = plan.reference_path()
    assert np.allclose(path[0], (0.55, 1.45))
    assert np.allclose(path[-1], plan.goal_xy)
    x, y = plan.reference_point(1.05, 1.45, 4)
    assert x == pytest.approx(1.45, abs=1e-6) and y == pytest.approx(1.45, abs=1e-6)
