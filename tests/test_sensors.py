"""Sensor models: IMU specific force, noise and bias random walk; landmark detector geometry, noise, misses, clutter."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.errors import SwarmInputError
from swarm.geometry import wrap_angle
from swarm.world.sensors import (
    GRAVITY_W,
    ImuConfig,
    ImuModel,
    LandmarkDetector,
    LandmarkDetectorConfig,
    specific_force,
    visible,
)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_specific_force_cases():
    g = -GRAVITY_W[2]
    np.testing.assert_allclose(specific_force(np.zeros(3), np.eye(3)), [0, 0, g])  # hovering
    np.testing.assert_allclose(specific_force(GRAVITY_W, rot_x(0.7)), 0.0, atol=1e-12)  # free fall
    # rolled 90 deg about x: the body's y axis points up, so gravity's reaction reads along +y
    np.testing.assert_allclose(specific_force(np.zeros(3), rot_x(np.pi / 2)), [0, g, 0], atol=1e-12)
    # yaw does not change the reading; forward acceleration in a yawed body shows in body axes
    a = np.array([2.0, 0.0, 0.0])
    np.testing.assert_allclose(specific_force(a, rot_z(np.pi / 2)), [0, -2.0, g], atol=1e-12)
    # batched
    R = np.stack([np.eye(3), rot_x(np.pi / 2)])
    assert specific_force(np.zeros((2, 3)), R).shape == (2, 3)


def test_imu_white_noise_and_bias_levels():
    cfg = ImuConfig(rate_hz=400.0, accel_bias_random_walk=0.0, gyro_bias_random_walk=0.0)
    imu = ImuModel(cfg, np.random.default_rng(1))
    rng = np.random.default_rng(2)
    omega = np.array([0.1, -0.2, 0.3])
    samples = [imu.measure(np.zeros(3), np.eye(3), omega, rng) for _ in range(4000)]
    acc = np.array([s.accel for s in samples])
    gyr = np.array([s.gyro for s in samples])
    sd_a = cfg.accel_noise_density * np.sqrt(cfg.rate_hz)
    sd_g = cfg.gyro_noise_density * np.sqrt(cfg.rate_hz)
    np.testing.assert_allclose(acc.std(axis=0), sd_a, rtol=0.06)
    np.testing.assert_allclose(gyr.std(axis=0), sd_g, rtol=0.06)
    np.testing.assert_allclose(
        acc.mean(axis=0), [0, 0, 9.80665] + imu.accel_bias, atol=4 * sd_a / np.sqrt(4000)
    )
    np.testing.assert_allclose(gyr.mean(axis=0), omega + imu.gyro_bias, atol=4 * sd_g / np.sqrt(4000))
    assert np.all(np.abs(imu.accel_bias) > 0)  # an initial bias was drawn
    np.testing.assert_allclose(np.diff([s.t for s in samples]), cfg.period_s)


def test_imu_bias_random_walk_variance_grows_linearly():
    cfg = ImuConfig(rate_hz=100.0, accel_bias_sigma=0.0, gyro_bias_sigma=0.0, gyro_bias_random_walk=1e-3)
    n_steps, n_imus = 200, 400
    rng = np.random.default_rng(3)
    finals = []
    for _ in range(n_imus):
        imu = ImuModel(cfg, rng)
        for _ in range(n_steps):
            imu.measure(np.zeros(3), np.eye(3), np.zeros(3), rng)
        finals.append(imu.gyro_bias)
    var = np.var(np.array(finals), axis=0)
    expected = cfg.gyro_bias_random_walk**2 * cfg.period_s * n_steps
    np.testing.assert_allclose(var, expected, rtol=0.2)


def test_imu_runs_at_its_own_rate_and_is_seeded():
    cfg = ImuConfig(rate_hz=200.0)
    imu = ImuModel(cfg, np.random.default_rng(0))
    rng = np.random.default_rng(5)
    count = 0
    for k in range(1000):  # a 1 kHz simulation loop for 1 s
        t = k * 1e-3
        if imu.due(t):
            imu.measure(np.zeros(3), np.eye(3), np.zeros(3), rng, t)
            count += 1
    assert count == 200

    def run(seed):
        m = ImuModel(cfg, np.random.default_rng(seed))
        r = np.random.default_rng(seed + 1)
        return np.array([m.measure(np.zeros(3), np.eye(3), np.zeros(3), r).accel for _ in range(5)])

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


LANDMARKS = np.array([[5.0, 0.0], [0.0, 5.0], [-5.0, 0.0], [3.0, -3.0], [20.0, 0.0], [0.2, 0.0]])


def test_detector_geometry_without_noise():
    cfg = LandmarkDetectorConfig(
        max_range_m=10.0, min_range_m=0.5, fov_rad=np.pi, range_sigma_m=0.0, bearing_sigma_rad=0.0
    )
    det = LandmarkDetector(cfg, LANDMARKS)
    scan = det.detect(np.array([0.0, 0.0, 0.0]), np.random.default_rng(0))
    order = np.argsort(scan.ids)
    # in front half-plane, within range: ids 0 (ahead), 1 (left, at +90 deg edge), 3 (right front)
    np.testing.assert_array_equal(scan.ids[order], [0, 1, 3])
    np.testing.assert_allclose(scan.ranges[order], [5.0, 5.0, np.hypot(3, 3)])
    np.testing.assert_allclose(scan.bearings[order], [0.0, np.pi / 2, -np.pi / 4])
    # turning the robot by 180 deg sees the one behind, at bearing ~ +-pi wrapped
    ids, r, b = visible(np.array([0.0, 0.0, np.pi]), LANDMARKS, cfg)
    assert 2 in ids and 0 not in ids
    assert abs(b[list(ids).index(2)]) < 1e-12


def test_detector_noise_misses_and_clutter_statistics():
    cfg = LandmarkDetectorConfig(
        max_range_m=10.0, range_sigma_m=0.2, bearing_sigma_rad=0.05, miss_prob=0.3, clutter_rate=1.5
    )
    det = LandmarkDetector(cfg, LANDMARKS[:4])
    rng = np.random.default_rng(11)
    n = 3000
    hits, clutter, dr, db = 0, [], [], []
    for _ in range(n):
        s = det.detect(np.zeros(3), rng)
        real = s.ids >= 0
        hits += real.sum()
        clutter.append((~real).sum())
        true_r = np.hypot(*LANDMARKS[s.ids[real]].T)
        true_b = np.arctan2(LANDMARKS[s.ids[real], 1], LANDMARKS[s.ids[real], 0])
        dr += list(s.ranges[real] - true_r)
        db += list(wrap_angle(s.bearings[real] - true_b))
        assert np.all(s.ranges[~real] <= cfg.max_range_m) and np.all(s.ranges[~real] >= cfg.min_range_m)
    assert hits / (4 * n) == pytest.approx(1 - cfg.miss_prob, abs=0.02)
    assert np.mean(clutter) == pytest.approx(cfg.clutter_rate, rel=0.05)
    assert np.var(clutter) == pytest.approx(cfg.clutter_rate, rel=0.1)  # Poisson
    assert np.std(dr) == pytest.approx(cfg.range_sigma_m, rel=0.05)
    assert np.std(db) == pytest.approx(cfg.bearing_sigma_rad, rel=0.05)


def test_detector_is_seeded():
    cfg = LandmarkDetectorConfig(miss_prob=0.2, clutter_rate=1.0)
    det = LandmarkDetector(cfg, LANDMARKS)
    a = det.detect(np.zeros(3), np.random.default_rng(4))
    b = det.detect(np.zeros(3), np.random.default_rng(4))
    np.testing.assert_array_equal(a.ranges, b.ranges)
    np.testing.assert_array_equal(a.ids, b.ids)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"miss_prob": 1.0}, "detector.miss_prob"),
        ({"fov_rad": 0.0}, "detector.fov_rad"),
        ({"min_range_m": 20.0}, "detector.min_range_m"),
        ({"clutter_rate": -1.0}, "detector.clutter_rate"),
    ],
    ids=["miss", "fov", "range", "clutter"],
)
def test_detector_config_rejects_bad_values(kwargs, field):
    with pytest.raises(SwarmInputError, match=field):
        LandmarkDetectorConfig(**kwargs)


def test_imu_config_and_landmarks_reject_bad_values():
    with pytest.raises(SwarmInputError, match="imu.rate_hz"):
        ImuConfig(rate_hz=0.0)
    with pytest.raises(SwarmInputError, match="landmarks"):
        LandmarkDetector(LandmarkDetectorConfig(), np.zeros((3, 3)))
