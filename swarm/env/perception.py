"""What each drone senses and believes: IMU, landmark detector, odometry, SLAM and the navigation solution.

For every drone, each env step:

1. the IMU samples specific force and body rates (noise and bias random walk) at its own rate;
2. odometry (body-frame ``[vx, vy, yaw_rate]`` with white noise, as visual-inertial odometry provides) is
   averaged over the step and drives the SLAM prediction;
3. the landmark detector scans the landmarks in line of sight (buildings occlude) within range and field of
   view, with noise, misses and clutter, and the SLAM fuses the scan (EKF or iSAM2; association known, NN or
   JCBB);
4. the navigation solution is the SLAM pose, dead-reckoned with the odometry between SLAM updates (this is what
   the position controller flies on with ``controller_feedback="estimate"``).

Altitude comes from a barometer fused with the accelerometer, and roll, pitch and heading from the IMU's
attitude estimator (AHRS); their errors are first-order Gauss-Markov processes (smooth, as a filter's output is),
of standard deviation ``BARO_SIGMA_M``, ``AHRS_SIGMA_RAD`` and ``HEADING_SIGMA_RAD``. All noise is drawn from the
Generators passed in.
"""

from __future__ import annotations

import math

import numpy as np

from swarm.agents.navigation import visible
from swarm.agents.slam.ekf import EkfSlam
from swarm.agents.slam.models import SlamConfig
from swarm.env.builder import footprints, world_landmarks
from swarm.env.observations import NavView
from swarm.scenario import Scenario
from swarm.world.plant import rpy_to_rotation
from swarm.world.sensors import ImuConfig, LandmarkDetector, LandmarkDetectorConfig, specific_force

#: Altitude estimate (barometer fused with the accelerometer): error is a Gauss-Markov process of this size.
BARO_SIGMA_M = 0.05
BARO_TIME_CONSTANT_S = 2.0
#: Attitude estimate (AHRS: gyro, accelerometer, magnetometer): roll/pitch and heading errors, likewise.
AHRS_SIGMA_RAD = 0.005
HEADING_SIGMA_RAD = 0.01
AHRS_TIME_CONSTANT_S = 1.0


