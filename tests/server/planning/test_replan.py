import numpy as np
import pytest

from bench.live_variants import AGGREGATION, GCR, STATIC_SCALE
from server.planning.hpf import HarmonicPlanner, LaplaceMap
from server.planning.live import LiveField, LiveFieldSolver
from shared.errors import GoalOccupied, GoalOutOfBounds, NoFreeSpace
from shared.geometry import GridGeometry
from shared.mazes import perfect_maze
from tests import fields

SHAPE = (60, 80)


def static_map(rng, shape=SHAPE):
    """A room with a few boxes and a wall with two doorways, like a workspace."""
    free = np.ones(shape, dtype=bool)
    h, w = shape
    for _ in range(6):
        r, c = int(rng.integers(2, h - 10)), int(rng.integers(2, w - 10))
        free[r : r + int(rng.integers(3, 8)), c : c + int(rng.integers(3, 8))] = False
    free[:, w // 2] = False
    free[8:14, w // 2] = True
    free[h - 14 : h - 8, w // 2] = True
    return free


def disc(shape, row, col, radius):
    rows, cols = np.ogrid[: shape[0], : shape[1]]
    return (rows - row) ** 2 + (cols - col) ** 2 <= radius**2


def assert_matches_direct(field, free, goal):
    exact = LaplaceMap(free).field(goal)
    assert np.array_equal(field.reachable, exact.reachable)
    reach = exact.reachable
    err = np.abs(field.log_u[reach] - exact.log_u[reach]) / np.maximum(1.0, -exact.log_u[reach])
    assert err.max() < 1e-6
    assert np.all(field.log_u[~reach] == -np.inf)
    assert field.log_u[goal] == 0.0


def assert_guides(field):
    assert fields.local_maxima(field.log_u) == [list(field.goal)]
    starts = np.argwhere(field.reachable)
    assert set(field.outcomes(starts)) == {"reached"}


def test_moving_discs_agree_with_the_direct_solver(rng):
    static = static_map(rng)
    goal = (30, 70)
    static[goal] = True
    solver = LiveFieldSolver(static)
    methods = set()
    for frame in range(10):
        live = static & ~disc(SHAPE, 15 + 2 * frame, 5 + 3 * frame, 5)
        live &= ~disc(SHAPE, 45 - frame, 60 - 2 * frame, 4)
        live[goal] = True
        field = solver.field(live, goal)
        methods.add(solver.last_method)
        assert_matches_direct(field, live, goal)
    # The first frame starts from the static field, the others from the previous one.
    assert {"static-geometric", "warm-geometric"} <= methods


def test_corridor_closed_then_reopened(rng):
    static = static_map(rng)
    goal = (30, 70)
    static[goal] = True
    solver = LiveFieldSolver(static)
    w = SHAPE[1] // 2
    for frame in range(8):
        live = static.copy()
        if 2 <= frame < 5:
            live[:, w - 1 : w + 2] = False  # both doorways shut: the left half is cut off
        field = solver.field(live, goal)
        assert_matches_direct(field, live, goal)
        if 2 <= frame < 5:
            assert not field.reachable[:, : w - 1].any()
        else:
            assert field.reachable[30, 5]
    assert_guides(field)


def test_goal_change_and_cells_freed_beyond_the_static_map(rng):
    static = static_map(rng)
    solver = LiveFieldSolver(static)
    for goal in [(30, 70), (30, 70), (10, 10), (50, 20)]:
        live = static.copy()
        live[goal] = True
        live[20:24, 30:50] = True  # part of the wall and boxes gone (not in the static map)
        field = solver.field(live, goal)
        assert field.goal == goal
        assert_matches_direct(field, live, goal)


def test_guidance_on_replanned_fields(rng):
    static = static_map(rng)
    goal = (30, 70)
    static[goal] = True
    solver = LiveFieldSolver(static)
    for frame in range(4):
        live = static & ~disc(SHAPE, 30, 10 + 8 * frame, 6)
        live[goal] = True
        assert_guides(solver.field(live, goal))


def test_maze_beyond_the_smallest_double_is_never_flat():
    free = perfect_maze(40, 40, seed=2, algorithm="backtracker")
    solver = LiveFieldSolver(free)
    for frame in range(3):
        live = free.copy()
        if frame == 1:
            live[1, 9] = False  # a corridor blocked near the goal: a region is cut off
        field = solver.field(live, (1, 1))
        exact = LaplaceMap(live).field((1, 1))
        assert np.array_equal(field.reachable, exact.reachable)
        reach = field.reachable
        assert field.log_u[reach].min() < -1500  # u far below 1e-308, still resolved
        assert fields.relative_harmonic_residual(field.log_u, field.goal).max() < 1e-7
        assert fields.local_maxima(field.log_u) == [[1, 1]]


def test_errors_are_those_of_the_direct_solver(rng):
    static = static_map(rng)
    solver = LiveFieldSolver(static)
    blocked = tuple(int(v) for v in np.argwhere(~static)[0])
    with pytest.raises(GoalOccupied):
        solver.field(static, blocked)
    for goal in [(-1, 5), (5, SHAPE[1]), (SHAPE[0], 0)]:
        with pytest.raises(GoalOutOfBounds):
            solver.field(static, goal)
    with pytest.raises(NoFreeSpace):
        solver.field(np.zeros(SHAPE, dtype=bool), (1, 1))
    with pytest.raises(ValueError):
        solver.field(np.ones((5, 5), dtype=bool), (1, 1))


def test_alternatives_agree_too(rng):
    """The candidates not chosen, which bench.replan --alternatives times."""
    static = static_map(rng)
    goal = (30, 70)
    static[goal] = True
    for options in [STATIC_SCALE, GCR, AGGREGATION]:
        solver = LiveFieldSolver(static, **options)
        for frame in range(3):
            live = static & ~disc(SHAPE, 20, 10 + 4 * frame, 5)
            live[goal] = True
            assert_matches_direct(solver.field(live, goal), live, goal)


def test_the_planner_replans_with_the_live_field(rng):
    """hpf imports nothing of the live package, which gives it LiveField when imported."""
    static = static_map(rng)
    goal = (30, 70)
    static[goal] = True
    geometry = GridGeometry(SHAPE[0], SHAPE[1], 0.0125)
    planner = HarmonicPlanner(static, geometry)
    live = planner.prepare_live()
    assert isinstance(live, LiveField)
    xy = geometry.pixel_to_world(*goal)
    plan = planner.replan(static, geometry.pixel_to_world(30, 5), xy)
    assert plan.field.reachable[live.coarse_cell(xy)]
    assert planner.replan_method == "static-geometric@40x30"
