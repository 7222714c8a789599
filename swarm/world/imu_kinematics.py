"""What an ideal IMU integrates over one period, from the true attitude at its two ends (compiled).

From the previous and the new attitude and the period's mean acceleration: the mean body rate (the rotation
vector between the two attitudes over ``dt``, exact for a constant rate), the mid-period attitude, and the
mean specific force ``R_mid^T (a - g)`` in the body frame. ``tests/test_strapdown.py`` holds it equal to the
numpy computation. :func:`imu_sample_drone` adds one drone's noise and bias walk to it from pre-drawn normals
(a fused per-drone loop calls it; ``tests/test_fleet_loop.py`` holds it to the numpy IMU).
"""

from __future__ import annotations

import math

import numba

from swarm.jit import LEAF


@numba.njit(cache=True)
def imu_kinematics(q_prev, rpy_new, accel_world, dt, gravity, f_out, w_out, q_new_out):
    """Every drone: (N, 4) previous attitude, (N, 3) new roll-pitch-yaw, (N, 3) mean world acceleration ->
    (N, 3) mean specific force, (N, 3) mean body rate, (N, 4) the new attitude (short way from the previous)."""
    for i in range(q_prev.shape[0]):
        imu_kinematics_drone(
            i, q_prev, rpy_new[i, 0], rpy_new[i, 1], rpy_new[i, 2], accel_world[i, 0], accel_world[i, 1],
            accel_world[i, 2], dt, gravity, f_out, w_out, q_new_out,
        )  # fmt: skip


@numba.njit(**LEAF)
def imu_kinematics_drone(i, q_prev, roll, pitch, yaw, ax, ay, az, dt, gravity, f_out, w_out, q_new_out):
    """Row ``i`` of :func:`imu_kinematics` (``q_new_out`` may be ``q_prev``: it is read first)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    n0 = cr * cp * cy + sr * sp * sy
    n1 = sr * cp * cy - cr * sp * sy
    n2 = cr * sp * cy + sr * cp * sy
    n3 = cr * cp * sy - sr * sp * cy
    p0, p1, p2, p3 = q_prev[i, 0], q_prev[i, 1], q_prev[i, 2], q_prev[i, 3]
    if p0 * n0 + p1 * n1 + p2 * n2 + p3 * n3 < 0.0:  # the same rotation, the short way
        n0, n1, n2, n3 = -n0, -n1, -n2, -n3
    # d = conj(p) * n
    d0 = p0 * n0 + p1 * n1 + p2 * n2 + p3 * n3
    d1 = p0 * n1 - p1 * n0 - p2 * n3 + p3 * n2
    d2 = p0 * n2 + p1 * n3 - p2 * n0 - p3 * n1
    d3 = p0 * n3 - p1 * n2 + p2 * n1 - p3 * n0
    s = math.sqrt(d1 * d1 + d2 * d2 + d3 * d3)
    ang = 2.0 * math.atan2(s, d0)
    k = ang / s if s > 1e-15 else 2.0
    rx, ry, rz = k * d1, k * d2, k * d3  # rotation vector over the period
    w_out[i, 0] = rx / dt
    w_out[i, 1] = ry / dt
    w_out[i, 2] = rz / dt
    # q_mid = p * exp(r / 2)
    ha = 0.5 * math.sqrt(rx * rx + ry * ry + rz * rz)
    if ha > 1e-12:
        c, sn = math.cos(0.5 * ha), math.sin(0.5 * ha) / (2.0 * ha)
    else:
        c, sn = 1.0, 0.25
    e0, e1, e2, e3 = c, rx * sn, ry * sn, rz * sn
    m0 = p0 * e0 - p1 * e1 - p2 * e2 - p3 * e3
    m1 = p0 * e1 + p1 * e0 + p2 * e3 - p3 * e2
    m2 = p0 * e2 - p1 * e3 + p2 * e0 + p3 * e1
    m3 = p0 * e3 + p1 * e2 - p2 * e1 + p3 * e0
    az = az + gravity
    # R_mid^T a
    f_out[i, 0] = (
        (1 - 2 * (m2 * m2 + m3 * m3)) * ax + 2 * (m1 * m2 + m0 * m3) * ay + 2 * (m1 * m3 - m0 * m2) * az
    )
    f_out[i, 1] = (
        2 * (m1 * m2 - m0 * m3) * ax + (1 - 2 * (m1 * m1 + m3 * m3)) * ay + 2 * (m2 * m3 + m0 * m1) * az
    )
    f_out[i, 2] = (
        2 * (m1 * m3 + m0 * m2) * ax + 2 * (m2 * m3 - m0 * m1) * ay + (1 - 2 * (m1 * m1 + m2 * m2)) * az
    )
    q_new_out[i, 0], q_new_out[i, 1], q_new_out[i, 2], q_new_out[i, 3] = n0, n1, n2, n3


@numba.njit(**LEAF)
def imu_sample_drone(i, f_true, w_true, accel_bias, gyro_bias, draws, m, scales, accel_out, gyro_out):
    """Drone ``i``'s noisy IMU sample ``m`` (:meth:`swarm.world.sensors.ImuArray.measure_body` for one row).

    ``f_true``, ``w_true`` (N, 3) true specific forces and body rates (row ``i`` read); ``draws`` (M, 4, N, 3) standard normals
    (white accelerometer, white gyroscope, accelerometer bias step, gyroscope bias step);
    ``scales`` :meth:`~swarm.world.sensors.ImuArray.noise_scales`. Writes ``accel_out[i]``, ``gyro_out[i]``
    and steps the biases' rows.
    """
    for r in range(3):
        accel_out[i, r] = (f_true[i, r] + accel_bias[i, r]) + scales[0] * draws[m, 0, i, r]
        gyro_out[i, r] = (w_true[i, r] + gyro_bias[i, r]) + scales[1] * draws[m, 1, i, r]
        accel_bias[i, r] = accel_bias[i, r] + scales[2] * draws[m, 2, i, r]
        gyro_bias[i, r] = gyro_bias[i, r] + scales[3] * draws[m, 3, i, r]
