"""What the control law needs from the airframe (:class:`ControlParams`, precomputed once)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.world.airframe import GRAVITY_M_S2, Airframe, rotor_speed_for_throttle, throttle_for_rotor_speed
from swarm.world.rigid_body import RigidBodyParams


@dataclass(frozen=True)
class ControlParams:
    """What the law needs from the airframe (all floats, precomputed once).

    Attributes:
        mass_kg: Mass (hover feed-forward).
        thrust_coefficient: ``k_f``.
        trim_rotor_speed_rad_s: (4,) hover rotor speeds (zero torque about the centre of mass).
        trim_throttle_pct: (4,) the matching throttle percentages (the feed-forward).
        mixing: (4, 4) motor-by-channel signs, channels altitude, roll, pitch, yaw.
        throttle_map: ``speed_linear`` or ``thrust_linear`` (see :class:`swarm.world.airframe.Propulsion`).
        zero_throttle_speed_rad_s: ``w0`` of the speed-linear map.
        max_rotor_speed_rad_s: Rotor speed at 100 % throttle.
        throttle_cutoff_pct: Below this throttle the motor is off.
        altitude_authority_m_s2_per_pct: Vertical acceleration per collective throttle percent at hover
            (the altitude feed-forward's conversion).
        linear_drag_n_s_per_m: The airframe's linear drag (body x, y, z; the drag feed-forward).
    """

    mass_kg: float
    thrust_coefficient: float
    trim_rotor_speed_rad_s: tuple[float, float, float, float]
    trim_throttle_pct: tuple[float, float, float, float]
    mixing: tuple[tuple[float, ...], ...]
    throttle_map: str
    zero_throttle_speed_rad_s: float
    max_rotor_speed_rad_s: float
    throttle_cutoff_pct: float
    altitude_authority_m_s2_per_pct: float = 0.0
    linear_drag_n_s_per_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def from_airframe(cls, airframe: Airframe) -> ControlParams:
        prop = airframe.propulsion
        trim = RigidBodyParams.from_airframe(airframe).hover_rotor_speeds_rad_s()
        wmax = float(prop.max_rotor_speed_rad_s)
        if prop.throttle_map == "speed_linear":
            dw2_du = 2.0 * trim * (wmax - float(prop.throttle_zero_rotor_speed_rad_s)) / 100.0
        else:
            dw2_du = np.full(4, wmax * wmax / 100.0)
        signs = np.sign(
            np.round(airframe.mixer[1:] / np.abs(airframe.mixer[1:]).max(axis=1, keepdims=True), 6)
        )
        mixing = np.column_stack([np.ones(4), signs.T])
        return cls(
            mass_kg=float(airframe.mass_kg),
            thrust_coefficient=float(prop.thrust_coefficient),
            trim_rotor_speed_rad_s=tuple(float(w) for w in trim),
            trim_throttle_pct=tuple(float(u) for u in 100.0 * prop.throttle_for_speed(trim)),
            mixing=tuple(tuple(float(v) for v in row) for row in mixing),
            throttle_map=prop.throttle_map,
            zero_throttle_speed_rad_s=float(prop.throttle_zero_rotor_speed_rad_s),
            max_rotor_speed_rad_s=float(prop.max_rotor_speed_rad_s),
            throttle_cutoff_pct=100.0 * float(prop.throttle_cutoff),
            altitude_authority_m_s2_per_pct=float(prop.thrust_coefficient * dw2_du.sum() / airframe.mass_kg),
            linear_drag_n_s_per_m=tuple(float(v) for v in airframe.linear_drag_n_s_per_m),
        )

    def speed_for_throttle(self, throttle_pct: np.ndarray) -> np.ndarray:
        """Rotor speed command (rad/s) for throttle percent: saturated to 0-100 %, cut below the cutoff.

        The airframe's throttle map (:func:`swarm.world.airframe.rotor_speed_for_throttle`) in percent.
        """
        return rotor_speed_for_throttle(
            throttle_pct / 100.0,
            throttle_map=self.throttle_map,
            zero_throttle_speed_rad_s=self.zero_throttle_speed_rad_s,
            max_rotor_speed_rad_s=self.max_rotor_speed_rad_s,
            cutoff=self.throttle_cutoff_pct / 100.0,
        )

    def throttle_for_speed(self, rotor_speed_rad_s: np.ndarray) -> np.ndarray:
        """Throttle percent that commands a rotor speed (inverse of :meth:`speed_for_throttle`)."""
        return 100.0 * throttle_for_rotor_speed(
            rotor_speed_rad_s,
            throttle_map=self.throttle_map,
            zero_throttle_speed_rad_s=self.zero_throttle_speed_rad_s,
            max_rotor_speed_rad_s=self.max_rotor_speed_rad_s,
        )

    def throttle_per_rotor_thrust(self, thrust_n: np.ndarray) -> np.ndarray:
        """(N, 4) trim-shaped throttle for a collective thrust (N,): rotor speeds scale with sqrt(thrust)."""
        scale = np.sqrt(np.maximum(thrust_n, 0.0) / (self.mass_kg * GRAVITY_M_S2))
        return self.throttle_for_speed(scale[:, None] * np.array(self.trim_rotor_speed_rad_s)[None, :])

    def trim_throttle_for_mass(self, mass_kg: np.ndarray) -> np.ndarray:
        """(N, 4) hover feed-forward throttle for drones of total mass ``mass_kg`` (N,) (airframe + payload).

        The payload hangs below the centre of mass (no lateral offset), so the hover rotor speeds keep the
        airframe's zero-torque shape and scale with ``sqrt(m / m_airframe)``: the trim throttle scales with the
        weight for the ``thrust_linear`` map and affinely with its square root for ``speed_linear``.
        """
        return self.throttle_per_rotor_thrust(np.asarray(mass_kg) * GRAVITY_M_S2)

    def channel_scale(self, mass_kg: np.ndarray) -> np.ndarray:
        """(N, 4) gain schedule that keeps each loop's authority at its airframe-mass value for mass ``mass_kg``.

        A throttle percent changes ``w^2`` by ``d(w^2)/du`` at the trim: constant for ``thrust_linear`` and
        proportional to the trim speed (``sqrt(m)``) for ``speed_linear``. The altitude loop's authority is that
        over the mass, the attitude loops' that over the inertia, which grows with the mass in the worlds the
        drones fly in (both carry cargo as Drake's ``SetMass`` does: the body's mass changes, its unit inertia
        stays, so the inertia scales with ``m``; with the inertia held at the airframe's a 1 kg payload on the
        seed cut its attitude loops' crossover by 42 % and a hop with a half turn flipped it). So the schedule
        is ``[m/m0] * 4`` (``thrust_linear``) or ``[r] * 4`` with ``r = sqrt(m/m0)`` (``speed_linear``).
        """
        r = np.sqrt(np.asarray(mass_kg) / self.mass_kg)
        if self.throttle_map == "speed_linear":
            return np.stack([r, r, r, r], axis=1)
        return np.stack([r * r, r * r, r * r, r * r], axis=1)
