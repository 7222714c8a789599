"""What each drone senses and believes: IMU, barometer, magnetometer, camera landmarks, the INS and the SLAM.

For the whole fleet at once (no per-drone Python loop except iSAM2 and JCBB, which are per drone by nature):

1. **IMU** (every control period, at ``rates.imu_hz``): specific force and body rates with noise, bias random
   walk and the scale ``sensors.imu_noise_scale`` (Bosch BMI088 figures, :class:`swarm.world.sensors.ImuConfig`).
2. **INS** (:mod:`swarm.agents.estimation`): an error-state Kalman filter with position, velocity, attitude,
   both IMU biases, the barometer bias and the magnetometer offset as states. As PX4's EKF2 does, the nominal
   state is propagated at the IMU rate by strapdown integration (the output the controller flies on) and the
   covariance and the corrections run once per env step (the step's mean specific force and rate set the
   covariance's transition).
3. **Aids**, once per env step: barometer altitude (MS5611), magnetometer heading (RM3100), zero velocity while
   the legs' contact switches report ground contact and the accelerometer is quiet, and the camera: the
   nearest detections' bearing, elevation and depth against the surveyed city landmarks.
4. **Camera landmarks** at ``rates.slam_hz``: building corners (ground and roof) and lamp posts projected into
   each drone's forward camera (``[camera]`` resolution and field of view, the mount of the rendered camera),
   occluded by the buildings, missed with ``miss_probability``, with Poisson clutter; their horizontal range and
   bearing (levelled with the drone's own attitude estimate) carry the scenario's noise.
5. **SLAM** (EKF-SLAM batched over the fleet, or iSAM2 per drone): predicted with the navigation solution's
   planar motion since its last update (the velocity estimate's covariance plus the scenario's odometry floor as
   the odometry noise), updated with the same camera detections. It builds the map and its own track beside the
   INS; its pose is not fed back (the SLAM's odometry is the INS's own motion: fusing it back double counts).

``sensors.landmarks = false`` switches the camera landmarks off: the drones fly on IMU, barometer and
magnetometer only, and their horizontal position drifts. All noise is drawn from the Generator passed in.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from swarm.agents.estimation import ins as nav
from swarm.agents.estimation.rotations import (
    rpy_to_quat,
)
from swarm.agents.estimation.strapdown import nav_feedback, strapdown_fleet
from swarm.agents.slam.batched import BatchedEkfSlam
from swarm.agents.slam.models import SlamConfig
from swarm.env import safety
from swarm.env.builder import ground_markers
from swarm.env.observations import NavView
from swarm.env.perception_kernels import (
    aid_step,
    aid_step_threads,
    camera_scan,
    contact_switches,
    landmark_passes,
    landmark_passes_threads,
    log_errors,
    nav_view_rows,
    nearest_detections,
    planar_odometry_cov,
    planar_pose,
    slam_odometry,
)
from swarm.jit import fleet_threads, max_threads
from swarm.world.barometer import Barometer, BarometerConfig
from swarm.world.camera import CameraConfig
from swarm.world.camera_landmarks import (
    Boxes,
    CameraLandmarkConfig,
    observe_landmarks,
    planar_scan,
    scene_landmarks,
)
from swarm.world.imu_kinematics import imu_kinematics
from swarm.world.magnetometer import Magnetometer, MagnetometerConfig
from swarm.world.plant import lowest_point_m, rpy_to_rotation
from swarm.world.sensors import ImuArray, ImuConfig
from swarm.world.state import STATE, FleetState


def _c(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (the kernels' one signature)."""
    return np.ascontiguousarray(a, dtype=float)


#: The INS fuses the nearest this many camera detections per frame (bearing, elevation, depth).
INS_LANDMARKS = 8
#: A frame whose normalised innovation exceeds this per row is rejected as a whole (mis-detection).
LANDMARK_GATE_NIS = 4.0
#: Zero-velocity aiding while landed (contact switches closed and the accelerometer quiet).
ZERO_VELOCITY_SIGMA_M_S = 0.02
#: At rest (zero-velocity aiding) the step's mean specific force is within this of gravity (m/s^2) ...
QUIET_FORCE_M_S2 = 0.3
#: ... and its mean rate under this (rad/s): not at take-off or touch-down.
QUIET_RATE_RAD_S = 0.05
#: A contact switch in each leg closes below this height of the legs above the ground.
CONTACT_HEIGHT_M = 0.01
#: A drone with its contact switches closed believes it has landed below this estimated speed (m/s): the
#: speed below which the safety rules call the truth landed.
LANDED_SPEED_M_S = safety.LANDED_SPEED_M_S


