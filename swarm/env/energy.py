"""Fleet energy and charging, once per env step: electrical power from the rotor speeds sampled at every
control period (momentum theory, :func:`swarm.world.battery.electrical_power_w`), the pack's state of
charge, charging of drones landed at a station, and the solar term."""

from __future__ import annotations

import numpy as np

from swarm.world import battery as bt


def step_energy(
    world,
    soc: np.ndarray,
    rotor_speeds: np.ndarray,
    dt_s: float,
    charge_w: np.ndarray,
    irradiance_w_m2: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(new state of charge (N,), electrical energy drawn (N,) J) over one env step.

    Args:
        world: The :class:`~swarm.env.builder.WorldModel`.
        soc: (N,) state of charge at the start of the step.
        rotor_speeds: (P, N, 4) actual rotor speeds at the end of each of the step's P control periods.
        dt_s: The step's duration.
        charge_w: (N,) charger power flowing in (0 unless landed at a station).
        irradiance_w_m2: Sunlight on the solar panel, if the airframe has one.
    """
    n = len(soc)
    power = np.zeros(n)
    new_soc = np.zeros(n)
    for idx in world.groups.values():
        af = world.airframes[idx[0]]
        p = bt.electrical_power_w(af, rotor_speeds[:, idx, :]).mean(axis=0)
        power[idx] = np.where(soc[idx] > 0.0, p, 0.0)
        sun = bt.solar_power_w(af.battery, irradiance_w_m2)
        new_soc[idx] = bt.soc_step(af.battery, soc[idx], power[idx], dt_s, charge_power_w=charge_w[idx] + sun)
    return new_soc, power * dt_s
