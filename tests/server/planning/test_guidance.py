import itertools

import numpy as np
import pytest

from server.planning import guidance
from server.planning.hpf import HarmonicField, LaplaceMap
from server.planning.sor import sor_phi
from shared.gridmap import parse_octile_map
from shared.mazes import perfect_maze


def all_reached(field):
    starts = np.argwhere(field.reachable)
    outcomes = field.outcomes(starts)
    failed = [tuple(s) for s, o in zip(starts, outcomes, strict=True) if o != "reached"]
    return failed


def path_stays_free(field, path):
    cells = np.floor(path + 0.5).astype(int)
    if not field.free[cells[:, 0], cells[:, 1]].all():
        return False
    # Between points too: sample each segment finely.
    for a, b in itertools.pairwise(path):
        for t in np.linspace(0, 1, 9):
            r, c = np.floor(a + t * (b - a) + 0.5).astype(int)
            if not field.free[r, c]:
                return False
    return True


@pytest.mark.parametrize(
    ("name", "goal"),
    [("room-32-32-4", (1, 3)), ("random-64-64-20", None), ("warehouse-10-20-10-2-1", None)],
)
def test_every_start_reaches_goal_on_shared_maps(shared_map_path, name, goal):
    free = parse_octile_map(shared_map_path(name).read_text())
    if goal is None:
        cells = np.argwhere(free)
        goal = tuple(cells[len(cells) // 2])
    field = LaplaceMap(free).field(goal)
    assert all_reached(field) == []


@pytest.mark.parametrize("algorithm", ["prim", "backtracker"])
def test_every_start_reaches_goal_in_one_pixel_maze(algorithm):
    free = perfect_maze(30, 30, seed=4, algorithm=algorithm)
    field = LaplaceMap(free).field((31, 31))
    assert all_reached(field) == []


def test_every_start_reaches_goal_on_random_maps(rng):
    for _ in range(4):
        free = rng.random((50, 70)) > 0.35
        free[25, 35] = True
        field = LaplaceMap(free).field((25, 35))
        assert all_reached(field) == []


def test_streamlines_never_enter_blocked_cells():
    free = perfect_maze(12, 12, seed=1, algorithm="prim")
    free[5:8, 3:20] = True  # an open room inside the maze, for diagonal motion
    field = LaplaceMap(free).field((1, 1))
    for start in np.argwhere(field.reachable)[::7]:
        line = field.streamline(*start)
        assert line.reached
        assert path_stays_free(field, line.path)
        assert tuple(line.path[-1]) == (1.0, 1.0)


def test_direction_is_unit_and_climbs():
    free = np.ones((40, 40), bool)
    free[10:30, 18:22] = False
    field = LaplaceMap(free).field((20, 35))
    norms = np.linalg.norm(field.directions, axis=2)
    mask = field.reachable.copy()
    mask[field.goal] = False
    assert np.allclose(norms[mask], 1.0)
    # Near the wall's upper end, just left of it, the way round is up (row decreasing).
    vr, _ = field.direction(13.0, 16.0)
    assert vr < -0.3


def test_reference_point_lookahead():
    free = np.ones((30, 60), bool)
    field = LaplaceMap(free).field((15, 55))
    r0, c0 = 15.0, 5.0
    for steps in (1, 3, 8):
        r, c = field.reference_point(r0, c0, steps)
        assert np.hypot(r - r0, c - c0) == pytest.approx(steps, rel=1e-6)
        assert guidance.potential(field.log_u, r, c) > guidance.potential(field.log_u, r0, c0)
    assert field.reference_point(r0, c0, 0) == (r0, c0)
    with pytest.raises(ValueError):
        field.reference_point(r0, c0, -1)


def test_streamline_from_unreachable_or_blocked_start():
    free = np.ones((10, 20), bool)
    free[:, 10] = False
    field = LaplaceMap(free).field((5, 2))
    assert field.streamline(5, 10).outcome == "blocked_start"
    assert field.streamline(5, 15).outcome == "blocked_start"  # u is 0 over there


def test_phi_form_sor_goes_flat_on_room_map(shared_map_path):
    # The paper's own solver loses the field where u < 1e-16: the flat-field failure
    # that the log-space solver exists to avoid.
    free = parse_octile_map(shared_map_path("room-32-32-4").read_text())
    goal = (1, 3)
    ours = LaplaceMap(free).field(goal)
    sor_log_u, _ = sor_phi(free, goal)
    flat = ours.reachable & ~np.isfinite(sor_log_u)
    assert flat.any()
    sor_field = HarmonicField(free, goal, sor_log_u)
    outcomes = sor_field.outcomes(np.argwhere(ours.reachable))
    assert outcomes.count("reached") < len(outcomes)
    assert all_reached(ours) == []
