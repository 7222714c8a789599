"""The batched error-state INS: consistency (NEES) on a seeded flight, what the IMU and the aids each bring,
batched-equals-single parity, the measurement Jacobians against finite differences, masking and bad input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from ins_flight import body_rates as true_rates
from ins_flight import fly, imu_truth, truth

from swarm.agents.estimation import (
    InsConfig,
    body_rates,
    euler_rpy,
    ins_init,
    ins_predict,
    nees,
    std,
    update_baro_altitude,
    update_landmark_bearings,
    update_mag_heading,
    update_position,
    update_velocity,
    update_yaw,
)
from swarm.agents.estimation.ins import (
    ATT,
    MAG_OFFSET,
    _yaw_and_jacobian,
    attitude_error,
    initial_covariance,
    landmark_model,
)
from swarm.agents.estimation.rotations import (
    quat_exp,
    quat_multiply,
    quat_to_rotation,
    rotation_to_quat,
    rotation_to_rpy,
    rpy_to_quat,
)
from swarm.errors import SwarmInputError
from swarm.world.sensors import ImuConfig

DURATION_S = 15.0


@pytest.fixture(scope="module")
def nominal():
    return fly(n=8, duration_s=DURATION_S, seed=1)


def _rmse(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(err**2, axis=-1))))


def test_fleet_nees_is_consistent_with_baro_mag_and_position_fixes(nominal):
    _, log = nominal
    mean = float(np.mean(log["nees"]))
    assert 0.5 <= mean <= 2.0, mean
    # every drone, not only the mean: no drone's filter is badly over- or under-confident
    per_drone = log["nees"].mean(axis=0)
    assert np.all((per_drone > 0.3) & (per_drone < 3.0)), per_drone
    # and it is an estimate, not the truth: errors of a few decimetres, a few tenths of a degree
    assert 0.05 < _rmse(log["pos_err"]) < 0.6
    assert np.degrees(_rmse(log["att_err"])) < 1.5


def test_raising_imu_noise_raises_velocity_and_attitude_error(nominal):
    _, base = nominal
    _, noisy = fly(n=8, duration_s=DURATION_S, seed=1, imu_noise_scale=20.0)
    late = base["t"] > 5.0  # after the start-up transient (the prior's errors)
    # heading error is set by the magnetometer's calibration offset, roll/pitch and velocity by the IMU
    ratio_v = _rmse(noisy["vel_err"][late]) / _rmse(base["vel_err"][late])
    ratio_tilt = _rmse(noisy["att_err"][late][..., :2]) / _rmse(base["att_err"][late][..., :2])
    print(f"imu_noise_scale 20: velocity error x{ratio_v:.2f}, roll/pitch error x{ratio_tilt:.2f}")
    assert ratio_v > 1.3 and ratio_tilt > 1.3, (ratio_v, ratio_tilt)
    assert 0.5 <= float(np.mean(noisy["nees"])) <= 2.0  # the scale reaches the filter's Q too


def test_without_position_fixes_horizontal_error_grows_and_altitude_stays_bounded():
    _, log = fly(n=8, duration_s=DURATION_S, seed=2, fix_period_s=None)
    t = log["t"]
    horiz = np.sqrt(np.mean(np.sum(log["pos_err"][..., :2] ** 2, axis=-1), axis=1))  # fleet RMS over time
    early, late = horiz[(t > 2) & (t < 4)].mean(), horiz[t > DURATION_S - 2].mean()
    assert late > 4.0 * early and late > 2.0, (early, late)
    assert np.all(np.diff(log["pos_std"][:, :, 0].mean(axis=1)) > -1e-9)  # the filter knows it is drifting
    # the barometer holds the altitude: error within 4 sigma of its noise + drift all along
    z_bound = 4.0 * np.hypot(0.1, 0.3)
    assert np.max(np.abs(log["pos_err"][..., 2])) < z_bound
    assert 0.5 <= float(np.mean(log["nees"])) <= 2.0


def _random_inputs(n: int, steps: int, seed: int):
    rng = np.random.default_rng(seed)
    acc = np.array([0.0, 0.0, 9.80665]) + rng.normal(0, 0.5, (steps, n, 3))
    gyr = rng.normal(0, 0.3, (steps, n, 3))
    return rng, acc, gyr


def test_batched_equals_one_drone_at_a_time():
    n, steps = 4, 60
    cfg = InsConfig()
    rng, acc, gyr = _random_inputs(n, steps, 3)
    p0 = rng.normal(0, 5, (n, 3))
    yaw0 = rng.uniform(-3, 3, n)
    baro = rng.normal(0, 1, (steps, n))
    mag = rng.uniform(-3, 3, (steps, n))
    fix = rng.normal(0, 5, (steps, n, 3))
    vel = rng.normal(0, 1, (steps, n, 3))
    lms = rng.normal(0, 20, (steps, n, 3, 3))
    az, el = rng.uniform(-1, 1, (steps, n, 3)), rng.uniform(-0.5, 0.5, (steps, n, 3))
    valid = rng.random((steps, n, 3)) < 0.7

    def run(sl):
        st = ins_init(p0[sl], yaw0[sl], cfg)
        for k in range(steps):
            st = ins_predict(st, acc[k, sl], gyr[k, sl], 0.01, cfg)
            st, _ = update_baro_altitude(st, baro[k, sl], 0.1)
            if k % 5 == 0:
                st, _ = update_mag_heading(st, mag[k, sl], 0.02)
                st, _ = update_position(st, fix[k, sl], 0.3 * np.eye(3))
                st, _ = update_velocity(st, vel[k, sl], 0.05)
                st, _ = update_yaw(st, mag[k, sl], 0.01)
                st, _ = update_landmark_bearings(st, lms[k, sl], az[k, sl], el[k, sl], 0.01, valid[k, sl])
        return st

    batched = run(slice(None))
    for i in range(n):
        single = run(slice(i, i + 1))
        np.testing.assert_allclose(batched.position_m[i], single.position_m[0], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(batched.quat_wxyz[i], single.quat_wxyz[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(batched.cov[i], single.cov[0], rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(batched.gyro_bias_rad_s[i], single.gyro_bias_rad_s[0], atol=1e-12)


def test_strapdown_follows_the_analytic_trajectory_without_noise():
    """Noise-free IMU period means of the figure-eight: 10 s of pure propagation stays within millimetres."""
    from swarm.world.sensors import specific_force

    hz, dur = 100.0, 10.0
    phase, yaw0 = np.array([0.0, 2.0, 4.0]), np.array([0.0, 1.0, -2.0])
    times = (np.arange(int(dur * hz) + 1) / hz)[:, None]
    P, V, _, R = truth(times, phase, yaw0)
    A_imu, R_imu, W_imu = imu_truth(times, phase, yaw0)
    # the delta angles agree with the instantaneous body rates to O(dt)
    np.testing.assert_allclose(W_imu, true_rates(times[:-1] + 0.5 / hz, phase, yaw0), atol=1e-4)
    cfg = InsConfig()
    rpy0 = rotation_to_rpy(R[0])
    st = ins_init(P[0], rpy0[:, 2], cfg, velocity=V[0], roll_pitch_rad=rpy0[:, :2])
    for k in range(len(times) - 1):
        st = ins_predict(st, specific_force(A_imu[k], R_imu[k]), W_imu[k], 1.0 / hz, cfg)
    assert np.max(np.abs(st.position_m - P[-1])) < 5e-3
    assert np.max(np.abs(st.velocity_m_s - V[-1])) < 1e-3
    assert np.max(np.abs(attitude_error(st, rotation_to_rpy(R[-1])))) < 1e-6
    np.testing.assert_allclose(euler_rpy(st), rotation_to_rpy(quat_to_rotation(st.quat_wxyz)))


def test_covariance_grows_as_the_noise_densities_say():
    """At rest, level, no bias uncertainty: the velocity variance grows as ``sigma_a^2 t`` (+ tilt coupling 0)."""
    cfg = InsConfig(accel_bias_sigma=0.0, gyro_bias_sigma=0.0, tilt_sigma_rad=0.0, yaw_sigma_rad=0.0,
                    accel_bias_random_walk=0.0, gyro_bias_random_walk=0.0, velocity_sigma_m_s=0.0)  # fmt: skip
    st = ins_init(np.zeros((1, 3)), np.zeros(1), cfg)
    for _ in range(100):
        st = ins_predict(st, np.array([[0, 0, 9.80665]]), np.zeros((1, 3)), 0.01, cfg)
    np.testing.assert_allclose(std(st)[0, 6:9], cfg.gyro_noise_density, rtol=1e-9)  # sigma_g sqrt(1 s)
    # velocity: accel white noise plus the gravity seen through the growing tilt (g^2 sigma_g^2 t^3 / 3)
    expected = cfg.accel_noise_density**2 + (9.80665 * cfg.gyro_noise_density) ** 2 / 3.0
    np.testing.assert_allclose(std(st)[0, 3] ** 2, expected, rtol=0.02)
    twice = InsConfig(**{**cfg.__dict__, "imu_noise_scale": 2.0})
    st2 = ins_init(np.zeros((1, 3)), np.zeros(1), twice)
    st2 = ins_predict(st2, np.array([[0, 0, 9.80665]]), np.zeros((1, 3)), 0.01, twice)
    st1 = ins_predict(ins_init(np.zeros((1, 3)), np.zeros(1), cfg), np.array([[0, 0, 9.80665]]),
                      np.zeros((1, 3)), 0.01, cfg)  # fmt: skip
    np.testing.assert_allclose(st2.cov[0, 3, 3], 4.0 * st1.cov[0, 3, 3], rtol=1e-12)


def test_yaw_jacobian_matches_finite_differences():
    rng = np.random.default_rng(4)
    rpy = rng.uniform(-0.6, 0.6, (6, 3)) * [1, 1, 5]
    R = quat_to_rotation(rpy_to_quat(rpy))
    yaw, J = _yaw_and_jacobian(R)
    np.testing.assert_allclose(yaw, rpy[:, 2], atol=1e-12)
    h = 1e-6
    for k in range(3):
        e = np.zeros((6, 3))
        e[:, k] = h
        Rp = quat_to_rotation(quat_multiply(quat_exp(e), rpy_to_quat(rpy)))  # R_true = Exp(dtheta) R
        num = (rotation_to_rpy(Rp)[:, 2] - yaw) / h
        np.testing.assert_allclose(J[:, k], num, atol=1e-5)


def test_landmark_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    n, K = 3, 4
    st = ins_init(rng.normal(0, 3, (n, 3)), rng.uniform(-3, 3, n), InsConfig(),
                  roll_pitch_rad=rng.normal(0, 0.2, (n, 2)))  # fmt: skip
    L = st.position_m[:, None, :] + rng.normal(0, 10, (n, K, 3))
    mount = (0.1, 0.02, -0.03)
    pred, H = landmark_model(st, L, mount)
    h = 1e-6
    for k in range(3):
        e = np.zeros((n, 3))
        e[:, k] = h
        moved = replace(st, position_m=st.position_m + e)
        np.testing.assert_allclose((landmark_model(moved, L, mount)[0] - pred) / h, H[..., k], atol=2e-5)
        turned = replace(st, quat_wxyz=quat_multiply(quat_exp(e), st.quat_wxyz))
        np.testing.assert_allclose((landmark_model(turned, L, mount)[0] - pred) / h, H[..., 6 + k], atol=2e-5)
    # the prediction itself against a hand computation for one point
    R = st.rotation()[0]
    d = R.T @ (L[0, 0] - st.position_m[0]) - np.asarray(mount)
    np.testing.assert_allclose(pred[0, 0], [np.arctan2(d[1], d[0]), np.arcsin(d[2] / np.linalg.norm(d)),
                                            np.linalg.norm(d)], atol=1e-12)  # fmt: skip


def test_landmark_bearings_reduce_position_and_heading_uncertainty():
    cfg = InsConfig(position_sigma_m=2.0, yaw_sigma_rad=0.2)
    st = ins_init(np.array([[0.0, 0.0, 5.0]]), np.zeros(1), cfg)
    L = np.array([[[10.0, 5.0, 0.0], [12.0, -6.0, 8.0], [8.0, 0.0, 1.0], [15.0, 3.0, 10.0]]])
    d = L[0] - st.position_m[0]
    az = np.arctan2(d[:, 1], d[:, 0])[None]
    el = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))[None]
    r = np.linalg.norm(d, axis=1)[None]
    before = std(st)[0]
    new, innov = update_landmark_bearings(
        st, L, az, el, 0.005, np.ones((1, 4), bool), range_m=r, range_sigma_m=0.1
    )
    after = std(new)[0]
    assert np.all(after[:3] < 0.2 * before[:3])
    assert after[8] < 0.2 * before[8]
    assert innov.dof[0] == 12 and innov.nis[0] == pytest.approx(0.0, abs=1e-12)


def test_masks_leave_inactive_drones_untouched_and_zero_velocity_update_works():
    cfg = InsConfig()
    st = ins_init(np.zeros((3, 3)), np.zeros(3), cfg, velocity=np.ones((3, 3)))
    acc = np.tile([1.0, 0.0, 9.80665], (3, 1))
    moved = ins_predict(st, acc, np.zeros((3, 3)), 0.1, cfg, active=np.array([True, False, True]))
    np.testing.assert_array_equal(moved.position_m[1], st.position_m[1])
    np.testing.assert_array_equal(moved.cov[1], st.cov[1])
    assert moved.position_m[0, 0] > 0.1
    zv, innov = update_velocity(moved, np.zeros((3, 3)), 1e-4, valid=np.array([False, True, True]))
    np.testing.assert_array_equal(zv.velocity_m_s[0], moved.velocity_m_s[0])
    assert np.all(np.abs(zv.velocity_m_s[1:]) < 0.05)
    assert np.isnan(innov.nis[0]) and innov.dof[0] == 0 and not innov.accepted[0]
    # a gate rejects a wild fix
    fixed, gi = update_position(zv, np.full((3, 2), 100.0), 0.01 * np.eye(2), gate_nis=13.8)
    assert not gi.accepted.any()
    np.testing.assert_array_equal(fixed.position_m, zv.position_m)


def test_baro_and_mag_states_absorb_their_sensor_errors():
    """A constant heading offset seen against a SLAM yaw ends up in the offset state, not the attitude."""
    cfg = InsConfig()
    st = ins_init(np.zeros((1, 3)), np.zeros(1), cfg)
    for _ in range(200):
        st = ins_predict(st, np.array([[0, 0, 9.80665]]), np.zeros((1, 3)), 0.01, cfg)
        st, _ = update_mag_heading(st, np.array([0.01]), 1e-3)
        st, _ = update_yaw(st, np.array([0.0]), 1e-6)
    assert st.mag_offset_rad[0] == pytest.approx(0.01, abs=5e-4)
    assert abs(euler_rpy(st)[0, 2]) < 5e-4
    assert std(st)[0, MAG_OFFSET] < 0.2 * cfg.mag_offset_sigma_rad
    np.testing.assert_allclose(body_rates(np.ones((1, 3)), st), 1.0 - st.gyro_bias_rad_s)
    assert std(st)[0, ATT].shape == (3,)


def test_nees_is_one_on_average_for_errors_drawn_from_the_covariance():
    cfg = InsConfig()
    n = 4000
    st = ins_init(np.zeros((n, 3)), np.zeros(n), cfg)
    rng = np.random.default_rng(6)
    e = rng.standard_normal((n, 9)) * np.sqrt(np.diag(initial_covariance(cfg, 1)[0])[:9])
    q_true = quat_multiply(quat_exp(e[:, 6:]), st.quat_wxyz)
    rpy_true = rotation_to_rpy(quat_to_rotation(q_true))
    val = nees(st, e[:, :3], e[:, 3:6], rpy_true)
    assert np.mean(val) == pytest.approx(1.0, abs=0.05)
    np.testing.assert_allclose(
        rotation_to_quat(quat_to_rotation(q_true)), q_true * np.sign(q_true[:, :1]), atol=1e-12
    )


def test_bad_input_is_one_line_errors():
    cfg = InsConfig()
    st = ins_init(np.zeros((2, 3)), np.zeros(2), cfg)
    with pytest.raises(SwarmInputError, match="dt_s"):
        ins_predict(st, np.zeros((2, 3)), np.zeros((2, 3)), -0.01, cfg)
    with pytest.raises(SwarmInputError, match="pos_m"):
        update_position(st, np.zeros((2, 4)), np.eye(4))
    with pytest.raises(SwarmInputError, match="noise"):
        update_baro_altitude(st, np.zeros(2), 0.0)
    with pytest.raises(SwarmInputError, match="ins.imu_noise_scale"):
        InsConfig(imu_noise_scale=-1.0)
    with pytest.raises(SwarmInputError, match="ins_init"):
        ins_init(np.full((1, 3), np.nan), np.zeros(1), cfg)
    scaled = InsConfig.from_sensors(ImuConfig(), imu_noise_scale=3.0)
    assert scaled.imu_noise_scale == 3.0 and scaled.gyro_noise_density == ImuConfig().gyro_noise_density


def test_camera_landmark_frames_correct_a_drifted_estimate():
    """The camera sensor's output, fed to the landmark update as the lead will wire it, pulls a 1 m, 3 deg
    off estimate back toward the truth (fleet mean error / 3 or better) with an error inside its own 3-sigma."""
    from swarm.world.camera import CameraConfig
    from swarm.world.camera_landmarks import Boxes, CameraLandmarkConfig, observe_landmarks, scene_landmarks

    class B:
        def __init__(self, c):
            self.center_m, self.size_m, self.yaw_deg = c, (8.0, 8.0, 12.0), 0.0

    boxes = Boxes.from_buildings([B((25.0, -12.0)), B((30.0, 12.0)), B((45.0, 0.0))])
    lms = scene_landmarks(boxes)
    cam = CameraLandmarkConfig(camera=CameraConfig(mount_xyz_m=(0.1, 0.0, 0.0), mount_pitch_rad=0.2))
    rng = np.random.default_rng(7)
    n = 6
    true_p = np.column_stack([np.zeros(n), rng.uniform(-4, 4, n), np.full(n, 6.0)])
    true_rpy = np.column_stack([np.zeros((n, 2)), rng.uniform(-0.2, 0.2, n)])
    R_true = quat_to_rotation(rpy_to_quat(true_rpy))
    cfg = InsConfig(position_sigma_m=1.0, yaw_sigma_rad=0.05)
    st = ins_init(true_p + rng.normal(0, 1.0, (n, 3)), true_rpy[:, 2] + rng.normal(0, 0.05, n), cfg)
    before = np.linalg.norm(st.position_m - true_p, axis=1)
    for _ in range(3):
        obs = observe_landmarks(cam, lms, boxes, true_p, R_true, rng)
        assert np.all(obs.valid.sum(axis=1) >= 3)
        st, innov = update_landmark_bearings(
            st, lms[np.maximum(obs.ids, 0)], obs.azimuth_rad, obs.elevation_rad, cam.bearing_sigma_rad,
            obs.valid, range_m=obs.range_m, range_sigma_m=cam.range_sigma_m(obs.range_m),
            mount_xyz_m=cam.camera.mount_xyz_m, gate_nis=None,
        )  # fmt: skip
        assert np.all(innov.accepted)
    err = st.position_m - true_p
    after = np.linalg.norm(err, axis=1)
    assert np.all(after < before) and after.mean() < 0.3 * before.mean(), (before, after)
    assert np.all(np.abs(err) < 3.0 * std(st)[:, :3] + 1e-3)
    assert np.all(np.abs(attitude_error(st, true_rpy)[:, 2]) < 3.0 * std(st)[:, 8] + 1e-4)