class FleetPerception:
    """Sensors and estimators of every drone of a world (see the module docstring).

    Args:
        world: The :class:`~swarm.env.builder.WorldModel`.
        start_states: (N, 12) true start states (the drones start at rest on known pads: the filters' origin).
        rng: Source of every sensor's noise.
        slam: ``"ekf"``, ``"isam2"`` or ``"none"`` (no SLAM: the INS alone).
        association: ``"known"``, ``"nn"`` or ``"jcbb"``.
        compiled: The camera frame and the batched EKF-SLAM in their compiled kernels (default) or in numpy
            (the reference paths; the same results to rounding).
        threads: numba's threads the fused calls' filter updates share the drones among (0: every one,
            :func:`swarm.jit.max_threads`; the same result for any count).

    With ``compiled``, the per-step work around the filters also runs fused (``fused``, True): the INS's aids
    (contact switches, rest, covariance, barometer, magnetometer, zero velocity, odometry noise) in one compiled
    call, the camera's scan with its clutter in one, its two INS passes in one, and the estimation log's sums in
    one, on the same noise draws in the same order. ``fused = False`` makes the same calls one by one (the
    reference ``tests/test_perception.py`` holds the fused calls bit for bit equal to).
    """

    def __init__(self, world, start_states: np.ndarray, rng: np.random.Generator, *, slam: str = "ekf",
                 association: str = "nn", compiled: bool = True, threads: int = 1) -> None:  # fmt: skip
        sc = world.scenario
        s = sc.sensors
        n = world.n
        self.n, self.world, self.slam_kind = n, world, slam
        self.rng, self.rng_cam, self.rng_aid = rng.spawn(3)
        self.imu_noise_scale = float(getattr(s, "imu_noise_scale", 1.0))
        self.landmarks_on = bool(getattr(s, "landmarks", True))
        self.imu_part = ImuConfig(rate_hz=sc.rates.imu_hz)
        self.imu = ImuArray(self.imu_part.scaled(self.imu_noise_scale), n, self.rng)
        self.baro_cfg, self.mag_cfg = BarometerConfig(), MagnetometerConfig()
        self.baro = Barometer(self.baro_cfg, n, self.rng)
        self.mag = Magnetometer(self.mag_cfg, n, self.rng)
        # the drones start at rest on known pads: a static alignment levels the attitude from the accelerometer
        # (tilt to the accelerometer bias over g) and the pad gives the position
        self.config = nav.InsConfig.from_sensors(
            self.imu_part, imu_noise_scale=self.imu_noise_scale, baro=self.baro_cfg, mag=self.mag_cfg,
            position_sigma_m=0.05, velocity_sigma_m_s=0.01,
            tilt_sigma_rad=max(self.imu_part.accel_bias_sigma / 9.80665, 1e-4),
        )  # fmt: skip
        st = np.asarray(start_states, dtype=float)
        ins0 = nav.ins_init(st[:, STATE.position].copy(), st[:, STATE.yaw].copy(), self.config)
        self.ins = dataclasses.replace(ins0, position_m=np.ascontiguousarray(ins0.position_m, dtype=float).copy(),
                                       velocity_m_s=np.ascontiguousarray(ins0.velocity_m_s, dtype=float).copy(),
                                       quat_wxyz=np.ascontiguousarray(ins0.quat_wxyz, dtype=float).copy())  # fmt: skip
        self.gyro = np.zeros((n, 3))
        self._q_prev = rpy_to_quat(st[:, STATE.rpy])
        self.accel = np.tile([0.0, 0.0, self.config.gravity_m_s2], (n, 1))
        self._imu_next_t = 0.0
        self._sum_f, self._sum_w, self._sum_t = np.zeros((n, 3)), np.zeros((n, 3)), 0.0
        self._cov_state = self.ins  # the state at the last covariance step (its biases set the transition)
        # camera landmarks and SLAM
        cam = sc.camera
        self.camera = CameraLandmarkConfig(
            camera=CameraConfig(width=cam.width_px, height=cam.height_px, fov_y_rad=math.radians(cam.fov_y_deg),
                                rate_hz=sc.rates.slam_hz, mount_xyz_m=(0.1, 0.0, -0.03),
                                mount_pitch_rad=math.radians(10.0)),
            max_range_m=s.detector_range_m, max_landmarks=32,
        )  # fmt: skip
        self.boxes = Boxes.from_buildings(sc.buildings)
        markers = np.array(ground_markers(sc), dtype=float).reshape(-1, 2)
        self.landmarks_3d = scene_landmarks(
            self.boxes, np.array([lm.position_m for lm in sc.landmarks]).reshape(-1, 2),
            markers_xyz=np.column_stack([markers, np.zeros(len(markers))]),
        )  # fmt: skip
        self.landmarks = world.landmarks  # planar (x, y) per planar id
        self.slam_config = SlamConfig(
            odometry_sigma=tuple(s.odometry_sigma), range_sigma_m=s.range_sigma_m,
            bearing_sigma_rad=math.radians(s.bearing_sigma_deg), association=association,
        )  # fmt: skip
        self.association = association
        self.compiled = bool(compiled)
        self.fused = self.compiled  # the per-step glue fused into a few compiled calls (False: call by call)
        self.threads = int(threads)
        # the fused filter updates run in this many blocks of drones (one: the serial kernels)
        self.chunks = max_threads() if self.threads == 0 else self.threads
        self.slam_period_s = 1.0 / sc.rates.slam_hz
        self._slam_next_t = self.slam_period_s
        self._slam_anchor = np.ascontiguousarray(st[:, [0, 1, 5]])  # INS pose at the previous SLAM update
        self._slam_odo_cov = np.zeros((n, 3, 3))
        self._odometry_floor_var = np.asarray(self.slam_config.odometry_sigma, dtype=float) ** 2
        self._slam_t = 0.0
        self.slams = None
        self.isams = None
        if slam == "ekf":
            self.slams = BatchedEkfSlam(
                self.slam_config,
                st[:, [0, 1, 5]],
                max_landmarks=max(8, len(self.landmarks) + 8),
                compiled=self.compiled,
            )
        elif slam == "isam2":
            from swarm.agents.slam.isam2 import Isam2Slam

            self.isams = [Isam2Slam(self.slam_config, p) for p in st[:, [0, 1, 5]]]
        self.legs_z_m = np.array([lowest_point_m(af) for af in world.airframes], dtype=float)
        # the building footprints as the contact kernel reads them (built on first use)
        self._landmarks_3d_c = np.ascontiguousarray(self.landmarks_3d, dtype=float).reshape(-1, 3)
        self.errors = EstimationLog(n)
        self._aid_constants = None  # the compiled aid step's noise model (built on first use)

    # ----- every control period ----------------------------------------------------------------------
    def integrate(
        self, states: np.ndarray, accel_world: np.ndarray, dt_s: float, t_s: float, alive: np.ndarray
    ) -> None:
        """IMU sample (when due) and the INS's strapdown step, from the true (N, 12) states and accelerations."""
        n = self.n
        f_true, w_true, q_new = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4))
        # the IMU outputs the period's mean (its delta-angle and delta-velocity): the rotation over the period
        # and the mean acceleration at the mid attitude
        imu_kinematics(self._q_prev, np.ascontiguousarray(states[:, STATE.rpy]), np.ascontiguousarray(accel_world),
                       float(dt_s), self.config.gravity_m_s2, f_true, w_true, q_new)  # fmt: skip
        self._q_prev = q_new
        if t_s + 1e-12 >= self._imu_next_t:
            self.accel, self.gyro = self.imu.measure_body(f_true, w_true, self.rng)
            self._imu_next_t = t_s + self.imu_part.period_s
        ins = self.ins
        strapdown_fleet(ins.position_m, ins.velocity_m_s, ins.quat_wxyz, ins.accel_bias_m_s2, ins.gyro_bias_rad_s,
                        self.accel, self.gyro, float(dt_s), self.config.gravity_m_s2, np.asarray(alive, dtype=bool))  # fmt: skip
        self._sum_f += self.accel * dt_s
        self._sum_w += self.gyro * dt_s
        self._sum_t += dt_s

    def begin_periods(self, times_s, dt_s: float) -> ImuPeriods:
        """What a compiled loop needs to run :meth:`integrate` for the periods ending at ``times_s``
        (:func:`swarm.env.fleet_loop.control_periods`): which period takes which IMU sample, those samples'
        normals drawn now from this perception's Generator (the order :meth:`integrate` draws them in), and
        the arrays the loop updates in place. The sample clock and the step's duration advance here."""
        slot = np.full(len(times_s), -1, dtype=np.int64)
        m = 0
        for k, t_s in enumerate(times_s):
            if t_s + 1e-12 >= self._imu_next_t:
                slot[k], m = m, m + 1
                self._imu_next_t = t_s + self.imu_part.period_s
            self._sum_t += dt_s
        imu = self.imu
        own = lambda a: np.array(a, dtype=float, order="C")  # noqa: E731 - a writable C array of its own
        imu.accel_bias, imu.gyro_bias = own(imu.accel_bias), own(imu.gyro_bias)
        self.accel, self.gyro, self._q_prev = own(self.accel), own(self.gyro), own(self._q_prev)
        return ImuPeriods(self._q_prev, slot, imu.draws(m, self.rng), imu.noise_scales(), imu.accel_bias,
                          imu.gyro_bias, self.accel, self.gyro, self._sum_f, self._sum_w)  # fmt: skip

    # ----- once per env step -------------------------------------------------------------------------
    def step_update(self, states: np.ndarray, alive: np.ndarray, t_s: float) -> None:
        """Covariance propagation over the step, then the aids (baro, mag, contact, SLAM fix)."""
        if self._sum_t <= 0.0:
            return
        if self.chunks > 1 and self.fused:  # the parallel kernels, on the env's count of numba's threads
            with fleet_threads(self.threads):
                return self._step_update(states, alive, t_s)
        return self._step_update(states, alive, t_s)

    def _step_update(self, states: np.ndarray, alive: np.ndarray, t_s: float) -> None:
        dt = self._sum_t
        self._sum_t = 0.0
        rng = self.rng_aid
        z_baro = self.baro.measure(states[:, STATE.z], rng, dt_s=dt)
        yaw_mag = self.mag.measure(states[:, STATE.yaw], rng)
        if self.fused:  # the same as below in one compiled call
            ins = self._aid_step_compiled(states, alive, dt, z_baro, yaw_mag)
        else:
            ins = self._aid_step(states, alive, dt, z_baro, yaw_mag)
        if t_s + 1e-9 >= self._slam_next_t:
            self._slam_next_t += self.slam_period_s
            ins = self._slam_step(states, ins, alive)
        self._cov_state = ins
        # the strapdown advances the nominal in place: give it arrays of its own
        self.ins = dataclasses.replace(ins, position_m=ins.position_m.copy(), velocity_m_s=ins.velocity_m_s.copy(),
                                       quat_wxyz=ins.quat_wxyz.copy())  # fmt: skip
        self.errors.record(states, ins, alive, fused=self.fused)

    def _aid_step_compiled(self, states, alive, dt: float, z_baro, yaw_mag):
        n, ins, cs, b = self.n, self.ins, self._cov_state, self.boxes.columns
        if self._aid_constants is None:  # per fleet: the filter's noise model as the kernel reads it
            cfg = self.config
            self._aid_constants = (
                1.0 / cfg.baro_bias_time_constant_s, nav.noise_rates(cfg), float(cfg.baro_bias_sigma_m**2),
                np.full(n, float(self.baro_cfg.noise_sigma_m)) ** 2, np.full(n, float(self.mag_cfg.heading_sigma_rad)) ** 2,
                float(ZERO_VELOCITY_SIGMA_M_S**2),
                float(((self.imu_noise_scale * cfg.gyro_noise_density) ** 2) * self.imu_part.rate_hz),
            )  # fmt: skip
        inv_tau, q_rates, baro_var, var_baro, var_mag, var_zupt, yaw_rate_var = self._aid_constants
        serial = self.chunks == 1  # no parallel kernel on one thread: numba's thread pool is not woken
        kernel, more = (aid_step, ()) if serial else (aid_step_threads, (self.chunks,))
        pos, vel, quat, ba, bg, bb, bm, cov = kernel(
            _c(states), self.legs_z_m, b.center, b.cos_yaw, b.sin_yaw, b.half, b.height, CONTACT_HEIGHT_M,
            self._sum_f, self._sum_w, float(dt), float(self.config.gravity_m_s2), QUIET_FORCE_M_S2, QUIET_RATE_RAD_S,
            *(_c(a) for a in (ins.position_m, ins.velocity_m_s, ins.quat_wxyz, ins.accel_bias_m_s2,
                              ins.gyro_bias_rad_s, ins.mag_offset_rad, cs.quat_wxyz, cs.accel_bias_m_s2,
                              cs.gyro_bias_rad_s, cs.baro_bias_m, cs.cov)),
            inv_tau, q_rates, baro_var, np.ascontiguousarray(alive, dtype=bool), _c(z_baro), var_baro, _c(yaw_mag),
            var_mag, var_zupt, yaw_rate_var, self._slam_odo_cov, *more,
        )  # fmt: skip
        self._slam_t += dt
        return nav.InsState(position_m=pos, velocity_m_s=vel, quat_wxyz=quat, accel_bias_m_s2=ba, gyro_bias_rad_s=bg,
                            baro_bias_m=bb, mag_offset_rad=bm, cov=cov)  # fmt: skip

    def _aid_step(self, states, alive, dt: float, z_baro, yaw_mag):
        """Zero velocity at rest, then :func:`nav.env_step` and the odometry's covariance (the reference)."""
        f_mean, w_mean = self._sum_f / dt, self._sum_w / dt
        self._sum_f[:], self._sum_w[:] = 0.0, 0.0
        contact = self.contact(states)
        # at rest: the specific force is gravity alone and the gyro is still (not at take-off or touch-down)
        quiet = (np.abs(np.linalg.norm(f_mean, axis=1) - self.config.gravity_m_s2) < QUIET_FORCE_M_S2) & (
            np.linalg.norm(w_mean, axis=1) < QUIET_RATE_RAD_S
        )
        rest = alive & contact & quiet
        # covariance over the step (from the last covariance step's state) on the strapdown's nominal, then
        # barometer, magnetometer and zero velocity while at rest: one compiled call
        ins = nav.env_step(
            self.ins, self._cov_state, f_mean, w_mean, dt, self.config, alive, baro_m=z_baro,
            baro_sigma_m=self.baro_cfg.noise_sigma_m, mag_yaw_rad=yaw_mag, mag_sigma_rad=self.mag_cfg.heading_sigma_rad,
            zero_velocity=rest, zero_velocity_var=ZERO_VELOCITY_SIGMA_M_S**2,
        )  # fmt: skip
        self._accumulate_odometry(ins, dt)
        return ins

    def contact(self, states: np.ndarray) -> np.ndarray:
        """(N,) the legs' contact switches: some leg tip within :data:`CONTACT_HEIGHT_M` of the ground or a roof."""
        b = self.boxes.columns
        out = np.empty(self.n, dtype=bool)
        contact_switches(
            np.ascontiguousarray(states, dtype=float),
            self.legs_z_m,
            b.center,
            b.cos_yaw,
            b.sin_yaw,
            b.half,
            b.height,
            CONTACT_HEIGHT_M,
            out,
        )
        return out

    def _accumulate_odometry(self, ins, dt: float) -> None:
        """The covariance of the INS's planar motion over the step, in the SLAM's body frame."""
        k = self.imu_noise_scale * self.config.gyro_noise_density
        planar_odometry_cov(
            ins.quat_wxyz, ins.cov, (k**2) * self.imu_part.rate_hz, float(dt), self._slam_odo_cov
        )
        self._slam_t += dt

    def _slam_step(self, states: np.ndarray, ins, alive: np.ndarray):
        if self._slam_t <= 0.0:
            return ins
        dt = self._slam_t
        # the SLAM's odometry: the navigation solution's planar motion since the last SLAM update, in the frame
        # of the heading it started from (visual-inertial odometry, as the field feeds a SLAM back end), with
        # the velocity estimate's uncertainty plus the scenario's odometry floor as its noise
        n, nom = self.n, self.ins
        u, u_cov = np.empty((n, 3)), np.empty((n, 3, 3))
        slam_odometry(_c(nom.position_m), _c(nom.quat_wxyz), self._slam_anchor, self._slam_odo_cov, float(dt),
                      self._odometry_floor_var, u, u_cov)  # fmt: skip
        self._slam_odo_cov[:], self._slam_t = 0.0, 0.0
        if self.slam_kind == "none":
            return ins
        frame, (r, b, valid, ids) = self.observe(states, ins)
        if frame is not None and self.fused:  # the same two passes as below, in one compiled call
            k = min(INS_LANDMARKS, frame.ids.shape[1])
            kernel, more = (
                (landmark_passes, ()) if self.chunks == 1 else (landmark_passes_threads, (self.chunks,))
            )
            pos, vel, quat, ba, bg, bb, bm, cov = kernel(
                frame.valid, frame.ids, frame.range_m, frame.azimuth_rad, frame.elevation_rad,
                np.asarray(alive, dtype=bool), self._landmarks_3d_c, k, self.camera.depth_sigma_at_1m_m,
                *(_c(a) for a in (ins.position_m, ins.velocity_m_s, ins.quat_wxyz, ins.accel_bias_m_s2,
                                  ins.gyro_bias_rad_s, ins.baro_bias_m, ins.mag_offset_rad, ins.cov)),
                float(self.camera.bearing_sigma_rad) ** 2, np.asarray(frame.mount_xyz_m, dtype=float),
                float(LANDMARK_GATE_NIS * 3 * k), *more,
            )  # fmt: skip
            ins = nav.InsState(position_m=pos, velocity_m_s=vel, quat_wxyz=quat, accel_bias_m_s2=ba,
                               gyro_bias_rad_s=bg, baro_bias_m=bb, mag_offset_rad=bm, cov=cov)  # fmt: skip
        elif frame is not None:  # the INS: camera bearings and depth to the surveyed city landmarks
            k = min(INS_LANDMARKS, frame.ids.shape[1])
            ok, pts, rng_m, az, el, sig_r = nearest_detections(
                frame.valid, frame.ids, frame.range_m, frame.azimuth_rad, frame.elevation_rad,
                np.asarray(alive, dtype=bool), self._landmarks_3d_c, k, self.camera.depth_sigma_at_1m_m,
            )  # fmt: skip
            # nearest first, then the rest: the second pass relinearises about the first's correction (an
            # iterated update; a drone back in view after an outage can be metres off)
            for cols in (slice(0, 1), slice(1, k)):
                m = np.zeros_like(ok)
                m[:, cols] = ok[:, cols]
                if not m.any():
                    continue
                ins, _ = nav.update_landmark_bearings(
                    ins, pts, az, el, self.camera.bearing_sigma_rad, m, range_m=rng_m, range_sigma_m=sig_r,
                    mount_xyz_m=frame.mount_xyz_m, gate_nis=LANDMARK_GATE_NIS * 3 * k,
                )  # fmt: skip
        # the SLAM (the paper's map and its own pose), on the same detections, predicted with the INS's motion
        if self.slams is not None and self.fused:  # the same, the prediction and association in one call
            self.slams.predict_update(u, dt, r, b, valid, ids if self.association == "known" else None, active=alive,
                                      u_cov=u_cov)  # fmt: skip
        elif self.slams is not None:
            self.slams.predict(u, dt, active=alive, u_cov=u_cov)
            self.slams.update(r, b, valid, ids if self.association == "known" else None, active=alive)
        elif self.isams is not None:
            for i, sl in enumerate(self.isams):
                if alive[i]:
                    sl.predict(u[i], dt)
                    v = valid[i]
                    sl.update(r[i, v], b[i, v], ids[i, v] if self.association == "known" else None)
        anchor = np.empty((self.n, 3))
        planar_pose(_c(ins.position_m), _c(ins.quat_wxyz), anchor)
        self._slam_anchor = anchor
        return ins

    def observe(self, states: np.ndarray, ins) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One camera frame per drone: planar (range, bearing, valid, planar id), padded (N, K)."""
        n, cfg, s = self.n, self.camera, self.world.scenario.sensors
        rng = self.rng_cam
        k_clutter = 4
        if not self.landmarks_on or len(self.landmarks_3d) == 0:
            z = np.zeros((n, 1))
            return None, (z, z, np.zeros((n, 1), dtype=bool), np.full((n, 1), -1))
        frame = observe_landmarks(cfg, self.landmarks_3d, self.boxes, states[:, STATE.position],
                                  rpy_to_rotation(states[:, STATE.rpy]), rng, compiled=self.compiled)  # fmt: skip
        K = frame.valid.shape[1]
        half_fov = math.atan(math.tan(cfg.camera.fov_y_rad / 2) * cfg.camera.width / cfg.camera.height)
        r, b = np.empty((n, K + k_clutter)), np.empty((n, K + k_clutter))
        valid, ids = np.empty((n, K + k_clutter), dtype=bool), np.full((n, K + k_clutter), -1, dtype=np.int64)
        if self.fused:  # the same draws, in the same order, and the same scan in one compiled call
            miss_u = rng.random(frame.valid.shape)
            counts = rng.poisson(s.clutter_rate, n)
            clutter_r = rng.uniform(1.0, cfg.max_range_m, (n, k_clutter))
            clutter_b = rng.uniform(-half_fov, half_fov, (n, k_clutter))
            seen = np.empty(frame.valid.shape, dtype=bool)
            camera_scan(frame.azimuth_rad, frame.elevation_rad, frame.range_m, frame.valid, frame.ids,
                        np.asarray(frame.mount_xyz_m, dtype=float), _c(ins.quat_wxyz), miss_u,
                        float(s.miss_probability), len(self.boxes), counts, clutter_r, clutter_b, r, b, valid, ids,
                        seen)  # fmt: skip
            return dataclasses.replace(frame, valid=seen), (r, b, valid, ids)
        missed = rng.random(frame.valid.shape) < s.miss_probability
        # one scan: the frame's detections (levelled with the drone's own attitude estimate; the camera's own
        # noise, pixels and depth, is in the frame already), then the clutter columns
        r[:, :K], b[:, :K], valid[:, :K], ids[:, :K] = planar_scan(
            frame, nav.euler_rpy(ins)[:, :2], missed, len(self.boxes), compiled=self.compiled
        )
        # clutter: Poisson false detections inside the horizontal field of view
        counts = np.minimum(rng.poisson(s.clutter_rate, n), k_clutter)
        valid[:, K:] = np.arange(k_clutter)[None, :] < counts[:, None]
        r[:, K:] = rng.uniform(1.0, cfg.max_range_m, (n, k_clutter))
        b[:, K:] = rng.uniform(-half_fov, half_fov, (n, k_clutter))
        frame = dataclasses.replace(frame, valid=frame.valid & ~missed)
        return frame, (r, b, valid, ids)

    # ----- what a drone believes ---------------------------------------------------------------------
    def feedback(self, states: np.ndarray) -> np.ndarray:
        """(N, 12) what the controller flies on: the INS's position, attitude, velocity; bias-corrected gyro."""
        ins = self.ins
        fb = np.empty((self.n, 12))
        nav_feedback(ins.position_m, ins.velocity_m_s, ins.quat_wxyz, self.gyro, ins.gyro_bias_rad_s, fb)
        return fb

    def position_estimate(self) -> np.ndarray:
        return self.ins.position_m.copy()

    def velocity_estimate(self) -> np.ndarray:
        return self.ins.velocity_m_s.copy()

    @property
    def nav_pose(self) -> np.ndarray:
        """(N, 3) estimated x, y, yaw."""
        out = np.empty((self.n, 3))
        planar_pose(_c(self.ins.position_m), _c(self.ins.quat_wxyz), out)
        return out

    def pose_std_all(self) -> np.ndarray:
        sd = nav.std(self.ins)
        return sd[:, [0, 1, 8]]

    def landed_estimate(self, states: np.ndarray) -> np.ndarray:
        """(N,) the drone believes it rests: contact switches closed and its velocity estimate small."""
        return self.contact(states) & (np.linalg.norm(self.ins.velocity_m_s, axis=1) < LANDED_SPEED_M_S)

    def nav_view(self, states: np.ndarray) -> NavView:
        """What each drone believes about itself (one compiled pass; the same as :attr:`nav_pose`,
        :meth:`pose_std_all` and :meth:`landed_estimate` give)."""
        n, ins = self.n, self.ins
        pose, std, vel, rp = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 2))
        alt, landed = np.empty(n), np.empty(n, dtype=bool)
        nav_view_rows(_c(ins.position_m), _c(ins.velocity_m_s), _c(ins.quat_wxyz), _c(ins.cov), self.contact(states),
                      LANDED_SPEED_M_S, pose, std, alt, vel, rp, landed)  # fmt: skip
        return NavView(pose, std, alt, vel, rp, self.gyro.copy(), self.accel.copy(), landed)

    def truth_view(self, states: np.ndarray) -> NavView:
        s = FleetState(states)
        return NavView(s.pose2d, self.pose_std_all(), s.z.copy(), s.velocity.copy(), s.roll_pitch.copy(),
                       self.gyro.copy(), self.accel.copy(), safety.landed(s))  # fmt: skip

    def slam_pose(self) -> np.ndarray:
        """(N, 3) the SLAM's own pose estimates (NaN without SLAM)."""
        if self.slams is not None:
            return self.slams.pose.copy()
        if self.isams is not None:
            return np.array([np.asarray(sl.pose, float) for sl in self.isams])
        return np.full((self.n, 3), np.nan)

    def map_estimate(self, i: int) -> np.ndarray:
        if self.slams is not None:
            return np.asarray(self.slams.landmarks(i)).reshape(-1, 2)
        if self.isams is not None:
            return np.asarray(self.isams[i].landmarks).reshape(-1, 2)
        return np.zeros((0, 2))