class SwarmPerception:
    """Sensors and SLAM of every drone of a scenario (vectorised over drones; one SLAM estimator each).

    Args:
        scenario: The world (landmarks, sensor noise, rates).
        start_poses: (N, 3) known start poses ``[x, y, yaw]`` (the SLAM's origin).
        rng: Source of every sensor's noise.
        slam: ``"ekf"``, ``"isam2"`` or ``"none"`` (dead reckoning only).
        association: ``"known"``, ``"nn"`` or ``"jcbb"``.

    Attributes:
        nav_pose: (N, 3) navigation solution x, y, yaw.
        altitude_m: (N,) barometric altitude.
        roll_pitch: (N, 2) attitude estimate (AHRS).
        heading_rad: (N,) heading estimate (AHRS).
        accel: (N, 3) last accelerometer sample (body, m/s^2).
        gyro: (N, 3) last gyroscope sample (body, rad/s).
    """

    def __init__(
        self,
        scenario: Scenario,
        start_poses: np.ndarray,
        rng: np.random.Generator,
        *,
        slam: str = "ekf",
        association: str = "nn",
    ) -> None:
        s = scenario.sensors
        self.landmarks = world_landmarks(scenario)
        self.footprints = footprints(scenario)
        self.detector = LandmarkDetector(
            LandmarkDetectorConfig(
                max_range_m=s.detector_range_m,
                fov_rad=math.radians(s.detector_fov_deg),
                range_sigma_m=s.range_sigma_m,
                bearing_sigma_rad=math.radians(s.bearing_sigma_deg),
                miss_prob=s.miss_probability,
                clutter_rate=s.clutter_rate,
                rate_hz=scenario.rates.slam_hz,
            ),
            self.landmarks,
        )
        self.odometry_sigma = np.asarray(s.odometry_sigma, dtype=float)
        self.slam_kind = slam
        self.config = SlamConfig(
            odometry_sigma=tuple(s.odometry_sigma),
            range_sigma_m=s.range_sigma_m,
            bearing_sigma_rad=math.radians(s.bearing_sigma_deg),
            association=association,
        )
        start = np.asarray(start_poses, dtype=float).reshape(-1, 3)
        n = len(start)
        self.n = n
        self.rng, self.rng_detect = rng.spawn(2)
        self.imu_config = ImuConfig(rate_hz=scenario.rates.imu_hz)
        c = self.imu_config
        self.accel_bias = c.accel_bias_sigma * self.rng.standard_normal((n, 3))
        self.gyro_bias = c.gyro_bias_sigma * self.rng.standard_normal((n, 3))
        self._imu_next_t = 0.0
        self.slams = [self._make_slam(p) for p in start]
        self.nav_pose = start.copy()
        self.odo_sum = np.zeros((n, 3))
        self.odo_time_s = 0.0
        self.altitude_m = np.zeros(n)
        self.roll_pitch = np.zeros((n, 2))
        self.heading_rad = start[:, 2].copy()
        self._baro_err = BARO_SIGMA_M * self.rng.standard_normal(n)
        self._ahrs_err = np.array(
            [AHRS_SIGMA_RAD, AHRS_SIGMA_RAD, HEADING_SIGMA_RAD]
        ) * self.rng.standard_normal((n, 3))
        self.accel = np.zeros((n, 3))
        self.gyro = np.zeros((n, 3))

    def _make_slam(self, pose: np.ndarray):
        if self.slam_kind == "none":
            return None
        if self.slam_kind == "isam2":
            from swarm.agents.slam.isam2 import Isam2Slam

            return Isam2Slam(self.config, pose)
        return EkfSlam(self.config, pose)

    # ----- high rate: odometry, barometer, attitude, IMU ---------------------------------------------
    def integrate_all(
        self, states: np.ndarray, accel_world: np.ndarray, dt_s: float, t_s: float, alive: np.ndarray
    ) -> None:
        """Called every controller period with the true (N, 12) states and (N, 3) world accelerations."""
        n = self.n
        rng = self.rng
        yaw = states[:, 5]
        c, s = np.cos(yaw), np.sin(yaw)
        v = states[:, 6:9]
        v_body = np.column_stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], yaw_rates(states)])
        odo = v_body + self.odometry_sigma * rng.standard_normal((n, 3))
        odo[~alive] = 0.0
        self.odo_sum += odo * dt_s
        self.odo_time_s += dt_s
        cy, sy = np.cos(self.nav_pose[:, 2]), np.sin(self.nav_pose[:, 2])
        self.nav_pose[:, 0] += dt_s * (cy * odo[:, 0] - sy * odo[:, 1])
        self.nav_pose[:, 1] += dt_s * (sy * odo[:, 0] + cy * odo[:, 1])
        self.nav_pose[:, 2] = np.arctan2(
            np.sin(self.nav_pose[:, 2] + dt_s * odo[:, 2]), np.cos(self.nav_pose[:, 2] + dt_s * odo[:, 2])
        )
        self._baro_err = _gauss_markov(self._baro_err, BARO_SIGMA_M, BARO_TIME_CONSTANT_S, dt_s, rng)
        sig = np.array([AHRS_SIGMA_RAD, AHRS_SIGMA_RAD, HEADING_SIGMA_RAD])
        self._ahrs_err = _gauss_markov(self._ahrs_err, sig, AHRS_TIME_CONSTANT_S, dt_s, rng)
        self.altitude_m = states[:, 2] + self._baro_err
        self.roll_pitch = states[:, 3:5] + self._ahrs_err[:, :2]
        self.heading_rad = np.arctan2(
            np.sin(states[:, 5] + self._ahrs_err[:, 2]), np.cos(states[:, 5] + self._ahrs_err[:, 2])
        )
        if t_s + 1e-12 >= self._imu_next_t:
            cfg = self.imu_config
            rot = rpy_to_rotation(states[:, 3:6])
            sq = math.sqrt(cfg.rate_hz)
            self.accel = (
                specific_force(accel_world, rot)
                + self.accel_bias
                + cfg.accel_noise_density * sq * rng.standard_normal((n, 3))
            )
            self.gyro = (
                states[:, 9:12] + self.gyro_bias + cfg.gyro_noise_density * sq * rng.standard_normal((n, 3))
            )
            sdt = math.sqrt(cfg.period_s)
            self.accel_bias += cfg.accel_bias_random_walk * sdt * rng.standard_normal((n, 3))
            self.gyro_bias += cfg.gyro_bias_random_walk * sdt * rng.standard_normal((n, 3))
            self._imu_next_t = t_s + cfg.period_s

    # ----- low rate: SLAM ----------------------------------------------------------------------------
    def slam_update_all(self, true_poses: np.ndarray, alive: np.ndarray) -> None:
        """Predict every live drone's SLAM with the step's mean odometry and fuse one landmark scan each."""
        if self.odo_time_s <= 0.0:
            return
        u_all = self.odo_sum / self.odo_time_s
        dt = self.odo_time_s
        self.odo_sum[:] = 0.0
        self.odo_time_s = 0.0
        for i, slam in enumerate(self.slams):
            if slam is None or not alive[i]:
                continue
            slam.predict(u_all[i], dt)
            det = self.detector.detect(true_poses[i], self.rng_detect)
            keep = self._line_of_sight(true_poses[i], det)
            ids = det.ids[keep] if self.config.association == "known" else None
            slam.update(det.ranges[keep], det.bearings[keep], ids)
            self.nav_pose[i] = np.asarray(slam.pose, dtype=float)

    def _line_of_sight(self, pose: np.ndarray, det) -> np.ndarray:
        keep = np.ones(len(det.ranges), dtype=bool)
        for k, lid in enumerate(det.ids):
            if lid >= 0:  # a corner sits on its building's boundary: test against slightly shrunk footprints
                keep[k] = visible(pose[:2], self.landmarks[lid], self.footprints, -0.05)
        return keep

    # ----- what a drone believes ---------------------------------------------------------------------
    def feedback(self, states: np.ndarray) -> np.ndarray:
        """(N, 12) states the controller flies on: the navigation solution where the drone has one."""
        fb = states.copy()
        fb[:, 0:2] = self.nav_pose[:, 0:2]  # SLAM position, dead-reckoned between updates
        fb[:, 2] = self.altitude_m  # barometer + accelerometer
        fb[:, 3:5] = self.roll_pitch  # AHRS
        fb[:, 5] = self.heading_rad
        return fb

    def position_estimate(self) -> np.ndarray:
        """(N, 3) estimated positions (what each drone broadcasts)."""
        return np.column_stack([self.nav_pose[:, 0], self.nav_pose[:, 1], self.altitude_m])

    def velocity_estimate(self, states: np.ndarray) -> np.ndarray:
        """(N, 3) estimated world velocities (odometry)."""
        return states[:, 6:9].copy()

    def pose_std_all(self) -> np.ndarray:
        return np.array([self.pose_std(i) for i in range(self.n)]).reshape(self.n, 3)

    def nav_view(self, states: np.ndarray) -> NavView:
        v = self.velocity_estimate(states)
        landed = (self.altitude_m < 0.35) & (np.linalg.norm(v, axis=1) < 0.3)
        return NavView(self.nav_pose.copy(), self.pose_std_all(), self.altitude_m.copy(), v,
                       self.roll_pitch.copy(), self.gyro.copy(), self.accel.copy(), landed)  # fmt: skip

    def truth_view(self, states: np.ndarray) -> NavView:
        v = states[:, 6:9]
        landed = (states[:, 2] < 0.35) & (np.linalg.norm(v, axis=1) < 0.3)
        return NavView(states[:, [0, 1, 5]].copy(), self.pose_std_all(), states[:, 2].copy(), v.copy(),
                       states[:, 3:5].copy(), self.gyro.copy(), self.accel.copy(), landed)  # fmt: skip

    def pose_estimate(self, i: int) -> np.ndarray:
        return self.nav_pose[i].copy()

    def pose_std(self, i: int) -> np.ndarray:
        slam = self.slams[i]
        if slam is None:
            return np.full(3, np.nan)
        return np.sqrt(np.maximum(np.diag(slam.pose_cov), 0.0))

    def map_estimate(self, i: int) -> np.ndarray:
        slam = self.slams[i]
        return np.zeros((0, 2)) if slam is None else np.asarray(slam.landmarks).reshape(-1, 2)


def _gauss_markov(x: np.ndarray, sigma, tau_s: float, dt_s: float, rng: np.random.Generator) -> np.ndarray:
    """One step of a stationary first-order Gauss-Markov process of standard deviation ``sigma``."""
    phi = math.exp(-dt_s / tau_s)
    return phi * x + np.asarray(sigma) * math.sqrt(1.0 - phi * phi) * rng.standard_normal(np.shape(x))


def yaw_rates(states: np.ndarray) -> np.ndarray:
    """(N,) world yaw rate from body rates and roll/pitch (ZYX Euler kinematics)."""
    roll, pitch = states[:, 3], states[:, 4]
    q, r = states[:, 10], states[:, 11]
    cp = np.cos(pitch)
    safe = np.where(np.abs(cp) < 1e-6, 1e-6, cp)
    return (np.sin(roll) * q + np.cos(roll) * r) / safe
