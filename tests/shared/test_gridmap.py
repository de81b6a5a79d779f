import numpy as np
import pytest

from shared.errors import BadMap
from shared.gridmap import format_octile_map, parse_octile_map


def test_parse_small_map():
    text = "type octile\nheight 2\nwidth 3\nmap\n.@.\nT..\n"
    free = parse_octile_map(text)
    assert free.tolist() == [[True, False, True], [False, True, True]]


def test_round_trip(rng):
    free = rng.random((7, 11)) < 0.6
    assert np.array_equal(parse_octile_map(format_octile_map(free)), free)


def test_shared_maps_parse(shared_map_path):
    free = parse_octile_map(shared_map_path("room-32-32-4").read_text())
    assert free.shape == (32, 32)
    assert 0 < free.sum() < free.size


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "no 'map' line"),
        ("type grid\nheight 1\nwidth 1\nmap\n.\n", "octile"),
        ("type octile\nheight x\nwidth 1\nmap\n.\n", "integer"),
        ("type octile\nheight 2\nwidth 1\nmap\n.\n", "2 rows"),
        ("type octile\nheight 1\nwidth 3\nmap\n..\n", "row 0 has 2 cells"),
        ("type octile\nheight 0\nwidth 3\nmap\n", "out of range"),
        ("type octile junk\nheight 1\nwidth 1\nmap\n.\n", "key value"),
    ],
)
def test_malformed_maps(text, match):
    with pytest.raises(BadMap, match=match):
        parse_octile_map(text)
