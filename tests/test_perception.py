"""The env's per-drone perception: batched IMU parity with the reference model, landmarks, occlusion."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from swarm.env.perception import SwarmPerception, world_landmarks
from swarm.scenario import Scenario
from swarm.world.plant import rpy_to_rotation
from swarm.world.sensors import ImuConfig, ImuModel

SMALL = Path(__file__).parent / "scenarios" / "small.toml"
QUIET = ImuConfig(
    rate_hz=100.0, accel_noise_density=0.0, gyro_noise_density=0.0, accel_bias_random_walk=0.0,
    gyro_bias_random_walk=0.0, accel_bias_sigma=0.0, gyro_bias_sigma=0.0,
)  # fmt: skip


def test_batched_imu_equals_the_reference_imu_model():
    sc = Scenario.from_file(SMALL)
    rng = np.random.default_rng(0)
    states = np.zeros((5, 12))
    states[:, 3:6] = rng.uniform(-0.6, 0.6, (5, 3))
    states[:, 9:12] = rng.normal(0, 1.0, (5, 3))
    accel = rng.normal(0, 2.0, (5, 3))
    per = SwarmPerception(sc.with_overrides({"num_drones": 5}), np.zeros((5, 3)), np.random.default_rng(1))
    per.imu_config = QUIET
    per.accel_bias[:] = 0.0
    per.gyro_bias[:] = 0.0
    per.integrate_all(states, accel, 0.01, 0.0, np.ones(5, dtype=bool))
    for i in range(5):
        ref = ImuModel(QUIET, np.random.default_rng(2)).measure(
            accel[i], rpy_to_rotation(states[i : i + 1, 3:6])[0], states[i, 9:12], np.random.default_rng(3)
        )
        np.testing.assert_allclose(per.accel[i], ref.accel, atol=1e-12)
        np.testing.assert_allclose(per.gyro[i], ref.gyro, atol=1e-12)
    # at rest and level the accelerometer reads +g along body z
    per.integrate_all(np.zeros((5, 12)), np.zeros((5, 3)), 0.01, 0.02, np.ones(5, dtype=bool))
    np.testing.assert_allclose(per.accel, np.tile([0.0, 0.0, 9.80665], (5, 1)), atol=1e-12)


def test_landmarks_are_building_corners_and_extras():
    sc = Scenario.default()
    lm = world_landmarks(sc)
    assert lm.shape == (4 * len(sc.buildings) + len(sc.landmarks), 2)
    assert [21.0 + 10.0, 21.0 + 10.0] in lm.tolist()  # a corner of block_sw


def test_buildings_occlude_landmarks():
    sc = Scenario.from_file(SMALL)
    per = SwarmPerception(sc, np.array([[5.0, 3.0, 0.0], [3.0, 5.0, 0.0]]), np.random.default_rng(0))
    corners = world_landmarks(sc)  # the tower's four corners (16..24 m)
    pose = np.array([5.0, 20.0, 0.0])  # west of the tower: its two east corners are hidden
    from swarm.world.sensors import Detections

    det = Detections(np.ones(4), np.zeros(4), np.arange(4))
    visible = per._line_of_sight(pose, det)
    east = corners[:, 0] > 20.0
    assert visible.tolist() == (~east).tolist()


def test_dead_reckoning_follows_the_odometry():
    sc = Scenario.from_file(SMALL)
    per = SwarmPerception(sc, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, math.pi / 2]]), np.random.default_rng(4))
    per.odometry_sigma = np.zeros(3)
    states = np.zeros((2, 12))
    states[:, 6] = 1.0  # 1 m/s east in the world
    for k in range(100):
        states[0, 0] = states[1, 0] = 0.01 * (k + 1)
        states[1, 5] = math.pi / 2
        per.integrate_all(states, np.zeros((2, 3)), 0.01, 0.01 * k, np.ones(2, dtype=bool))
    np.testing.assert_allclose(per.nav_pose[:, 0], [1.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(per.nav_pose[:, 1], [0.0, 0.0], atol=1e-9)
