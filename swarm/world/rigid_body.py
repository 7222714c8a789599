"""Pure numpy rigid-body dynamics of N quadrotors (the project's own model, independent of Drake).

The model is the paper's eq. (1) generalised to a centre of mass that is not at the body origin: Newton's law
for the centre of mass, Euler's law ``J w_dot = tau - w x J w`` about it (``J`` about the centre of mass, body
axes), thrust ``k_f w_i^2`` along body +z at each rotor hub, reaction torque ``-k_m s_i w_i^2`` about body z
(``s_i`` the spin sign, +1 counter-clockwise seen from above; :attr:`Airframe.mixer` row 4), the rotors'
gyroscopic torque ``-sum_i s_i J_r w_i (Omega x e_z)`` (body axes; ``J_r`` the rotor inertia about its axis,
``Omega`` the body rates), linear drag ``-D (R^T v_com)`` applied at the centre of
mass in body axes, gravity, and first-order motors ``w_dot = (clip(w_cmd, 0, w_max) - w) / tau_m``.

State layout per drone (the controller's measurement, :data:`swarm.world.state.STATE`): body-origin position (world,
m), ZYX roll-pitch-yaw (rad; ``R = Rz(yaw) Ry(pitch) Rx(roll)``, as Drake's ``RollPitchYaw``), body-origin
velocity (world, m/s), body angular rates (body axes, rad/s). Rotor speeds (rad/s) are a separate (N, 4) array.

Every function is vectorised over the leading drone axis and written with plain numpy arithmetic, so it also
runs on object arrays of Drake ``AutoDiffXd`` (the control law relies on that for linearisation).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from swarm.world.airframe import GRAVITY_M_S2, Airframe
from swarm.world.state import STATE

#: Length of one drone's state (the layout: :data:`swarm.world.state.STATE`).
STATE_SIZE = STATE.size


@dataclass(frozen=True)
class RigidBodyParams:
    """The figures of one airframe the dynamics need (all SI, body frame).

    Attributes:
        mass_kg: Total mass.
        com_m: Centre of mass in the body frame.
        inertia_kg_m2: Inertia about the centre of mass (3x3 nested tuple).
        rotor_positions_m: (4, 3) rotor hubs, order front, left, back, right.
        thrust_coefficient: ``k_f`` in N/(rad/s)^2.
        yaw_moment_per_w2: Per-rotor body z torque per ``w^2`` (``-k_m s_i``).
        max_rotor_speed_rad_s: Motor saturation.
        motor_time_constant_s: First-order motor lag.
        linear_drag_n_s_per_m: Drag coefficients along body x, y, z (at the centre of mass).
        rotor_inertia_kg_m2: Inertia of one rotor (propeller plus motor bell) about its spin axis.
        spin_directions: (4,) +1 for a counter-clockwise rotor seen from above, -1 clockwise.
    """

    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kg_m2: tuple[tuple[float, float, float], ...]
    rotor_positions_m: tuple[tuple[float, float, float], ...]
    thrust_coefficient: float
    yaw_moment_per_w2: tuple[float, float, float, float]
    max_rotor_speed_rad_s: float
    motor_time_constant_s: float
    linear_drag_n_s_per_m: tuple[float, float, float]
    rotor_inertia_kg_m2: float = 0.0
    spin_directions: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    @classmethod
    def from_airframe(cls, airframe: Airframe) -> RigidBodyParams:
        mp = airframe.mass_properties
        prop = airframe.propulsion
        return cls(
            mass_kg=float(mp.mass_kg),
            com_m=tuple(float(c) for c in mp.com_m),
            inertia_kg_m2=mp.inertia_kg_m2,
            rotor_positions_m=tuple(tuple(float(v) for v in r) for r in airframe.rotor_positions_m),
            thrust_coefficient=float(prop.thrust_coefficient),
            yaw_moment_per_w2=tuple(float(v) for v in airframe.mixer[3]),
            max_rotor_speed_rad_s=float(prop.max_rotor_speed_rad_s),
            motor_time_constant_s=float(prop.motor_time_constant_s),
            linear_drag_n_s_per_m=tuple(float(v) for v in airframe.linear_drag_n_s_per_m),
            rotor_inertia_kg_m2=float(prop.rotor_inertia_kg_m2),
            spin_directions=tuple(float(v) for v in airframe.spin_directions),
        )

    @property
    def inertia(self) -> np.ndarray:
        return np.array(self.inertia_kg_m2, dtype=float)

    @property
    def com(self) -> np.ndarray:
        return np.array(self.com_m, dtype=float)

    def allocation_about_com(self) -> np.ndarray:
        """(4, 4) ``A`` with ``[thrust, tau_x, tau_y, tau_z] = A @ w**2``, torques about the centre of mass."""
        arm = np.array(self.rotor_positions_m) - self.com
        kf = self.thrust_coefficient
        return np.vstack([np.full(4, kf), kf * arm[:, 1], -kf * arm[:, 0], np.array(self.yaw_moment_per_w2)])

    def hover_rotor_speeds_rad_s(self) -> np.ndarray:
        """(4,) rotor speeds that hold the airframe still (zero torque about the centre of mass)."""
        w2 = np.linalg.solve(self.allocation_about_com(), [self.mass_kg * GRAVITY_M_S2, 0.0, 0.0, 0.0])
        if np.any(w2 <= 0.0):
            raise ValueError("the centre of mass lies outside the rotor polygon: no hover trim")
        return np.sqrt(w2)


def rpy_to_rotation(rpy: np.ndarray) -> np.ndarray:
    """(..., 3, 3) ``R_WB = Rz(yaw) Ry(pitch) Rx(roll)`` from (..., 3) roll-pitch-yaw: the project's one
    conversion. Float (N, 3) rows go through the compiled :func:`swarm.world.plant_kernels.rpy_rotations` (the
    same products); other shapes and Drake's scalar types (``AutoDiffXd``, ``Expression``: the linearisation)
    through numpy, keeping their dtype."""
    a = np.asarray(rpy)
    if a.dtype != object:
        a = a.astype(float, copy=False)
        if a.ndim == 2 and a.shape[1] == 3 and a.shape[0] > 0:
            from swarm.world.plant_kernels import rpy_rotations

            out = np.empty((a.shape[0], 3, 3))
            rpy_rotations(np.ascontiguousarray(a), out)
            return out
    r, p, y = (a[..., k] for k in range(3))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
            np.stack([-sp, cp * sr, cp * cr], axis=-1),
        ],
        axis=-2,
    )


def euler_rates(rpy: np.ndarray, rates_body: np.ndarray) -> np.ndarray:
    """(N, 3) ZYX Euler angle rates from body angular rates (singular at pitch = +-90 degrees)."""
    r, p = rpy[:, 0], rpy[:, 1]
    wx, wy, wz = rates_body[:, 0], rates_body[:, 1], rates_body[:, 2]
    s = wy * np.sin(r) + wz * np.cos(r)
    return np.stack([wx + s * np.tan(p), wy * np.cos(r) - wz * np.sin(r), s / np.cos(p)], axis=1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a x b`` of two (N, 3) arrays (float or object, e.g. Drake AutoDiffXd)."""
    out = np.empty(a.shape, dtype=np.result_type(a, b))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


