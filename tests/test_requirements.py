"""Section 2 requirements: both ends of the payload range, the scenario's heights, rows 3, 4, 5 and 8."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from importlib import resources

import pytest

from swarm.scenario import Scenario
from swarm.world.airframe import Airframe
from swarm.world.requirements import requirement_rows, requirements_markdown

G = 9.80665
TEN_FT_M = 3.048


@pytest.fixture(scope="module")
def seed_rows():
    return {r.name: r for r in requirement_rows(Airframe.preset("seed"))}


def test_rows_cover_all_nine_requirements_in_the_papers_order(seed_rows):
    numbers = [r.number for r in seed_rows.values()]
    assert numbers == sorted(numbers) and set(numbers) == set(range(1, 10))


def test_payload_rows_at_both_ends_of_the_range_match_hand_computation(seed_rows):
    af = Airframe.preset("seed")
    m = af.mass_kg
    full_thrust_n = 4 * af.propulsion.max_thrust_per_rotor_n
    for p in (0.5, 1.0):
        tw = seed_rows[f"thrust-to-weight with {p:g} kg payload"]
        assert tw.value == pytest.approx(full_thrust_n / ((m + p) * G), rel=1e-12)
        # thrust-linear throttle map: the hover throttle is the inverse of the thrust-to-weight ratio
        assert seed_rows[f"hover throttle with {p:g} kg payload"].value == pytest.approx(
            100 / tw.value, rel=1e-9
        )
    assert seed_rows["thrust-to-weight with 1 kg payload"].value == pytest.approx(1.583, abs=0.002)
    assert seed_rows["thrust-to-weight with 1 kg payload"].passed
    # at 1 kg the seed misses the 10 min endurance and the 40-50 % throttle band: reported, not bent
    one_kg_life = seed_rows["battery life (hover) with 1 kg payload"]
    assert one_kg_life.value == pytest.approx(7.88, abs=0.02) and one_kg_life.passed is False
    assert seed_rows["battery life (hover) with 0.5 kg payload"].passed
    assert seed_rows["hover throttle with 1 kg payload"].value == pytest.approx(63.2, abs=0.1)
    assert seed_rows["hover throttle with 1 kg payload"].passed is False
    # the payload capacity must reach the top of the range: 1.132 kg >= 1 kg
    cap = seed_rows["payload capacity (at thrust-to-weight >= 1.5)"]
    assert (
        cap.value == pytest.approx(full_thrust_n / (1.5 * G) - m, rel=1e-12)
        and cap.lower == 1.0
        and cap.passed
    )


def test_drop_test_rows_are_free_fall_from_ten_feet(seed_rows):
    speed = seed_rows["drop test: impact speed after 10 ft"]
    assert speed.value == pytest.approx(math.sqrt(2 * G * TEN_FT_M), rel=1e-12)
    assert speed.value == pytest.approx(7.732, abs=1e-3)
    energy = seed_rows["drop test: impact energy after 10 ft (empty)"]
    mass = Airframe.preset("seed").mass_kg
    assert energy.value == pytest.approx(mass * G * TEN_FT_M, rel=1e-12)
    assert energy.value == pytest.approx(0.5 * mass * speed.value**2, rel=1e-12)
    assert "71.0 J with 1 kg" in energy.detail  # (1.3764 + 1) * 9.80665 * 3.048 = 71.03 J
    # the paper gives no limit for either: no verdict, and the Markdown says so
    assert speed.passed is None and energy.passed is None and speed.limit == "none stated"


def test_rows_the_model_cannot_compute_say_not_modelled_and_why(seed_rows):
    for name in ("autonomous take-off, hover, traverse, landing", "propeller guards"):
        row = seed_rows[name]
        assert not row.modelled and row.passed is None and math.isnan(row.value) and row.detail
    assert "no guard in the bill of materials" in seed_rows["propeller guards"].detail
    md = requirements_markdown(list(seed_rows.values()))
    assert "| 8 | propeller guards | - | none stated | not modelled |" in md


def test_guard_components_are_counted_when_the_airframe_has_them():
    data = tomllib.loads(resources.files("swarm.world").joinpath("presets", "seed.toml").read_text("utf-8"))
    data["component"].append(
        {"name": "prop_guard", "mass_kg": 0.012, "count": 4, "shape": "box", "size_m": [0.17, 0.17, 0.01],
         "placement": "rotors", "offset_m": [0.0, 0.0, 0.0], "source": "test ring"}
    )  # fmt: skip
    af = Airframe.from_dict(data)
    rows = {r.name: r for r in requirement_rows(af)}
    guard = rows["propeller guards (mass)"]
    assert guard.modelled and guard.value == pytest.approx(0.048)
    energy = rows["drop test: impact energy after 10 ft (empty)"]
    assert energy.value == pytest.approx((Airframe.preset("seed").mass_kg + 0.048) * G * TEN_FT_M, rel=1e-9)


def test_sensor_and_link_rows_come_from_the_scenario(seed_rows):
    sc = Scenario.default()
    sensor = seed_rows["sensors: range to distant objects (landmark detector)"]
    assert sensor.value == sc.sensors.detector_range_m and sensor.number == 3 and sensor.passed is None
    assert "camera, imu" in sensor.detail
    link = seed_rows["wireless link: range between drones"]
    assert link.value == sc.sensors.communication_radius_m and "receiver" in link.detail
    other = sc.with_overrides({"sensors.communication_radius_m": 12.0, "sensors.detector_range_m": 8.0})
    rows = {r.name: r for r in requirement_rows(Airframe.preset("seed"), other)}
    assert rows["wireless link: range between drones"].value == 12.0
    assert rows["sensors: range to distant objects (landmark detector)"].value == 8.0


def test_cruise_height_and_ceiling_come_from_the_scenario(seed_rows):
    assert seed_rows["cruise height"].value == pytest.approx(1.8 / 0.3048)  # the default scenario's 1.8 m
    assert "4.92-6.89 ft, outside 5-7 ft" in seed_rows["cruise height"].detail  # 1.5 m and 2.1 m layers
    sc = Scenario.default().with_overrides({"world.cruise_altitude_m": 2.5, "world.ceiling_m": 2.9})
    rows = {r.name: r for r in requirement_rows(Airframe.preset("seed"), sc)}
    assert (
        rows["cruise height"].value == pytest.approx(2.5 / 0.3048) and rows["cruise height"].passed is False
    )
    assert (
        rows["mission ceiling"].value == pytest.approx(2.9 / 0.3048)
        and rows["mission ceiling"].passed is False
    )
    override = {r.name: r for r in requirement_rows(Airframe.preset("seed"), sc, cruise_altitude_m=1.7)}
    assert override["cruise height"].value == pytest.approx(1.7 / 0.3048) and override["cruise height"].passed


def test_airframe_cli_takes_the_cruise_height_from_a_scenario_file(tmp_path):
    text = resources.files("swarm").joinpath("scenarios", "default.toml").read_text("utf-8")
    data = tomllib.loads(text)
    assert "cruise_altitude_m" in data["world"]
    path = tmp_path / "high.toml"
    path.write_text(
        text.replace(f"cruise_altitude_m = {data['world']['cruise_altitude_m']}", "cruise_altitude_m = 2.4")
    )
    out = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "airframe", "--scenario", str(path), "--json"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    rows = {r["name"]: r for r in doc["requirements"]}
    assert (
        rows["cruise height"]["value"] == pytest.approx(2.4 / 0.3048)
        and rows["cruise height"]["pass"] is False
    )
    guards = rows["propeller guards"]
    assert (
        guards["pass"] is None and guards["modelled"] is False and guards["value"] is None
    )  # no NaN in JSON
    bad = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "airframe", "--scenario", str(tmp_path / "nope.toml")],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "nope.toml" in bad.stderr
