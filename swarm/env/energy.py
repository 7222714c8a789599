"""Fleet energy and charging, once per env step: electrical power from the rotor speeds sampled at every
control period (momentum theory, :func:`swarm.world.battery.electrical_power_w`), the pack's state of
charge, charging of drones landed at a station, and the solar term."""

from __future__ import annotations

import numpy as np

from swarm.world import battery as bt


def step_energy(
    battery: bt.FleetBattery,
    status,
    landed: np.ndarray,
    station_charge_w: np.ndarray,
    rotor_speeds: np.ndarray,
    dt_s: float,
    irradiance_w_m2: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(new state of charge (N,), electrical energy drawn (N,) J) over one env step.

    A drone landed (``landed`` (N,), the truth) at a station (``status.at_station``) charges at that station's
    power (``station_charge_w`` (S,)); every pack draws its rotors' and avionics' power over the step's control
    periods (``rotor_speeds`` (P, N, 4)) and takes the sun (``irradiance_w_m2``) on its panel, if it has one:
    :meth:`swarm.world.battery.FleetBattery.step`, one compiled pass held equal to
    :func:`swarm.world.battery.soc_step` over :func:`swarm.world.battery.electrical_power_w`.
    """
    at = np.maximum(status.at_station, 0)
    charge = np.where((status.at_station >= 0) & landed, station_charge_w[at], 0.0)
    return battery.step(status.soc, rotor_speeds, dt_s, charge, irradiance_w_m2)
