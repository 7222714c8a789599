"""Airframe from its bill of materials: mass properties, presets, requirement figures, bad files."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from swarm.errors import SwarmInputError
from swarm.world.airframe import Airframe, shape_inertia
from swarm.world.requirements import requirement_rows

MINIMAL = {
    "name": "two_parts",
    "geometry": {"arm_length_m": 0.2},
    "propulsion": {
        "thrust_coefficient_n_per_rad2_s2": 1e-5,
        "drag_torque_coefficient_nm_per_rad2_s2": 2e-7,
        "max_rotor_speed_rad_s": 1000.0,
        "motor_time_constant_s": 0.05,
        "rotor_inertia_kg_m2": 1e-6,
        "prop_diameter_m": 0.2,
    },
    "battery": {"cells_series": 3, "capacity_ah": 2.0, "internal_resistance_ohm": 0.02},
    "component": [
        {"name": "a", "mass_kg": 1.0, "shape": "box", "size_m": [0.2, 0.1, 0.05], "position_m": [0.1, 0, 0]},
        {"name": "b", "mass_kg": 3.0, "shape": "sphere", "size_m": [0.05], "position_m": [-0.1, 0, 0.2]},
    ],
}


def test_two_component_mass_properties_match_hand_calculation():
    af = Airframe.from_dict(MINIMAL)
    mp = af.computed_mass_properties
    # hand calculation: com = (1 * (0.1, 0, 0) + 3 * (-0.1, 0, 0.2)) / 4 = (-0.05, 0, 0.15)
    assert mp.mass_kg == pytest.approx(4.0)
    np.testing.assert_allclose(mp.com, [-0.05, 0.0, 0.15], atol=1e-12)
    # box about own centroid: m/12 (ly^2+lz^2, lx^2+lz^2, lx^2+ly^2); sphere 2/5 m r^2
    box = np.diag([(0.01 + 0.0025) / 12, (0.04 + 0.0025) / 12, (0.04 + 0.01) / 12])
    sph = np.eye(3) * 0.4 * 3.0 * 0.05**2
    d_a = np.array([0.15, 0.0, -0.15])  # a relative to com
    d_b = np.array([-0.05, 0.0, 0.05])
    expected = box + sph
    for m, d in ((1.0, d_a), (3.0, d_b)):
        expected = expected + m * (d @ d * np.eye(3) - np.outer(d, d))
    np.testing.assert_allclose(mp.inertia, expected, rtol=1e-12, atol=1e-15)
    # the xz product of inertia is non-zero for this off-axis layout: -sum m dx dz
    assert mp.inertia[0, 2] == pytest.approx(-(1.0 * 0.15 * -0.15 + 3.0 * -0.05 * 0.05))


def test_cylinder_inertia_formula():
    inertia = shape_inertia("cylinder", 2.0, (0.1, 0.3))
    np.testing.assert_allclose(np.diag(inertia), [2 * (3 * 0.01 + 0.09) / 12] * 2 + [0.5 * 2 * 0.01])


@pytest.mark.parametrize("name", ["seed", "quad_sim"], ids=["seed", "quad_sim"])
def test_presets_load_and_have_positive_definite_inertia(name):
    af = Airframe.preset(name)
    assert np.all(np.linalg.eigvalsh(af.inertia) > 0)
    assert af.rotor_positions_m.shape == (4, 3)
    # plus configuration: rotor 1 front, 2 left, 3 back, 4 right
    np.testing.assert_allclose(
        af.rotor_positions_m[:, :2] / af.arm_length_m, [[1, 0], [0, 1], [-1, 0], [0, -1]]
    )
    assert af.spin_directions == (-1, 1, -1, 1)


def test_quad_sim_preset_reproduces_reference_figures():
    af = Airframe.preset("quad_sim")
    assert af.mass_kg == pytest.approx(1.023)
    np.testing.assert_allclose(np.diag(af.inertia), [0.0095, 0.0095, 0.018576])
    # the computed figures from its component masses agree in mass, and in inertia to ~5 %
    assert af.computed_mass_properties.mass_kg == pytest.approx(1.023, abs=1e-9)
    np.testing.assert_allclose(np.diag(af.computed_mass_properties.inertia), np.diag(af.inertia), rtol=0.06)
    rpm = af.hover_rotor_speed_rad_s() * 60 / (2 * math.pi)
    assert rpm == pytest.approx(4108, abs=2)  # reference: about 4108 rpm
    assert 100 * af.hover_throttle() == pytest.approx(38.9, abs=0.05)  # reference: 38.9 %
    ct_rpm = af.propulsion.thrust_coefficient / (60 / (2 * math.pi)) ** 2
    assert ct_rpm == pytest.approx(1.4865e-7, rel=1e-4)
    assert af.propulsion.max_rotor_speed_rad_s * 60 / (2 * math.pi) == pytest.approx(
        80.584 * 100 + 976.2, rel=1e-4
    )
    # the speed-linear map cuts the motor below 5 % throttle
    assert af.propulsion.speed_for_throttle(0.04) == 0.0
    assert af.propulsion.speed_for_throttle(0.5) * 60 / (2 * math.pi) == pytest.approx(
        80.584 * 50 + 976.2, rel=1e-4
    )


def test_mixer_signs_follow_plus_layout_and_spin():
    af = Airframe.preset("seed")
    kf, km, d = af.propulsion.thrust_coefficient, af.propulsion.drag_torque_coefficient, af.arm_length_m
    w2 = np.array([1.0, 2.0, 3.0, 4.0])
    thrust, tx, ty, tz = af.mixer @ w2
    assert thrust == pytest.approx(kf * 10)
    assert tx == pytest.approx(d * kf * (2 - 4))  # roll: left minus right
    assert ty == pytest.approx(d * kf * (3 - 1))  # pitch: back minus front
    assert tz == pytest.approx(km * (1 - 2 + 3 - 4))  # clockwise front/back push the body counter-clockwise


def test_seed_requirement_figures():
    rows = {r.name: r for r in requirement_rows(Airframe.preset("seed"))}
    assert rows["total mass (empty)"].value == pytest.approx(1.3764, abs=1e-3)
    assert rows["total mass (empty)"].passed
    assert rows["maximum width"].value == pytest.approx((2 * 0.225 + 0.1524) / 0.0254)
    life = rows["battery life (hover) with 0.5 kg payload"]
    assert life.value > 10.0 and life.passed
    throttle, tw = rows["hover throttle with 0.5 kg payload"], rows["thrust-to-weight with 0.5 kg payload"]
    assert throttle.value == pytest.approx(49.9, abs=0.1)
    # thrust-linear throttle: hover throttle is the inverse of the thrust-to-weight ratio
    assert throttle.value / 100 == pytest.approx(1 / tw.value, rel=1e-9)
    assert tw.value == pytest.approx(2.005, abs=0.002)
    assert tw.passed is False  # misses the 2:1 upper bound by 0.005: reported, not bent


def test_quad_sim_requirement_figures():
    af = Airframe.preset("quad_sim")
    rows = {r.name: r for r in requirement_rows(af)}
    assert "empty: 38.9 %" in rows["hover throttle with 0.5 kg payload"].detail
    assert af.thrust_to_weight(0.0) == pytest.approx(4.838, abs=0.005)
    for p in (0.5, 1.0):  # the weight grows by the payload, the full thrust stays
        tw = rows[f"thrust-to-weight with {p:g} kg payload"]
        assert tw.value == pytest.approx(af.thrust_to_weight(0.0) * af.mass_kg / (af.mass_kg + p), rel=1e-12)
        assert tw.passed is False
    # speed-linear map: 50.08 % at 0.5 kg, just above the 40-50 % band
    assert rows["hover throttle with 0.5 kg payload"].value == pytest.approx(50.08, abs=0.05)
    assert rows["hover throttle with 0.5 kg payload"].passed is False
    assert rows["maximum width"].passed and rows["total mass (empty)"].passed


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["component"][0].__setitem__("mass_kg", -1.0), "component[a].mass_kg"),
        (lambda d: d["component"][0].__setitem__("colour", "red"), "component[0].colour"),
        (
            lambda d: d["propulsion"].__setitem__("motor_time_constant_s", "fast"),
            "propulsion.motor_time_constant_s",
        ),
        (lambda d: d["component"][1].__setitem__("shape", "cone"), "component[b].shape"),
        (lambda d: d.__setitem__("component", []), "component"),
    ],
    ids=["negative-mass", "unknown-key", "wrong-type", "unknown-shape", "no-components"],
)
def test_bad_airframe_names_the_field(mutate, field):
    import copy

    data = copy.deepcopy(MINIMAL)
    mutate(data)
    with pytest.raises(SwarmInputError) as info:
        Airframe.from_dict(data)
    assert str(info.value).startswith(field + ":")
    assert "\n" not in str(info.value)


def test_airframe_cli_reports_requirements_and_rejects_unknown_preset(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "airframe", "--airframe", "seed"], capture_output=True, text=True
    )
    assert out.returncode == 0
    assert "thrust-to-weight" in out.stdout and "Arduino-UNO" in out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "airframe", "--airframe", str(tmp_path / "nope.toml")],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "is neither a preset nor a file" in bad.stderr
    assert "quad_sim, seed" in bad.stderr
