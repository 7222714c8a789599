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

Altitude comes from a barometer (white noise) and roll/pitch from the IMU's attitude estimator (modelled with a
small white error). All noise is drawn from the Generators passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.agents.navigation import Footprint, visible
from swarm.agents.slam.ekf import EkfSlam
from swarm.agents.slam.models import SlamConfig
from swarm.scenario import Scenario
from swarm.world.sensors import ImuConfig, ImuModel, LandmarkDetector, LandmarkDetectorConfig

BARO_SIGMA_M = 0.05
AHRS_SIGMA_RAD = 0.005


def world_landmarks(scenario: Scenario) -> np.ndarray:
    """(M, 2): every building's footprint corners, then the scenario's extra landmarks."""
    pts = [c for b in scenario.buildings for c in b.corners_m()]
    pts += [lm.position_m for lm in scenario.landmarks]
    return np.array(pts, dtype=float).reshape(-1, 2)


def footprints(scenario: Scenario) -> list[Footprint]:
    return [
        Footprint(b.center_m, (b.size_m[0] / 2, b.size_m[1] / 2), math.radians(b.yaw_deg))
        for b in scenario.buildings
    ]


@dataclass
class DronePerception:
    """One drone's sensors, SLAM estimator and navigation solution."""

    imu: ImuModel
    slam: object  # EkfSlam | Isam2Slam (SlamEstimator protocol)
    nav_pose: np.ndarray  # (3,) x, y, yaw
    odo_sum: np.ndarray  # (3,) accumulated odometry over the current step
    odo_time_s: float
    last_imu: tuple[np.ndarray, np.ndarray]
    altitude_m: float = 0.0
    roll_pitch: np.ndarray | None = None


class SwarmPerception:
    """Sensors and SLAM of every drone of a scenario.

    Args:
        scenario: The world (landmarks, sensor noise, rates).
        start_poses: (N, 3) known start poses ``[x, y, yaw]`` (the SLAM's origin).
        rng: Source of every sensor's noise (child generators are spawned from it).
        slam: ``"ekf"``, ``"isam2"`` or ``"none"`` (dead reckoning only).
        association: ``"known"``, ``"nn"`` or ``"jcbb"``.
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
        n = len(start_poses)
        self.rngs = rng.spawn(n)
        imu_cfg = ImuConfig(rate_hz=scenario.rates.imu_hz)
        self.drones: list[DronePerception] = []
        for i in range(n):
            pose = np.asarray(start_poses[i], dtype=float)
            self.drones.append(
                DronePerception(
                    imu=ImuModel(imu_cfg, self.rngs[i]),
                    slam=self._make_slam(pose),
                    nav_pose=pose.copy(),
                    odo_sum=np.zeros(3),
                    odo_time_s=0.0,
                    last_imu=(np.zeros(3), np.zeros(3)),
                    roll_pitch=np.zeros(2),
                )
            )

    def _make_slam(self, pose: np.ndarray):
        if self.slam_kind == "none":
            return None
        if self.slam_kind == "isam2":
            from swarm.agents.slam.isam2 import Isam2Slam

            return Isam2Slam(self.config, pose)
        return EkfSlam(self.config, pose)

    # ----- high rate: odometry + IMU -----------------------------------------------------------------
    def integrate(self, i: int, state: np.ndarray, accel_world: np.ndarray, dt_s: float, t_s: float) -> None:
        """Called every controller period with the true (12,) state of drone ``i``."""
        d = self.drones[i]
        rng = self.rngs[i]
        yaw = state[5]
        c, s = math.cos(yaw), math.sin(yaw)
        v = state[6:9]
        v_body = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], _yaw_rate(state)])
        odo = v_body + self.odometry_sigma * rng.standard_normal(3)
        d.odo_sum += odo * dt_s
        d.odo_time_s += dt_s
        # dead reckoning of the navigation solution
        cy, sy = math.cos(d.nav_pose[2]), math.sin(d.nav_pose[2])
        d.nav_pose = d.nav_pose + dt_s * np.array(
            [cy * odo[0] - sy * odo[1], sy * odo[0] + cy * odo[1], odo[2]]
        )
        d.nav_pose[2] = math.atan2(math.sin(d.nav_pose[2]), math.cos(d.nav_pose[2]))
        d.altitude_m = float(state[2] + BARO_SIGMA_M * rng.standard_normal())
        d.roll_pitch = state[3:5] + AHRS_SIGMA_RAD * rng.standard_normal(2)
        if d.imu.due(t_s):
            r = _rpy_to_matrix(state[3:6])
            sample = d.imu.measure(accel_world, r, state[9:12], rng, t_s)
            d.last_imu = (sample.accel, sample.gyro)

    # ----- low rate: SLAM ----------------------------------------------------------------------------
    def slam_update(self, i: int, true_pose: np.ndarray) -> int:
        """Predict with the step's odometry and fuse one landmark scan; return the number of detections."""
        d = self.drones[i]
        rng = self.rngs[i]
        if d.odo_time_s <= 0.0:
            return 0
        u = d.odo_sum / d.odo_time_s
        dt = d.odo_time_s
        d.odo_sum = np.zeros(3)
        d.odo_time_s = 0.0
        if d.slam is None:
            return 0
        d.slam.predict(u, dt)
        det = self.detector.detect(true_pose, rng)
        keep = self._line_of_sight(true_pose, det)
        ranges, bearings, ids = det.ranges[keep], det.bearings[keep], det.ids[keep]
        d.slam.update(ranges, bearings, ids if self.config.association == "known" else None)
        d.nav_pose = np.asarray(d.slam.pose, dtype=float).copy()
        return int(len(ranges))

    def _line_of_sight(self, pose: np.ndarray, det) -> np.ndarray:
        keep = np.ones(len(det.ranges), dtype=bool)
        for k, lid in enumerate(det.ids):
            if lid < 0:
                continue
            target = self.landmarks[lid]
            # a corner sits on its building's boundary: test against slightly shrunk footprints
            keep[k] = visible(pose[:2], target, self.footprints, -0.05)
        return keep

    # ----- what the drone believes ------------------------------------------------------------------
    def pose_estimate(self, i: int) -> np.ndarray:
        return self.drones[i].nav_pose.copy()

    def pose_std(self, i: int) -> np.ndarray:
        d = self.drones[i]
        if d.slam is None:
            return np.full(3, np.nan)
        return np.sqrt(np.maximum(np.diag(d.slam.pose_cov), 0.0))

    def map_estimate(self, i: int) -> np.ndarray:
        d = self.drones[i]
        return np.zeros((0, 2)) if d.slam is None else np.asarray(d.slam.landmarks).reshape(-1, 2)


def _yaw_rate(state: np.ndarray) -> float:
    """World yaw rate from body rates and roll/pitch (ZYX Euler kinematics)."""
    roll, pitch = state[3], state[4]
    q, r = state[10], state[11]
    cp = math.cos(pitch)
    if abs(cp) < 1e-6:
        return float(r)
    return float((math.sin(roll) * q + math.cos(roll) * r) / cp)


def _rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    cr, sr = math.cos(rpy[0]), math.sin(rpy[0])
    cp, sp = math.cos(rpy[1]), math.sin(rpy[1])
    cy, sy = math.cos(rpy[2]), math.sin(rpy[2])
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
