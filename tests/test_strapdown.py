"""The compiled IMU kinematics and strapdown step held equal to their numpy references."""

from __future__ import annotations

import numpy as np

from swarm.agents.estimation.rotations import (
    quat_conjugate,
    quat_exp,
    quat_log,
    quat_multiply,
    quat_to_rotation,
    rpy_to_quat,
)
from swarm.agents.estimation.strapdown import nav_feedback, strapdown_fleet, strapdown_reference
from swarm.world.imu_kinematics import imu_kinematics
from swarm.world.plant import rotation_to_rpy
from swarm.world.sensors import specific_force

G = 9.80665


def test_compiled_strapdown_equals_numpy():
    rng = np.random.default_rng(5)
    n = 16
    pos, vel = rng.normal(0, 5, (n, 3)), rng.normal(0, 2, (n, 3))
    quat = rpy_to_quat(rng.uniform(-0.8, 0.8, (n, 3)) * [1, 1, 3])
    ba, bg = rng.normal(0, 0.05, (n, 3)), rng.normal(0, 0.01, (n, 3))
    alive = rng.random(n) > 0.2
    a, b, c = pos.copy(), vel.copy(), quat.copy()
    for _ in range(20):
        acc = rng.normal(0, 2, (n, 3)) + [0, 0, G]
        gyr = rng.normal(0, 1.5, (n, 3))
        a, b, c = strapdown_reference(a, b, c, ba, bg, acc, gyr, 0.01, G, alive)
        strapdown_fleet(pos, vel, quat, ba, bg, acc, gyr, 0.01, G, alive)
    np.testing.assert_allclose(pos, a, atol=1e-12)
    np.testing.assert_allclose(vel, b, atol=1e-12)
    np.testing.assert_allclose(quat, c, atol=1e-12)
    fb = np.empty((n, 12))
    nav_feedback(pos, vel, quat, gyr, bg, fb)
    np.testing.assert_allclose(fb[:, 3:6], rotation_to_rpy(quat_to_rotation(quat)), atol=1e-12)
    np.testing.assert_allclose(fb[:, 9:12], gyr - bg, atol=1e-15)


def test_imu_kinematics_is_the_mean_rate_and_mid_attitude_specific_force():
    rng = np.random.default_rng(8)
    n, dt = 12, 0.01
    rpy0 = rng.uniform(-0.7, 0.7, (n, 3)) * [1, 1, 4]
    q0 = rpy_to_quat(rpy0)
    w = rng.normal(0, 2.0, (n, 3))  # body rates held over the period
    q1 = quat_multiply(q0, quat_exp(w * dt))
    rpy1 = rotation_to_rpy(quat_to_rotation(q1))
    acc = rng.normal(0, 3, (n, 3))
    f, w_out, q_out = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4))
    imu_kinematics(q0, rpy1, acc, dt, G, f, w_out, q_out)
    np.testing.assert_allclose(w_out, w, atol=1e-9)  # a constant rate is recovered exactly
    q_mid = quat_multiply(q0, quat_exp(0.5 * quat_log(quat_multiply(quat_conjugate(q0), q1))))
    np.testing.assert_allclose(f, specific_force(acc, quat_to_rotation(q_mid)), atol=1e-9)
    # the new attitude is the same rotation as q1 (sign chosen continuous with q0)
    np.testing.assert_allclose(quat_to_rotation(q_out), quat_to_rotation(q1), atol=1e-12)
    assert (np.einsum("ij,ij->i", q_out, q0) > 0).all()
