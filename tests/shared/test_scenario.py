"""Scenario files: the issue's example is read as written, and every malformed value is
refused with a message that names its key."""

import copy
import json

import pytest

from shared.errors import InvalidParameter, UnreadableInput
from shared.scenario import BoxMover, DiscMover, load_scenario, parse_scenario

EXAMPLE = {
    "name": "crossing",
    "size_m": [4.0, 3.0],
    "pixels": [320, 240],
    "obstacles": [
        {"box": [2.0, 1.5, 0.4, 0.6]},
        {"disc": [1.0, 2.2, 0.2]},
        {"polygon": [[3.0, 0.2], [3.6, 0.2], [3.3, 0.8]]},
    ],
    "movers": [
        {"disc": 0.18, "path": [[0, 2.0, 3.4], [8, 2.0, -0.4]]},
        {
            "box": [0.6, 0.1],
            "path": [[0, 1.0, 1.8], [5, 1.0, 1.8], [7, 1.0, 1.2], [20, 1.0, 1.2], [22, 1.0, 1.8]],
        },
    ],
    "ugvs": [{"id": "ugv1", "start": [0.3, 0.3, 0], "goal": [3.7, 2.0]}],
}


def test_the_documented_example_is_read_as_written():
    s = parse_scenario(EXAMPLE)
    assert s.name == "crossing" and s.size_m == (4.0, 3.0) and s.pixels == (320, 240)
    assert [type(o).__name__ for o in s.obstacles] == ["Box", "Disc", "Polygon"]
    person, door = s.movers
    assert isinstance(person, DiscMover) and person.disc == 0.18
    assert isinstance(door, BoxMover) and door.box == (0.6, 0.1)
    assert s.ugvs[0].start == (0.3, 0.3, 0.0) and s.ugvs[0].goal == (3.7, 2.0)


def test_movers_move_linearly_between_keyframes_and_hold_outside_them():
    person, door = parse_scenario(EXAMPLE).movers
    assert person.center_at(-1.0) == (2.0, 3.4)  # before the first keyframe: held
    assert person.center_at(4.0) == pytest.approx((2.0, 1.5))
    assert person.center_at(100.0) == (2.0, -0.4)  # after the last (and off the map)
    assert person.speed_at(1.0) == pytest.approx(3.8 / 8) and person.speed_at(9.0) == 0.0
    assert door.center_at(2.0) == (1.0, 1.8) and door.speed_at(2.0) == 0.0  # waits
    assert door.center_at(6.0) == pytest.approx((1.0, 1.5))  # closing


def mutated(change):
    data = copy.deepcopy(EXAMPLE)
    change(data)
    return data


@pytest.mark.parametrize(
    ("change", "names"),
    [
        (lambda d: d.update(colour="red"), "colour"),
        (lambda d: d["obstacles"].append({"circle": [1, 1, 1]}), "obstacles[3]"),
        (lambda d: d["obstacles"].append({"box": [1, 1, 1]}), "obstacles[3].box"),
        (lambda d: d["obstacles"].append({"disc": [1, 1, -0.2]}), "obstacles[3].disc"),
        (lambda d: d["obstacles"].append({"polygon": [[0, 0], [1, 1]]}), "obstacles[3].polygon"),
        (lambda d: d["movers"][0]["path"].append([5, 1, 1]), "movers[0].path"),
        (lambda d: d["movers"][0].update(path=[[-1, 0, 0]]), "movers[0].path[0][0]"),
        (lambda d: d["movers"][1].update(speed=2), "movers[1].speed"),
        (lambda d: d["movers"][1].pop("path"), "movers[1].path"),
        (lambda d: d["ugvs"][0].update(id="ugv\u00e9"), "ugvs[0].id"),
        (lambda d: d["ugvs"][0].update(goal=[1.0, float("nan")]), "ugvs[0].goal[1]"),
        (lambda d: d["ugvs"].append(dict(d["ugvs"][0])), "UGV ids must differ"),
        (lambda d: d.pop("ugvs"), "ugvs"),
        (lambda d: d.update(pixels=[320, "many"]), "pixels[1]"),
    ],
)
def test_a_malformed_scenario_is_refused_naming_the_key(change, names):
    with pytest.raises(InvalidParameter) as info:
        parse_scenario(mutated(change))
    message = str(info.value)
    assert message.startswith("scenario: ") and names in message


def test_files_that_cannot_be_scenarios_get_one_line_reasons(tmp_path):
    good = tmp_path / "crossing.json"
    good.write_text(json.dumps(EXAMPLE))
    assert load_scenario(good).name == "crossing"
    with pytest.raises(UnreadableInput, match="no such file"):
        load_scenario(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InvalidParameter, match="not JSON"):
        load_scenario(tmp_path / "bad.json")
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InvalidParameter):
        load_scenario(tmp_path / "deep.json")
    (tmp_path / "huge.json").write_bytes(b" " * (1024 * 1024 + 1))
    with pytest.raises(UnreadableInput, match="1 MiB"):
        load_scenario(tmp_path / "huge.json")
