"""Scenario files: the issue's example is read as written, and every malformed value is
refused with a message that names its key."""

import copy
import json
from pathlib import Path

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
    with pytest.raises(InvalidParameter, match="not valid JSON"):
        load_scenario(tmp_path / "bad.json")
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InvalidParameter):
        load_scenario(tmp_path / "deep.json")
    (tmp_path / "huge.json").write_bytes(b" " * (1024 * 1024 + 1))
    with pytest.raises(UnreadableInput, match="1 MiB"):
        load_scenario(tmp_path / "huge.json")


# -- bounds: what the server would refuse, and the work a frame may cost (issue 24) ----


def test_a_device_or_pipe_is_read_no_further_than_the_limit():
    with pytest.raises(UnreadableInput, match="1 MiB"):
        load_scenario(Path("/dev/zero"))


def test_a_whole_number_too_long_to_read_is_one_line(tmp_path):
    path = tmp_path / "digits.json"
    path.write_text(
        json.dumps(EXAMPLE).replace('"pixels": [320, 240]', f'"pixels": [{"1" * 5000}, 240]')
    )
    with pytest.raises(InvalidParameter, match="5000 digits") as info:
        load_scenario(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize("heading", [1e308, -1e308, 361.0, 1e6])
def test_a_start_heading_is_a_heading(heading):
    with pytest.raises(InvalidParameter, match=r"ugvs\[0\]\.start\[2\]"):
        parse_scenario(mutated(lambda d: d["ugvs"][0].update(start=[0.3, 0.3, heading])))
    assert parse_scenario(mutated(lambda d: d["ugvs"][0].update(start=[0.3, 0.3, -360]))).ugvs


def test_pixels_the_server_would_refuse_are_refused_at_load():
    from shared.limits import MAX_WORKSPACE_PIXELS

    big = mutated(lambda d: d.update(size_m=[4.0, 3.0], pixels=[4096, 3072]))
    with pytest.raises(InvalidParameter, match="pixels") as info:
        parse_scenario(big)
    assert str(MAX_WORKSPACE_PIXELS) in str(info.value)
    fine = mutated(lambda d: d.update(size_m=[4.0, 3.0], pixels=[1280, 960]))
    assert parse_scenario(fine).pixels == (1280, 960)


def test_pixels_are_square():
    with pytest.raises(InvalidParameter, match="square"):
        parse_scenario(mutated(lambda d: d.update(size_m=[4.0, 3.0], pixels=[320, 320])))


def person(r=0.18):
    return {"disc": r, "path": [[0, 2.0, 3.4], [8, 2.0, -0.4]]}


@pytest.mark.parametrize(
    ("movers", "says"),
    [
        ([{"box": [1e4, 1e4], "path": [[0, 2.0, 1.5]]}] * 1000, "movers"),
        ([{"box": [1e4, 1e4], "path": [[0, 2.0, 1.5]]}], "larger than the 4 x 3 m workspace"),
        ([{"box": [4.5, 0.1], "path": [[0, 2.0, 1.5]]}], "larger than the 4 x 3 m workspace"),
        ([person(1.6)], "larger than the 4 x 3 m workspace"),
        ([person(0.1)] * 101, "at most 100"),
        ([{"box": [3.9, 2.9], "path": [[0, 2.0, 1.5]]}] * 2, "more than the workspace"),
    ],
)
def test_movers_are_few_and_no_larger_than_the_workspace(movers, says):
    with pytest.raises(InvalidParameter, match=says):
        parse_scenario(mutated(lambda d: d.update(movers=movers)))


def test_the_built_in_movers_are_within_the_bounds():
    assert len(parse_scenario(mutated(lambda d: d.update(movers=[person()] * 100))).movers) == 100


def fleet(pixels):
    return mutated(
        lambda d: d.update(
            pixels=pixels,
            ugvs=[
                {"id": "ugv1", "start": [0.4, 0.4, 0], "goal": [3.6, 2.6]},
                {"id": "ugv2", "start": [3.6, 2.6, 180], "goal": [0.4, 0.4]},
            ],
        )
    )


def test_a_fleet_at_a_resolution_too_coarse_for_markers_is_refused_at_load():
    with pytest.raises(InvalidParameter, match="too coarse for markers") as info:
        parse_scenario(fleet([320, 240]))
    assert "640 x 480" in str(info.value)
    assert len(parse_scenario(fleet([640, 480])).ugvs) == 2
    # One UGV with a marker of its own needs the resolution too; one without does not.
    with pytest.raises(InvalidParameter, match="too coarse for markers"):
        parse_scenario(mutated(lambda d: d["ugvs"][0].update(marker=3)))


def test_the_server_and_the_scenario_share_the_markers_rule():
    from server.fleet import _too_coarse
    from shared.geometry import GridGeometry
    from shared.limits import too_coarse_for_markers

    coarse, fine = GridGeometry(240, 320, 4.0 / 320), GridGeometry(480, 640, 4.0 / 640)
    assert too_coarse_for_markers(fine) is None
    said = too_coarse_for_markers(coarse)
    assert said is not None and said in _too_coarse(coarse)
