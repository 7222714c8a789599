"""The Drake world's actuation stepped beside the plant: motors, rotors, drag and gusts in compiled calls.

:func:`swarm.world.plant.make_swarm_diagram` models the actuation as systems around the plant: the motor bank
(:class:`~swarm.world.plant.MotorBank`), Drake's ``Propeller`` and the aerodynamics
(:class:`~swarm.world.plant.AeroForces`: gusts, drag, rotor gyroscopic torque). Two of them are Python
callbacks, and together they cost more than the plant's own step at small fleets (10 drones flying: 142 us per
10 ms step, where a bare plant of 10 bodies with sphere proxies takes 63 us; 110 us with this module). With ``actuation="external"`` the diagram holds the plant
only, with one more input, ``generalized_force`` (nv), and :class:`FleetActuation` computes that input before
each plant step from the same pure functions the systems wrap (:func:`~swarm.world.plant_kernels.aero_update`,
:func:`~swarm.world.plant_kernels.motor_update`, in one call: ``actuation_update``) plus :func:`~swarm.world.plant_kernels.propeller_forces`
(Drake's ``Propeller`` as generalized forces).

It keeps the systems path's discrete semantics exactly, as Drake 1.51 orders the events of one step
(measured, and held by ``tests/test_actuation.py``): over ``[t, t + h]`` the plant feels

* the rotors' thrust ``k_f m`` along body z at each hub and their reaction torque ``-s k_m m``, with the body
  pose at ``t`` and ``m`` the motor bank's mean square speed as held from the previous step (:meth:`forces`);
* the drag and gyroscopic torque held from the previous step;

and then, in the same event, the aerodynamics sample the *stepped* state (the plant's state output evaluated
inside the step's update reports the plant's new state) with gust sample ``t / h + 1`` and the rotor speeds
held before the motors' update, and the motor bank takes the step's command (:meth:`update`).
``tests/test_actuation.py`` holds flights (gusts, manoeuvres, ground contact, sleep) on both paths equal.

Needs what makes the systems path sampled at the plant's step: a discrete plant of free bodies (quaternion
joints), motor dynamics, and the aerodynamics on (wind given, or drag) with their sample period equal to the
plant's step; :func:`actuation_params` says which is missing.

The actuation's state (rotor speeds, the held command and mean square speed, gusts, the held generalized
force) lives in :class:`FleetActuation`, outside the Drake context: whoever steps the plant owns it (the env's
bridge, :class:`swarm.env.physics.SwarmPhysics`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from swarm.errors import SwarmInputError
from swarm.world.airframe import Airframe
from swarm.world.plant import gust_noise
from swarm.world.plant_kernels import actuation_update, propeller_forces


@dataclass(frozen=True)
class ActuationParams:
    """Fleet arrays of the external actuation (SI; body frame for positions, world for wind).

    Built by :func:`actuation_params`; ``q_starts``/``v_starts`` index each drone's free body in the plant's
    positions and velocities (``nq`` positions in all).
    """

    period_s: float
    nq: int
    nv: int
    q_starts: np.ndarray  # (N,) int64
    v_starts: np.ndarray  # (N,) int64
    rotor_positions_m: np.ndarray  # (N, 4, 3)
    thrust_coefficient: np.ndarray  # (N,) k_f, N/(rad/s)^2
    yaw_moment_per_w2: np.ndarray  # (N, 4) -s_i k_m, N m/(rad/s)^2
    motor_lo_rad_s: np.ndarray  # (4N,)
    motor_hi_rad_s: np.ndarray  # (4N,)
    motor_e: np.ndarray  # (4N,) exp(-h / tau)
    motor_a1: np.ndarray  # (4N,) exact mean-square coefficients (see MotorBank)
    motor_a2: np.ndarray  # (4N,)
    gust_phi: float
    gust_gain: np.ndarray  # (3N,) sigma sqrt(1 - phi^2)
    gust_std_m_s: np.ndarray  # (3,)
    steady_wind_m_s: np.ndarray  # (3,)
    drag_n_s_per_m: np.ndarray  # (N, 3)
    com_m: np.ndarray  # (N, 3)
    rotor_gyro_weights: np.ndarray  # (N, 4) J_r s_i, or (0, 4) for none

    @property
    def num_drones(self) -> int:
        return int(self.q_starts.shape[0])


def actuation_params(
    airframes: Sequence[Airframe],
    *,
    nq: int,
    nv: int,
    q_starts: Sequence[int],
    v_starts: Sequence[int],
    time_step_s: float,
    wind,
    drag: bool,
    motor_period_s: float,
) -> ActuationParams:
    """The external actuation of ``airframes`` (see the module docstring); raises when it does not apply."""
    from swarm.world.plant import WindParams, motor_period_coefficients

    if time_step_s <= 0.0:
        raise SwarmInputError("actuation", "'external' needs the discrete plant", "give time_step > 0")
    any_drag = drag and any(max(a.linear_drag_n_s_per_m) > 0 for a in airframes)
    if wind is None and not any_drag:
        raise SwarmInputError(
            "actuation", "'external' needs the aerodynamics on", "give a wind (WindParams()) or drag"
        )
    wind = wind or WindParams()
    for name, period in (("wind.sample_period_s", wind.sample_period_s), ("motor_period_s", motor_period_s)):
        if abs(period - time_step_s) > 1e-12 * max(1.0, time_step_s):
            raise SwarmInputError(
                name, f"{period} s differs from the plant's step {time_step_s} s with actuation='external'",
                "make it equal to time_step or use actuation='systems'",
            )  # fmt: skip
    n = len(airframes)
    tau = np.repeat([a.propulsion.motor_time_constant_s for a in airframes], 4).astype(float)
    e, a1, a2 = motor_period_coefficients(tau, float(time_step_s))
    gyro = np.array(
        [a.propulsion.rotor_inertia_kg_m2 * np.asarray(a.spin_directions, dtype=float) for a in airframes]
    ).reshape(n, 4)
    return ActuationParams(
        period_s=float(time_step_s),
        nq=int(nq),
        nv=int(nv),
        q_starts=np.ascontiguousarray(q_starts, dtype=np.int64),
        v_starts=np.ascontiguousarray(v_starts, dtype=np.int64),
        rotor_positions_m=np.array([a.rotor_positions_m for a in airframes], dtype=float).reshape(n, 4, 3),
        thrust_coefficient=np.array([a.propulsion.thrust_coefficient for a in airframes], dtype=float),
        yaw_moment_per_w2=np.array(
            [
                -np.asarray(a.spin_directions, dtype=float) * a.propulsion.drag_torque_coefficient
                for a in airframes
            ]
        ).reshape(n, 4),
        motor_lo_rad_s=np.repeat([a.propulsion.min_rotor_speed_rad_s for a in airframes], 4).astype(float),
        motor_hi_rad_s=np.repeat([a.propulsion.max_rotor_speed_rad_s for a in airframes], 4).astype(float),
        motor_e=e,
        motor_a1=a1,
        motor_a2=a2,
        gust_phi=wind.gust_phi,
        gust_gain=np.tile(wind.gust_innovation_m_s, n),
        gust_std_m_s=np.asarray(wind.gust_std_m_s, dtype=float),
        steady_wind_m_s=np.asarray(wind.steady_m_s, dtype=float),
        drag_n_s_per_m=np.array(
            [a.linear_drag_n_s_per_m if drag else (0.0, 0.0, 0.0) for a in airframes], dtype=float
        ),
        com_m=np.array([a.mass_properties.com for a in airframes], dtype=float),
        rotor_gyro_weights=gyro if np.any(gyro != 0.0) else np.zeros((0, 4)),
    )


class FleetActuation:
    """The actuation's state and its step (see the module docstring): one per simulation of the plant."""

    def __init__(self, params: ActuationParams, seed: int = 0) -> None:
        self.params = params
        n = params.num_drones
        self.speed = np.zeros(4 * n)  # actual rotor speeds at the latest update (rad/s)
        self.held = np.zeros(4 * n)  # the held (clipped) command
        self.mean_sq = np.zeros(4 * n)  # mean of w^2 over the current period
        self.gust = np.zeros(3 * n)
        self.wind = np.zeros(3 * n)
        self.held_force = np.zeros(params.nv)  # drag and gyroscopic torque, sampled and held
        self.force = np.zeros(params.nv)  # the plant's generalized force input of the coming step
        self._noise_cache: dict = {}
        self.reset(seed)

    def reset(self, seed: int, rotor_speed_rad_s: np.ndarray | None = None) -> None:
        """Gusts restarted from ``seed`` (sample 0), the held force cleared, rotor speeds set (default zero)."""
        p = self.params
        self.seed = int(seed)
        self.gust[:] = (p.gust_std_m_s * gust_noise(self.seed, 0, p.num_drones)).reshape(-1)
        self.wind[:] = np.tile(p.steady_wind_m_s, p.num_drones) + self.gust
        self.held_force[:] = 0.0
        self.set_rotor_speeds(np.zeros(4 * p.num_drones) if rotor_speed_rad_s is None else rotor_speed_rad_s)

    def set_rotor_speeds(self, rotor_speed_rad_s: np.ndarray) -> None:
        """Actual and held speeds (4N, rad/s), no transient (as ``MotorBank.set_speeds``)."""
        w = np.asarray(rotor_speed_rad_s, dtype=float).reshape(-1)
        self.speed[:] = w
        self.held[:] = w
        self.mean_sq[:] = w * w

    def forces(self, x: np.ndarray) -> np.ndarray:
        """The plant's generalized force input (nv) for the step from state ``x`` (nq + nv): the rotors with the
        held mean square speeds at the poses of ``x``, plus the held drag and gyroscopic torque."""
        p = self.params
        propeller_forces(
            x, p.q_starts, p.v_starts, p.rotor_positions_m, p.thrust_coefficient, p.yaw_moment_per_w2,
            self.mean_sq, self.held_force, self.force,
        )  # fmt: skip
        return self.force

    def update(self, x_next: np.ndarray, t_s: float, command_rad_s: np.ndarray) -> None:
        """The updates of the step that started at ``t_s``: the aerodynamics sampled from the stepped state
        ``x_next`` (gust sample ``t_s / h + 1``, the rotor speeds before the motors' update), then the motors
        with the (4N) command. :attr:`force` then holds the next step's input from ``x_next`` (what
        :meth:`forces` gives there, in the same compiled call)."""
        p = self.params
        k = int(round(t_s / p.period_s)) + 1
        noise = gust_noise(self.seed, k, p.num_drones, self._noise_cache).reshape(-1)
        actuation_update(
            x_next, p.nq, p.q_starts, p.v_starts, p.gust_phi, self.gust, p.gust_gain, noise, p.steady_wind_m_s,
            self.wind, p.drag_n_s_per_m, p.com_m, p.rotor_gyro_weights, self.speed, self.held_force, self.held,
            command_rad_s, p.motor_lo_rad_s, p.motor_hi_rad_s, p.motor_e, p.motor_a1, p.motor_a2, self.mean_sq,
            p.rotor_positions_m, p.thrust_coefficient, p.yaw_moment_per_w2, self.force,
        )  # fmt: skip


__all__ = ["ActuationParams", "FleetActuation", "actuation_params"]