@functools.lru_cache(maxsize=64)
def _constants(params: RigidBodyParams) -> tuple:
    """The figures :func:`state_derivative` needs as arrays, built once per (frozen, hashable) params."""
    inertia = params.inertia
    arm = np.array(params.rotor_positions_m) - params.com  # (4, 3) about the centre of mass
    kf = params.thrust_coefficient
    torque_rows = np.stack(
        [kf * arm[:, 1], -kf * arm[:, 0], np.array(params.yaw_moment_per_w2)], axis=1
    )  # (4, 3)
    return (
        params.com, inertia, np.linalg.inv(inertia), np.array(params.linear_drag_n_s_per_m),
        np.full(4, kf), torque_rows, np.array([0.0, 0.0, -params.mass_kg * GRAVITY_M_S2]),
        np.array(params.spin_directions),
    )  # fmt: skip


def rotor_gyroscopic_torque(params: RigidBodyParams, rates_body: np.ndarray, rotor_speed_rad_s: np.ndarray):
    """(N, 3) gyroscopic torque of the spinning rotors on the body, body axes.

    Rotor ``i`` carries the angular momentum ``h_i = J_r s_i w_i e_z``; turning it with the body at ``Omega``
    takes ``Omega x h_i``, so the body feels ``-sum_i s_i J_r w_i (Omega x e_z)
    = J_r W (-Omega_y, Omega_x, 0)`` with ``W = sum_i s_i w_i``.
    """
    big_w = params.rotor_inertia_kg_m2 * (rotor_speed_rad_s @ _constants(params)[7])
    out = np.empty((big_w.shape[0], 3), dtype=np.result_type(big_w, rates_body))
    out[:, 0] = -big_w * rates_body[:, 1]
    out[:, 1] = big_w * rates_body[:, 0]
    out[:, 2] = 0.0 * big_w
    return out


