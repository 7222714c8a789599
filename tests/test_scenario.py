"""Scenario TOML files: the default, overrides, fleet resizing, and one test per kind of bad file."""

from __future__ import annotations

import subprocess
import sys

import pytest

from swarm.errors import SwarmInputError
from swarm.scenario import Scenario

GOOD = """
name = "t"
[items.box]
weight_kg = 0.5
[[buildings]]
name = "tower"
center_m = [20.0, 20.0]
size_m = [10.0, 10.0, 20.0]
[[stations]]
name = "home"
position_m = [5.0, 5.0, 0.0]
[[drones]]
start_m = [5.0, 6.0, 0.1]
[[requests]]
name = "r"
position_m = [35.0, 35.0]
items = { box = 1 }
"""


def test_default_scenario_has_the_documented_fleet_and_round_trips():
    sc = Scenario.default()
    assert [d.name for d in sc.drones] == ["drone_0", "drone_1", "drone_2"]
    assert len(sc.stations) == 2 and len(sc.buildings) == 4
    assert any(r.arrival_s > 0 for r in sc.requests)
    assert Scenario.from_dict(sc.to_dict()) == sc


def test_overrides_and_num_drones():
    sc = Scenario.default().with_overrides(
        {"wind.gust_std_m_s": 1.25, "drones.2.charge": 0.5, "num_drones": 12}
    )
    assert sc.wind.gust_std_m_s == 1.25 and sc.drones[2].charge == 0.5
    assert len(sc.drones) == 12 and sc.drones[11].name == "drone_11"
    starts = [d.start_m[:2] for d in sc.drones]
    for i, a in enumerate(starts):  # parked apart, none inside a building
        for b in starts[i + 1 :]:
            assert (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 > 1.0
        assert not any(bd.contains(a[0], a[1], 0.0) for bd in sc.buildings)
    assert len(Scenario.default().with_overrides({"num_drones": 1}).drones) == 1


def _write(tmp_path, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('name = "t"', 'name = "t"\nwnd = 3', "wnd: unknown key"),
        ('start_m = [5.0, 6.0, 0.1]', 'start_m = [5.0, 6.0, 0.1]\ncharge = "full"', "drones[0].charge: expected a number"),
        ("weight_kg = 0.5", "weight_kg = -0.5", "items.box.weight_kg: a mass must be positive"),
        ("start_m = [5.0, 6.0, 0.1]", "start_m = [20.0, 21.0, 0.1]", "drones[0].start_m: the drone starts inside building 'tower'"),
        ("items = { box = 1 }", "items = { crate = 1 }", "requests[0].items.crate: unknown item"),
        ('name = "r"', 'name = "r"\narrival_s = -4.0', "requests[0].arrival_s: must not be negative"),
        ("start_m = [5.0, 6.0, 0.1]", "start_m = [500.0, 6.0, 0.1]", "drones[0].start_m: (500, 6) is outside the world"),
        ('start_m = [5.0, 6.0, 0.1]', 'start_m = [5.0, 6.0, 0.1]\nairframe = "blimp"', "drones[0].airframe: 'blimp' is neither"),
    ],
    ids=["unknown-key", "wrong-type", "negative-mass", "drone-in-building", "unknown-item", "negative-time",
         "outside-world", "unknown-airframe"],
)  # fmt: skip
def test_bad_scenario_file_stops_with_one_line(tmp_path, old, new, message):
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(SwarmInputError) as info:
        Scenario.from_file(path)
    assert str(info.value).startswith(message), str(info.value)
    proc = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "scenario", str(path)], capture_output=True, text=True
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarm: error: " + message)


def test_good_file_validates_from_the_cli(tmp_path):
    path = _write(tmp_path, GOOD)
    proc = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "scenario", str(path)], capture_output=True, text=True
    )
    assert proc.returncode == 0 and "1 drones" in proc.stdout


def test_toml_syntax_error_is_one_line(tmp_path):
    path = _write(tmp_path, "name = [unclosed")
    with pytest.raises(SwarmInputError, match="bad.toml: not valid TOML"):
        Scenario.from_file(path)
