"""State estimation on each drone: the batched error-state Kalman filter INS and its rotation helpers.

Modules: :mod:`~swarm.agents.estimation.ins` (configuration, state, predict, updates, NEES),
:mod:`~swarm.agents.estimation.ins_kernels` (the same maths compiled with numba: what ``ins`` runs by default,
``backend="numpy"`` gives the reference), :mod:`~swarm.agents.estimation.strapdown` (the IMU-rate step) and
:mod:`~swarm.agents.estimation.rotations` (batched quaternions and SO(3)).

Wiring, per env (SI units; world z up, body FLU, quaternion body -> world ``[w, x, y, z]``)::

    imu_part = ImuConfig(rate_hz=rates.imu_hz)                     # BMI088 figures
    imu = ImuArray(imu_part.scaled(imu_noise_scale), n, rng)       # the sensor gets the scaled part
    cfg = InsConfig.from_sensors(imu_part, imu_noise_scale=imu_noise_scale, baro=baro_cfg, mag=mag_cfg)
    st = ins_init(start_xyz, start_yaw, cfg)
    # every IMU period (accel_world: true acceleration without gravity; R: true body -> world)
    acc, gyr = imu.measure(accel_world, R, omega_body, rng)
    st = ins_predict(st, acc, gyr, imu_part.period_s, cfg, active=alive)
    # at each aid's own rate, masked by valid (N,) bools
    st, _ = update_baro_altitude(st, baro.measure(z_true, rng), baro_cfg.noise_sigma_m, valid=alive)
    st, _ = update_mag_heading(st, mag.measure(yaw_true, rng), mag_cfg.heading_sigma_rad, valid=alive)
    st, _ = update_velocity(st, zeros, 0.02**2, valid=landed)      # zero velocity on contact
    st, _ = update_position(st, slam_xy, slam_cov_xy, valid=fix)   # and update_yaw for the SLAM heading
    # what the controller flies on
    st.position_m, st.velocity_m_s, euler_rpy(st), body_rates(gyr, st)
"""

from swarm.agents.estimation.ins import (
    DIM,
    Innovation,
    InsConfig,
    InsState,
    attitude_error,
    body_rates,
    env_step,
    euler_rpy,
    ins_init,
    ins_predict,
    kalman_update,
    landmark_model,
    navigation_errors,
    nees,
    std,
    update_baro_altitude,
    update_landmark_bearings,
    update_mag_heading,
    update_position,
    update_velocity,
    update_yaw,
)

__all__ = [
    "DIM",
    "Innovation",
    "InsConfig",
    "InsState",
    "attitude_error",
    "body_rates",
    "env_step",
    "euler_rpy",
    "ins_init",
    "ins_predict",
    "kalman_update",
    "landmark_model",
    "navigation_errors",
    "nees",
    "std",
    "update_baro_altitude",
    "update_landmark_bearings",
    "update_mag_heading",
    "update_position",
    "update_velocity",
    "update_yaw",
]
