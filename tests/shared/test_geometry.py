import pytest

from shared.errors import InvalidParameter
from shared.geometry import GridGeometry


def test_reference_workspace_pixel_size():
    geo = GridGeometry.from_workspace_size(240, 320, (4.0, 3.0))
    assert geo.resolution_m == pytest.approx(0.0125)
    assert geo.size_m == pytest.approx((4.0, 3.0))


def test_design_formula_and_round_trip():
    geo = GridGeometry(240, 320, 0.0125)
    # DESIGN.md: x = (col + 0.5) s, y = (H - row - 0.5) s.
    assert geo.pixel_to_world(0, 0) == pytest.approx((0.00625, 2.99375))
    assert geo.pixel_to_world(239, 319) == pytest.approx((3.99375, 0.00625))
    for row, col in [(0.0, 0.0), (10.25, 200.75), (239.0, 319.0)]:
        assert geo.world_to_pixel(*geo.pixel_to_world(row, col)) == pytest.approx((row, col))


def test_y_points_up():
    geo = GridGeometry(240, 320, 0.0125)
    _, y_top = geo.pixel_to_world(0, 5)
    _, y_bottom = geo.pixel_to_world(200, 5)
    assert y_top > y_bottom


def test_cell_of_and_contains():
    geo = GridGeometry(10, 20, 0.1)
    assert geo.cell_of(2.4, 3.6) == (2, 4)
    assert geo.contains_pixel(-0.5, -0.5)
    assert not geo.contains_pixel(9.5, 0)


def test_non_square_pixels_rejected():
    with pytest.raises(InvalidParameter, match="square pixels"):
        GridGeometry.from_workspace_size(240, 320, (4.0, 4.0))


@pytest.mark.parametrize("args", [(0, 10, 0.1), (10, 10, 0.0), (10, 10, -1.0)])
def test_bad_geometry(args):
    with pytest.raises(InvalidParameter):
        GridGeometry(*args)
