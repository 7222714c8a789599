"""The fleet's battery step compiled (numba): :mod:`swarm.world.battery`'s formulas in one pass over the drones.

:func:`energy_step` is :func:`~swarm.world.battery.electrical_power_w` (momentum-theory rotor power over the
propulsion efficiency, plus avionics) averaged over an env step's control periods, then
:func:`~swarm.world.battery.soc_step` (the pack current from ``P = (V_oc - I R) I``, charging at the
open-circuit voltage, the state of charge clipped to [0, 1]), for every drone at once. The numpy functions are
the reference; ``tests/test_battery.py`` holds this equal to them.
"""

from __future__ import annotations

import math

import numba


@numba.njit(cache=True)
def _interp(x, xp, fp) -> float:
    """``numpy.interp`` for one ``x`` inside ``[xp[0], xp[-1]]`` (clamped at the ends)."""
    m = xp.shape[0]
    if x <= xp[0]:
        return fp[0]
    if x >= xp[m - 1]:
        return fp[m - 1]
    j = 0
    while xp[j + 1] < x:
        j += 1
    return fp[j] + (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) * (x - xp[j])


@numba.njit(cache=True)
def energy_step(
    soc, speeds, dt_s, charge_w, kf, ideal_per_n15, avionics_w, cells, soc_pts, cell_voc, r_ohm, capacity_ah,
    solar_w, new_soc, energy_j,
):  # fmt: skip
    """One env step of every pack, in place: ``new_soc`` (N,) and the energy drawn ``energy_j`` (N,).

    ``speeds`` (P, N, 4) rotor speeds at the ends of the step's P control periods; per drone ``kf`` thrust
    coefficient, ``ideal_per_n15`` (W per N^1.5: ``1 / (sqrt(2 rho A) eta)``), ``avionics_w``, ``cells`` in
    series, ``r_ohm``, ``capacity_ah``, ``solar_w`` (panel power at the step's sunlight) and ``cell_voc`` (N, K)
    the cell's open-circuit curve over ``soc_pts`` (K,); ``charge_w`` (N,) charger power. A pack at or below
    zero charge draws nothing.
    """
    periods = speeds.shape[0]
    for i in range(soc.shape[0]):
        p = 0.0
        for k in range(periods):
            rotors = 0.0
            for r in range(4):
                w = speeds[k, i, r]
                t = max(kf[i] * w * w, 0.0)
                rotors += t * math.sqrt(t) * ideal_per_n15[i]
            p += rotors + avionics_w[i]
        p = p / periods
        s = soc[i]
        if not s > 0.0:
            p = 0.0
        voc = cells[i] * _interp(min(max(s, 0.0), 1.0), soc_pts, cell_voc[i])
        if r_ohm[i] == 0.0:
            current = p / voc
        else:
            disc = max(voc * voc - 4.0 * r_ohm[i] * p, 0.0)
            current = (voc - math.sqrt(disc)) / (2.0 * r_ohm[i])
        charge = (charge_w[i] + solar_w[i]) / voc
        new_soc[i] = min(max(s - (current - charge) * dt_s / (3600.0 * capacity_ah[i]), 0.0), 1.0)
        energy_j[i] = p * dt_s


__all__ = ["energy_step"]
