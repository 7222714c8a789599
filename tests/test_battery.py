"""The LiPo model: power, voltage, depletion to zero thrust, charging, solar."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.world import battery as bt
from swarm.world.airframe import AIR_DENSITY_KG_M3, GRAVITY_M_S2, Airframe


@pytest.fixture(scope="module")
def seed():
    return Airframe.preset("seed")


def test_hover_power_is_momentum_theory_over_efficiency(seed):
    weight = seed.mass_kg * GRAVITY_M_S2
    area = math.pi * (seed.propulsion.prop_diameter_m / 2) ** 2
    ideal = 4 * (weight / 4) ** 1.5 / math.sqrt(2 * AIR_DENSITY_KG_M3 * area)
    expected = ideal / (0.6 * 0.8) + seed.battery.avionics_power_w
    assert bt.hover_power_w(seed) == pytest.approx(expected, rel=1e-12)
    w = np.full(4, seed.hover_rotor_speed_rad_s())
    assert float(bt.electrical_power_w(seed, w)) == pytest.approx(expected, rel=1e-12)


def test_current_solves_the_terminal_power_equation(seed):
    spec = seed.battery
    for soc in (1.0, 0.5, 0.1):
        current = float(bt.pack_current_a(spec, soc, 300.0))
        voltage = float(bt.terminal_voltage_v(spec, soc, current))
        assert voltage * current == pytest.approx(300.0, rel=1e-9)
    assert float(bt.open_circuit_voltage_v(spec, 1.0)) == pytest.approx(5 * 4.2)
    assert float(bt.open_circuit_voltage_v(spec, 0.0)) == pytest.approx(5 * 3.3)


def test_hover_endurance_matches_charge_over_average_current(seed):
    endurance = bt.hover_endurance_s(seed, 0.0, dt_s=0.5)
    # bound it independently: constant power P at voltages between the empty and full OCV (minus sag)
    power = bt.hover_power_w(seed)
    charge_c = seed.battery.capacity_ah * 3600
    v_lo, v_hi = 5 * 3.3 - 0.5, 5 * 4.2
    assert charge_c * v_lo / power < endurance < charge_c * v_hi / power
    assert endurance / 60 == pytest.approx(18.2, abs=0.2)


def test_depletion_reaches_zero_and_stays(seed):
    spec = seed.battery
    pack = bt.Battery(spec, soc=0.01)
    power = bt.hover_power_w(seed, seed.design_payload_kg)
    steps = 0
    while not pack.empty:
        pack.step(power, 0.1)
        steps += 1
        assert steps < 100000
    assert pack.soc == 0.0 and bool(bt.is_empty(pack.soc))
    pack.step(power, 1.0)
    assert pack.soc == 0.0  # never negative


def test_charging_raises_the_state_of_charge_over_time_not_instantly(seed):
    spec = seed.battery
    soc = np.array([0.2])
    after_10s = bt.soc_step(spec, soc, 0.0, 10.0, charge_power_w=400.0)
    gain = float(after_10s[0] - 0.2)
    expected = 400.0 / float(bt.open_circuit_voltage_v(spec, 0.2)) * 10 / (3600 * spec.capacity_ah)
    assert gain == pytest.approx(expected, rel=1e-9)
    assert 0 < gain < 0.05
    assert float(bt.soc_step(spec, 0.999, 0.0, 3600.0, charge_power_w=400.0)) == 1.0


def test_solar_term_extends_endurance(seed):
    spec = seed.battery
    assert bt.solar_power_w(spec, 1000.0) == 0.0  # the seed carries no panel
    panel = seed.replace(battery=type(spec)(**{**spec.__dict__, "solar_panel_area_m2": 0.05}))
    p_sun = bt.solar_power_w(panel.battery, 1000.0)
    assert p_sun == pytest.approx(1000 * 0.05 * 0.2)
    soc_dark = float(bt.soc_step(panel.battery, 0.5, 250.0, 60.0))
    soc_sun = float(bt.soc_step(panel.battery, 0.5, 250.0, 60.0, charge_power_w=p_sun))
    assert soc_sun > soc_dark


def test_the_compiled_fleet_step_equals_the_numpy_model_drone_by_drone(seed):
    """Two airframes (one with a solar panel), states of charge across the curve's knots, below zero and
    above one, rotor speeds from stopped to saturated, chargers on and off, a pack with no resistance."""
    import dataclasses

    solar = dataclasses.replace(
        seed, battery=dataclasses.replace(seed.battery, solar_panel_area_m2=0.05, solar_efficiency=0.2)
    )
    ideal = dataclasses.replace(seed, battery=dataclasses.replace(seed.battery, internal_resistance_ohm=0.0))
    quad = Airframe.preset("quad_sim")
    fleet = [seed, solar, quad, ideal] * 5
    rng = np.random.default_rng(4)
    n = len(fleet)
    soc = np.concatenate([[-0.1, 0.0, 0.05, 0.2, 0.7, 1.0, 1.2], rng.uniform(0, 1, n - 7)])
    hi = np.array([af.propulsion.max_rotor_speed_rad_s for af in fleet])
    speeds = rng.uniform(0.0, 1.0, (10, n, 4)) * hi[None, :, None]
    speeds[:, 3] = 0.0
    charge = np.where(rng.random(n) < 0.4, rng.uniform(50.0, 300.0, n), 0.0)
    dt, sun = 0.1, 800.0
    got_soc, got_j = bt.FleetBattery.from_airframes(fleet).step(soc, speeds, dt, charge, sun)
    for i, af in enumerate(fleet):
        p = float(bt.electrical_power_w(af, speeds[:, i, :]).mean()) if soc[i] > 0.0 else 0.0
        want = bt.soc_step(
            af.battery, soc[i], p, dt, charge_power_w=charge[i] + bt.solar_power_w(af.battery, sun)
        )
        assert got_soc[i] == pytest.approx(float(want), rel=1e-12, abs=1e-15)
        assert got_j[i] == pytest.approx(p * dt, rel=1e-12, abs=1e-15)
    assert got_soc[0] == 0.0 and got_j[0] == 0.0  # an empty pack draws nothing
    assert got_soc[6] == 1.0  # clipped at full
