"""The INS's strapdown step at the IMU rate, compiled (numba) and in numpy (the reference it is held to).

``q`` is the body-to-world quaternion ``[w, x, y, z]``; the sample is the period's mean specific force and
body rate (delta velocity and delta angle over ``dt``): the attitude advances by the exact exponential of the
bias-corrected rate, the velocity increment is rotated with the mid-period attitude.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from swarm.agents.estimation.rotations import quat_exp, quat_multiply, quat_normalize, quat_to_rotation
from swarm.jit import LEAF


@numba.njit(**LEAF)
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


@numba.njit(**LEAF)
def _qexp(x, y, z):
    ang = math.sqrt(x * x + y * y + z * z)
    if ang < 1e-12:
        return 1.0, 0.5 * x, 0.5 * y, 0.5 * z
    s = math.sin(0.5 * ang) / ang
    return math.cos(0.5 * ang), x * s, y * s, z * s


@numba.njit(cache=True)
def strapdown_fleet(pos, vel, quat, accel_bias, gyro_bias, accel, gyro, dt, gravity, alive):
    """Advance every live drone's nominal state by one IMU period (arrays updated in place)."""
    for i in range(pos.shape[0]):
        if alive[i]:
            strapdown_drone(i, pos, vel, quat, accel_bias, gyro_bias, accel, gyro, dt, gravity)


@numba.njit(**LEAF)
def strapdown_drone(i, pos, vel, quat, accel_bias, gyro_bias, accel, gyro, dt, gravity):
    """Drone ``i``'s row of :func:`strapdown_fleet` (a fused per-drone loop calls it)."""
    fx = accel[i, 0] - accel_bias[i, 0]
    fy = accel[i, 1] - accel_bias[i, 1]
    fz = accel[i, 2] - accel_bias[i, 2]
    wx = gyro[i, 0] - gyro_bias[i, 0]
    wy = gyro[i, 1] - gyro_bias[i, 1]
    wz = gyro[i, 2] - gyro_bias[i, 2]
    h0, h1, h2, h3 = _qexp(0.5 * wx * dt, 0.5 * wy * dt, 0.5 * wz * dt)
    m0, m1, m2, m3 = _qmul(quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3], h0, h1, h2, h3)
    # R(q_mid) f
    r00 = 1 - 2 * (m2 * m2 + m3 * m3)
    r01 = 2 * (m1 * m2 - m0 * m3)
    r02 = 2 * (m1 * m3 + m0 * m2)
    r10 = 2 * (m1 * m2 + m0 * m3)
    r11 = 1 - 2 * (m1 * m1 + m3 * m3)
    r12 = 2 * (m2 * m3 - m0 * m1)
    r20 = 2 * (m1 * m3 - m0 * m2)
    r21 = 2 * (m2 * m3 + m0 * m1)
    r22 = 1 - 2 * (m1 * m1 + m2 * m2)
    ax = r00 * fx + r01 * fy + r02 * fz
    ay = r10 * fx + r11 * fy + r12 * fz
    az = r20 * fx + r21 * fy + r22 * fz - gravity
    pos[i, 0] += vel[i, 0] * dt + 0.5 * ax * dt * dt
    pos[i, 1] += vel[i, 1] * dt + 0.5 * ay * dt * dt
    pos[i, 2] += vel[i, 2] * dt + 0.5 * az * dt * dt
    vel[i, 0] += ax * dt
    vel[i, 1] += ay * dt
    vel[i, 2] += az * dt
    q0, q1, q2, q3 = _qmul(m0, m1, m2, m3, h0, h1, h2, h3)
    norm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    quat[i, 0] = q0 / norm
    quat[i, 1] = q1 / norm
    quat[i, 2] = q2 / norm
    quat[i, 3] = q3 / norm


def strapdown_reference(pos, vel, quat, accel_bias, gyro_bias, accel, gyro, dt, gravity, alive):
    """The same step in numpy (returns new arrays); ``tests/test_strapdown.py`` holds the two equal."""
    f = accel - accel_bias
    w = gyro - gyro_bias
    half = quat_exp(0.5 * w * dt)
    q_mid = quat_multiply(quat, half)
    acc = np.einsum("nij,nj->ni", quat_to_rotation(q_mid), f)
    acc[:, 2] -= gravity
    on = np.asarray(alive, dtype=bool)[:, None]
    new_pos = np.where(on, pos + vel * dt + 0.5 * acc * dt**2, pos)
    new_vel = np.where(on, vel + acc * dt, vel)
    new_quat = np.where(on, quat_normalize(quat_multiply(q_mid, half)), quat)
    return new_pos, new_vel, new_quat


@numba.njit(cache=True)
def nav_feedback(pos, vel, quat, gyro, gyro_bias, out):
    """(N, 12) rows the controller reads: position, ZYX roll-pitch-yaw, world velocity, corrected body rates."""
    for i in range(pos.shape[0]):
        nav_feedback_drone(i, pos, vel, quat, gyro, gyro_bias, out)


@numba.njit(**LEAF)
def nav_feedback_drone(i, pos, vel, quat, gyro, gyro_bias, out):
    """Drone ``i``'s row of :func:`nav_feedback` into ``out[i]``."""
    q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
    r00 = 1 - 2 * (q2 * q2 + q3 * q3)
    r10 = 2 * (q1 * q2 + q0 * q3)
    r20 = 2 * (q1 * q3 - q0 * q2)
    r21 = 2 * (q2 * q3 + q0 * q1)
    r22 = 1 - 2 * (q1 * q1 + q2 * q2)
    out[i, 0] = pos[i, 0]
    out[i, 1] = pos[i, 1]
    out[i, 2] = pos[i, 2]
    out[i, 3] = math.atan2(r21, r22)
    out[i, 4] = math.asin(min(1.0, max(-1.0, -r20)))
    out[i, 5] = math.atan2(r10, r00)
    out[i, 6] = vel[i, 0]
    out[i, 7] = vel[i, 1]
    out[i, 8] = vel[i, 2]
    out[i, 9] = gyro[i, 0] - gyro_bias[i, 0]
    out[i, 10] = gyro[i, 1] - gyro_bias[i, 1]
    out[i, 11] = gyro[i, 2] - gyro_bias[i, 2]