def _matvec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", m, v)


def state_derivative(params: RigidBodyParams, state: np.ndarray, rotor_speed_rad_s: np.ndarray) -> np.ndarray:
    """(N, 12) time derivative of the rigid-body state for actual rotor speeds (N, 4)."""
    state = np.asarray(state)
    w2 = rotor_speed_rad_s * rotor_speed_rad_s
    rpy, vel, omega = state[:, STATE.rpy], state[:, STATE.velocity], state[:, STATE.body_rates]
    rot = rpy_to_rotation(rpy)
    com, inertia, inv_inertia, drag, thrust_row, torque_rows, gravity, _ = _constants(params)
    com = np.broadcast_to(com, omega.shape)
    # centre-of-mass velocity in world, then body
    v_com = vel + _matvec(rot, _cross(omega, com))
    v_com_body = np.einsum("nji,nj->ni", rot, v_com)
    force_body = -drag * v_com_body
    force_body[:, 2] = force_body[:, 2] + w2 @ thrust_row
    acc_com = (_matvec(rot, force_body) + gravity) / params.mass_kg
    torque = w2 @ torque_rows + rotor_gyroscopic_torque(params, omega, rotor_speed_rad_s)
    j_omega = omega @ inertia.T
    omega_dot = (torque - _cross(omega, j_omega)) @ inv_inertia.T
    acc_origin = acc_com - _matvec(rot, _cross(omega_dot, com) + _cross(omega, _cross(omega, com)))
    return np.concatenate([vel, euler_rates(rpy, omega), acc_origin, omega_dot], axis=1)


def motor_derivative(
    params: RigidBodyParams, rotor_speed_rad_s: np.ndarray, command_rad_s: np.ndarray
) -> np.ndarray:
    """(N, 4) first-order motor response to (N, 4) commands (commands saturated at 0 and the maximum)."""
    cmd = np.clip(command_rad_s, 0.0, params.max_rotor_speed_rad_s)
    return (cmd - rotor_speed_rad_s) / params.motor_time_constant_s


def hover_state(n: int, position_m: np.ndarray | None = None, yaw_rad: float = 0.0) -> np.ndarray:
    """(N, 12) states at rest at ``position_m`` (default the origin) with the given yaw."""
    state = np.zeros((n, STATE_SIZE))
    if position_m is not None:
        state[:, STATE.position] = position_m
    state[:, STATE.yaw] = yaw_rad
    return state


def rk4_step(params: RigidBodyParams, state: np.ndarray, rotors: np.ndarray, command: np.ndarray, dt: float):
    """One classical Runge-Kutta step of rigid body plus motors with the command held over ``dt``."""

    def f(x, w):
        return state_derivative(params, x, w), motor_derivative(params, w, command)

    k1 = f(state, rotors)
    k2 = f(state + 0.5 * dt * k1[0], rotors + 0.5 * dt * k1[1])
    k3 = f(state + 0.5 * dt * k2[0], rotors + 0.5 * dt * k2[1])
    k4 = f(state + dt * k3[0], rotors + dt * k3[1])
    new_state = state + dt / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
    new_rotors = rotors + dt / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return new_state, new_rotors