class ImuPeriods(NamedTuple):
    """The IMU and INS-sum arrays of :meth:`FleetPerception.begin_periods` (updated in place by the loop)."""

    q_prev: np.ndarray  # (N, 4) true attitude at the end of the previous period
    slot: np.ndarray  # (K,) the sample each period takes (-1: none, the last sample is held)
    draws: np.ndarray  # (M, 4, N, 3) standard normals of the M samples
    scales: np.ndarray  # (4,) ImuArray.noise_scales
    accel_bias: np.ndarray  # (N, 3)
    gyro_bias: np.ndarray  # (N, 3)
    accel: np.ndarray  # (N, 3) the latest accelerometer sample
    gyro: np.ndarray  # (N, 3) the latest gyroscope sample
    sum_f: np.ndarray  # (N, 3) the step's integral of the accelerometer samples
    sum_w: np.ndarray  # (N, 3) and of the gyroscope samples


class EstimationLog:
    """Estimate-against-truth errors over a flight (per env step, live drones): RMSEs and NEES."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.sq_pos, self.sq_vel, self.sq_att = np.zeros(n), np.zeros(n), np.zeros(n)
        self.nees_sum, self.count = np.zeros(n), np.zeros(n)
        self.series: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (errors (N, 9), 3-sigma (N, 9))

    def record(self, states: np.ndarray, ins, alive: np.ndarray, fused: bool = True) -> None:
        """Add one step's errors of the live drones (``fused``: the sums in one compiled call; else numpy)."""
        s = FleetState(states)
        if fused:
            err, sd3 = log_errors(_c(ins.position_m), _c(ins.velocity_m_s), _c(ins.quat_wxyz), _c(ins.cov),
                                  _c(s.position), _c(s.velocity), _c(s.rpy), np.ascontiguousarray(alive, dtype=bool),
                                  self.sq_pos, self.sq_vel, self.sq_att, self.nees_sum, self.count)  # fmt: skip
            self.series.append((err, sd3, alive.copy()))
            return
        err, nees, sd = nav.navigation_errors(ins, s.position, s.velocity, s.rpy)
        m = alive.astype(float)
        sq = np.einsum("nkj,nkj->nk", err.reshape(-1, 3, 3), err.reshape(-1, 3, 3))  # (N, 3): pos, vel, att
        self.sq_pos += m * sq[:, 0]
        self.sq_vel += m * sq[:, 1]
        self.sq_att += m * sq[:, 2]
        self.nees_sum += m * nees
        self.count += m
        self.series.append((err, 3.0 * sd, alive.copy()))

    def summary(self) -> dict:
        c = np.maximum(self.count, 1)
        per = {
            "position_rmse_m": np.sqrt(self.sq_pos / c),
            "velocity_rmse_m_s": np.sqrt(self.sq_vel / c),
            "attitude_rmse_deg": np.degrees(np.sqrt(self.sq_att / c)),
            "nees_mean": self.nees_sum / c,
        }
        return per


__all__ = ["EstimationLog", "FleetPerception", "ImuPeriods", "rpy_to_quat"]
