"""Two UGV processes under one camera process, driven to their goals by one server:
``ispace demo --ugvs 2`` as the docs show it, whose report says what each saw and did."""

from __future__ import annotations

import math
import re

import pytest

import ispace_cli
from camera_sim.scenes import builtin_scenario
from tests.documented import documented

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_two_ugvs_under_one_camera_reach_their_goals(capsys):
    spec = builtin_scenario("fleet-swap")
    entries = spec.ugvs[:2]  # the demo's two UGVs swap a diagonal
    status = ispace_cli.main(documented("ispace demo --ugvs 2"))
    out = capsys.readouterr().out
    assert status == 0, out  # 0: every UGV arrived
    # Listed by priority; each seen by its own marker, where it stands.
    seen = re.search(r"^seen +(.*)$", out, re.M)
    assert seen, out
    where = re.findall(r"(\w+) \(marker (\d+)\) at \(([-\d.]+), ([-\d.]+)\)", seen.group(1))
    assert [(w[0], int(w[1])) for w in where] == [("ugv1", 0), ("ugv2", 1)], seen.group(1)
    for (_, _, x, y), entry in zip(where, entries, strict=True):
        assert math.dist((float(x), float(y)), entry.start[:2]) < 0.03
    # A run each, both arrived, each where its goal is (by its own true pose).
    runs = re.findall(r"^goal +(\w+) to .* run (\d+)$", out, re.M)
    assert [r[0] for r in runs] == ["ugv1", "ugv2"] and len({r[1] for r in runs}) == 2
    for entry in entries:
        result = re.search(
            rf"^result +{entry.id}: (\w+), .* ends ([\d.]+) m from its goal$", out, re.M
        )
        assert result, out
        assert result.group(1) == "arrived" and float(result.group(2)) < 0.10
    # They crossed the room head-on along one diagonal, and never touched.
    approach = re.search(r"^fleet +closest approach of two UGVs ([\d.]+) m", out, re.M)
    assert approach and float(approach.group(1)) > 0.20, out
