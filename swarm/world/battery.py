"""A LiPo pack: state of charge from the electrical power the rotors draw, voltage, endurance, solar term.

Pure functions on arrays (vectorised over drones) plus a small stateful :class:`Battery` for one pack.

Model:

* Rotor power from momentum theory: the ideal induced power of a rotor giving thrust ``T`` with disc area ``A``
  is ``P_i = T^1.5 / sqrt(2 rho A)``; electrical power is ``P_i`` over ``FM * eta`` (figure of merit times
  motor/ESC efficiency), plus the avionics' constant draw.
* Open-circuit cell voltage is a piecewise-linear curve over state of charge (a typical LiPo discharge curve,
  4.20 V full, 3.3 V at the cutoff where the state of charge is 0).
* Terminal voltage ``V = V_oc - I R``; the current for a power ``P`` solves ``P = (V_oc - I R) I``.
* ``d soc / dt = -(I - I_solar) / (3600 C)``; a solar panel (the paper's future work) adds
  ``irradiance * area * efficiency`` of charging power. State of charge stays in [0, 1].
* Empty (state of charge 0, or the demanded power exceeds what the pack can deliver): no thrust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.world.airframe import AIR_DENSITY_KG_M3, GRAVITY_M_S2, Airframe, BatterySpec

#: State of charge -> open-circuit cell voltage (typical LiPo at low C). The 0 point is the spec's cutoff.
SOC_POINTS = np.array([0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00])
CELL_VOC_POINTS = np.array([3.30, 3.60, 3.68, 3.73, 3.77, 3.79, 3.82, 3.87, 3.92, 3.97, 4.06, 4.20])


def open_circuit_voltage_v(spec: BatterySpec, soc: np.ndarray | float) -> np.ndarray:
    """Pack open-circuit voltage at a state of charge (0..1)."""
    curve = np.concatenate([[spec.cell_cutoff_v], CELL_VOC_POINTS[1:]])
    cell = np.interp(np.clip(soc, 0.0, 1.0), SOC_POINTS, curve)
    return spec.cells_series * cell


def rotor_electrical_power_w(airframe: Airframe, thrust_n: np.ndarray | float) -> np.ndarray:
    """Electrical power (W) that rotors producing ``thrust_n`` each draw (momentum theory over efficiency)."""
    thrust = np.maximum(np.asarray(thrust_n, dtype=float), 0.0)
    prop = airframe.propulsion
    ideal = thrust**1.5 / math.sqrt(2.0 * AIR_DENSITY_KG_M3 * prop.disc_area_m2)
    return ideal / prop.power_efficiency


def electrical_power_w(airframe: Airframe, rotor_speed_rad_s: np.ndarray) -> np.ndarray:
    """Total electrical power of each drone from its rotor speeds ``(..., 4)`` (rotors plus avionics)."""
    w = np.asarray(rotor_speed_rad_s, dtype=float)
    thrust = airframe.propulsion.thrust_coefficient * w**2
    return rotor_electrical_power_w(airframe, thrust).sum(axis=-1) + airframe.battery.avionics_power_w


def pack_current_a(spec: BatterySpec, soc: np.ndarray | float, power_w: np.ndarray | float) -> np.ndarray:
    """Current that delivers ``power_w`` at the terminals: the smaller root of ``P = (V_oc - I R) I``.

    Where the power exceeds the pack's maximum ``V_oc^2 / (4 R)`` the current at that maximum is returned.
    """
    voc = open_circuit_voltage_v(spec, soc)
    power = np.asarray(power_w, dtype=float)
    r = spec.internal_resistance_ohm
    if r == 0.0:
        return power / voc
    disc = np.maximum(voc**2 - 4.0 * r * power, 0.0)
    return (voc - np.sqrt(disc)) / (2.0 * r)


def terminal_voltage_v(
    spec: BatterySpec, soc: np.ndarray | float, current_a: np.ndarray | float
) -> np.ndarray:
    """Terminal voltage under a load current."""
    return (
        open_circuit_voltage_v(spec, soc) - np.asarray(current_a, dtype=float) * spec.internal_resistance_ohm
    )


def solar_power_w(spec: BatterySpec, irradiance_w_m2: float) -> float:
    """Charging power of the optional solar panel (0 without one)."""
    return max(irradiance_w_m2, 0.0) * spec.solar_panel_area_m2 * spec.solar_efficiency


def soc_step(
    spec: BatterySpec,
    soc: np.ndarray | float,
    power_w: np.ndarray | float,
    dt_s: float,
    *,
    charge_power_w: np.ndarray | float = 0.0,
) -> np.ndarray:
    """State of charge after ``dt_s`` drawing ``power_w`` while ``charge_power_w`` flows in (charger, sun).

    Charging is at the open-circuit voltage (a CC charger near the pack's voltage); the result is clipped to
    [0, 1].
    """
    soc = np.asarray(soc, dtype=float)
    current = pack_current_a(spec, soc, power_w)
    charge_current = np.asarray(charge_power_w, dtype=float) / open_circuit_voltage_v(spec, soc)
    return np.clip(soc - (current - charge_current) * dt_s / (3600.0 * spec.capacity_ah), 0.0, 1.0)


def is_empty(soc: np.ndarray | float) -> np.ndarray:
    """The pack gives no more thrust."""
    return np.asarray(soc) <= 0.0


def hover_power_w(airframe: Airframe, payload_kg: float = 0.0) -> float:
    """Electrical power at hover."""
    weight = (airframe.mass_kg + payload_kg) * GRAVITY_M_S2
    return float(rotor_electrical_power_w(airframe, weight / 4.0) * 4.0 + airframe.battery.avionics_power_w)


def hover_endurance_s(airframe: Airframe, payload_kg: float = 0.0, *, dt_s: float = 1.0) -> float:
    """Time from full to empty hovering (integrating the state of charge under constant power)."""
    spec = airframe.battery
    power = hover_power_w(airframe, payload_kg)
    soc, t = 1.0, 0.0
    while soc > 0.0 and t < 24 * 3600:
        voc = float(open_circuit_voltage_v(spec, soc))
        if power > voc**2 / (4.0 * spec.internal_resistance_ohm + 1e-12):
            break
        new = float(soc_step(spec, soc, power, dt_s))
        if new <= 0.0:  # interpolate the last step
            t += dt_s * soc / max(soc - new, 1e-12)
            break
        soc, t = new, t + dt_s
    return t


@dataclass
class Battery:
    """One pack's state: state of charge plus the last voltage and current.

    Args:
        spec: The pack.
        soc: Initial state of charge (0..1).
    """

    spec: BatterySpec
    soc: float = 1.0
    voltage_v: float = float("nan")
    current_a: float = 0.0

    def step(self, power_w: float, dt_s: float, *, charge_power_w: float = 0.0) -> float:
        """Advance by ``dt_s`` and return the new state of charge."""
        self.current_a = float(pack_current_a(self.spec, self.soc, power_w))
        self.voltage_v = float(terminal_voltage_v(self.spec, self.soc, self.current_a))
        self.soc = float(soc_step(self.spec, self.soc, power_w, dt_s, charge_power_w=charge_power_w))
        return self.soc

    @property
    def empty(self) -> bool:
        return bool(is_empty(self.soc))


@dataclass(frozen=True)
class FleetBattery:
    """Per-drone battery and power figures as arrays (built once by :meth:`from_airframes`), for the compiled
    fleet step :meth:`step` (:func:`swarm.world.battery_kernels.energy_step`, held equal to :func:`soc_step`
    over :func:`electrical_power_w`)."""

    kf: np.ndarray
    ideal_per_n15: np.ndarray
    avionics_w: np.ndarray
    cells: np.ndarray
    cell_voc: np.ndarray  # (N, K) the cell's open-circuit curve over SOC_POINTS (cut-off first)
    r_ohm: np.ndarray
    capacity_ah: np.ndarray
    panel_w_per_w_m2: np.ndarray  # solar panel area times efficiency

    @classmethod
    def from_airframes(cls, airframes) -> FleetBattery:
        def col(f):
            return np.array([f(a) for a in airframes], dtype=float)

        return cls(
            kf=col(lambda a: a.propulsion.thrust_coefficient),
            ideal_per_n15=col(
                lambda a: (
                    1.0
                    / (
                        math.sqrt(2.0 * AIR_DENSITY_KG_M3 * a.propulsion.disc_area_m2)
                        * a.propulsion.power_efficiency
                    )
                )
            ),
            avionics_w=col(lambda a: a.battery.avionics_power_w),
            cells=col(lambda a: a.battery.cells_series),
            cell_voc=np.array(
                [np.concatenate([[a.battery.cell_cutoff_v], CELL_VOC_POINTS[1:]]) for a in airframes],
                dtype=float,
            ),
            r_ohm=col(lambda a: a.battery.internal_resistance_ohm),
            capacity_ah=col(lambda a: a.battery.capacity_ah),
            panel_w_per_w_m2=col(lambda a: a.battery.solar_panel_area_m2 * a.battery.solar_efficiency),
        )

    def step(
        self,
        soc: np.ndarray,
        rotor_speeds: np.ndarray,
        dt_s: float,
        charge_w: np.ndarray,
        irradiance_w_m2: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(new state of charge (N,), energy drawn (N,) J) over ``dt_s`` with the (P, N, 4) rotor speeds of the
        step's control periods (their powers averaged) and ``charge_w`` (N,) flowing in from chargers."""
        from swarm.world.battery_kernels import energy_step

        n = len(self.kf)
        new_soc, energy = np.empty(n), np.empty(n)
        energy_step(
            np.ascontiguousarray(soc, dtype=float), np.ascontiguousarray(rotor_speeds, dtype=float), float(dt_s),
            np.ascontiguousarray(charge_w, dtype=float), self.kf, self.ideal_per_n15, self.avionics_w, self.cells,
            SOC_POINTS, self.cell_voc, self.r_ohm, self.capacity_ah,
            max(float(irradiance_w_m2), 0.0) * self.panel_w_per_w_m2, new_soc, energy,
        )  # fmt: skip
        return new_soc, energy
