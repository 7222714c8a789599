"""Fleet energy and charging, once per env step: electrical power from the rotor speeds sampled at every
control period (momentum theory, :func:`swarm.world.battery.electrical_power_w`), the pack's state of
charge, charging of drones landed at a station, and the solar term."""

from __future__ import annotations

import numpy as np

from swarm.world import battery as bt


def step_energy(
    battery: bt.FleetBattery,
    soc: np.ndarray,
    rotor_speeds: np.ndarray,
    dt_s: float,
    charge_w: np.ndarray,
    irradiance_w_m2: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(new state of charge (N,), electrical energy drawn (N,) J) over one env step.

    Args:
        battery: The fleet's :class:`~swarm.world.battery.FleetBattery` (one compiled pass over the drones,
            held equal to :func:`swarm.world.battery.soc_step` over :func:`swarm.world.battery.electrical_power_w`).
        soc: (N,) state of charge at the start of the step.
        rotor_speeds: (P, N, 4) actual rotor speeds at the end of each of the step's P control periods.
        dt_s: The step's duration.
        charge_w: (N,) charger power flowing in (0 unless landed at a station).
        irradiance_w_m2: Sunlight on the solar panel, if the airframe has one.
    """
    return battery.step(soc, rotor_speeds, dt_s, charge_w, irradiance_w_m2)
