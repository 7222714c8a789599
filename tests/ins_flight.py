"""A seeded synthetic flight for the INS tests and benchmark: an analytic climbing figure-eight per drone.

Each drone flies ``p(t) = [A sin(w t + phi), B sin(2 (w t + phi)), z0 + c t]`` with a yaw that swings
independently of the track; its attitude is the one a quadrotor needs (thrust along body z through the
required acceleration plus gravity, heading from the yaw), so the accelerometer reads ``[0, 0, |a + g|]``
and the body rates are ``vee(R^T dR/dt)`` (central difference of the analytic attitude, error ~1e-10 rad/s).
The sensors (``ImuArray``, ``Barometer``, ``Magnetometer``) then sample this truth with their noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm.agents.estimation import (
    InsConfig,
    ins_init,
    ins_predict,
    nees,
    update_baro_altitude,
    update_mag_heading,
    update_position,
)
from swarm.agents.estimation.ins import attitude_error, initial_covariance
from swarm.agents.estimation.rotations import (
    quat_exp,
    quat_log,
    quat_multiply,
    quat_to_rotation,
    rotation_to_quat,
    rotation_to_rpy,
    rpy_to_quat,
)
from swarm.world.barometer import Barometer, BarometerConfig
from swarm.world.magnetometer import Magnetometer, MagnetometerConfig
from swarm.world.sensors import GRAVITY_W, ImuArray, ImuConfig


def truth(t, phase: np.ndarray, yaw0: np.ndarray):
    """(p, v, a) (..., n, 3) and R (..., n, 3, 3) at times ``t`` (scalar or (T, 1)) for the drones' phases."""
    w, A, B, c = 2 * np.pi / 40.0, 20.0, 10.0, 0.05
    s = w * np.asarray(t, dtype=float) + phase
    zero = 0.0 * s
    p = np.stack([A * np.sin(s), B * np.sin(2 * s), 2.0 + c * (s - phase) / w], -1)
    v = np.stack([A * w * np.cos(s), 2 * B * w * np.cos(2 * s), c + zero], -1)
    a = np.stack([-A * w**2 * np.sin(s), -4 * B * w**2 * np.sin(2 * s), zero], -1)
    return p, v, a, attitude(a, yaw0 + 0.8 * np.sin(0.15 * (s - phase) / w + phase))


def attitude(a: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Quadrotor attitude: body z along ``a - g``, heading ``yaw`` (ZYX)."""
    zb = a - GRAVITY_W
    zb = zb / np.linalg.norm(zb, axis=-1, keepdims=True)
    xc = np.stack([np.cos(yaw), np.sin(yaw), 0 * yaw], -1)
    yb = np.cross(zb, xc)
    yb /= np.linalg.norm(yb, axis=-1, keepdims=True)
    xb = np.cross(yb, zb)
    return np.stack([xb, yb, zb], axis=-1)


def body_rates(t, phase, yaw0, h: float = 1e-5) -> np.ndarray:
    """(..., n, 3) body rates ``vee(R^T dR/dt)`` by a central difference of the analytic attitude."""
    t = np.asarray(t, dtype=float)
    Rm, R, Rp = (truth(t + d, phase, yaw0)[3] for d in (-h, 0.0, h))
    W = np.swapaxes(R, -1, -2) @ (Rp - Rm) / (2 * h)
    return 0.5 * np.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]], -1
    )


def imu_truth(times: np.ndarray, phase: np.ndarray, yaw0: np.ndarray):
    """Per IMU period ``[t_k, t_k+1]``: what an ideal IMU reporting period means gives, as ImuArray inputs.

    Returns ``(accel_world, R, omega)`` with ``omega = Log(R_k^T R_k+1) / dt`` (the exact delta angle),
    ``R`` the mid-period attitude and ``accel_world = (v_k+1 - v_k) / dt`` (the exact delta velocity), so
    ``specific_force(accel_world, R)`` is the delta velocity in the mid-period body frame.
    """
    _, V, _, R = truth(times, phase, yaw0)
    dt = float(times[1, 0] - times[0, 0])
    rel = np.swapaxes(R[:-1], -1, -2) @ R[1:]
    omega = quat_log(rotation_to_quat(rel)) / dt
    R_mid = R[:-1] @ quat_to_rotation(quat_exp(0.5 * omega * dt))
    return (V[1:] - V[:-1]) / dt, R_mid, omega


@dataclass
class FlightLog:
    t: list = field(default_factory=list)
    nees: list = field(default_factory=list)
    pos_err: list = field(default_factory=list)  # (n, 3) each
    vel_err: list = field(default_factory=list)
    att_err: list = field(default_factory=list)
    pos_std: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            k: np.array(getattr(self, k)) for k in ("t", "nees", "pos_err", "vel_err", "att_err", "pos_std")
        }


def fly(
    n: int = 12,
    duration_s: float = 60.0,
    *,
    seed: int = 0,
    imu_noise_scale: float = 1.0,
    fix_period_s: float | None = 1.0,
    fix_sigma_m: float = 0.2,
    imu_hz: float = 100.0,
    log_every: int = 10,
):
    """Fly ``n`` drones with INS + baro (25 Hz) + mag (10 Hz) + an optional planar position fix; log errors."""
    rng = np.random.default_rng(seed)
    r_imu, r_baro, r_mag, r_fix, r_init = rng.spawn(5)
    imu_part = ImuConfig(rate_hz=imu_hz)
    baro_cfg = BarometerConfig(rate_hz=25.0)
    mag_cfg = MagnetometerConfig(rate_hz=10.0)
    imu = ImuArray(imu_part.scaled(imu_noise_scale), n, r_imu)
    baro = Barometer(baro_cfg, n, r_baro)
    mag = Magnetometer(mag_cfg, n, r_mag)
    cfg = InsConfig.from_sensors(imu_part, imu_noise_scale=imu_noise_scale, baro=baro_cfg, mag=mag_cfg)
    phase = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    yaw0 = np.linspace(-2.5, 2.5, n)
    p0, v0, _, R0 = truth(0.0, phase, yaw0)
    rpy0 = rotation_to_rpy(R0)
    # the filter starts off the truth by a draw from its own prior
    P0 = initial_covariance(cfg, n)
    e = r_init.standard_normal((n, 9)) * np.sqrt(np.diagonal(P0, axis1=1, axis2=2)[:, :9])
    q_est = quat_multiply(quat_exp(-e[:, 6:9]), rpy_to_quat(rpy0))  # R_true = Exp(e) R_est
    rpy_est = rotation_to_rpy(quat_to_rotation(q_est))
    st = ins_init(p0 - e[:, :3], rpy_est[:, 2], cfg, velocity=v0 - e[:, 3:6], roll_pitch_rad=rpy_est[:, :2])
    dt = 1.0 / imu_hz
    steps = int(round(duration_s * imu_hz))
    baro_every = int(round(imu_hz / baro_cfg.rate_hz))
    mag_every = int(round(imu_hz / mag_cfg.rate_hz))
    fix_every = None if fix_period_s is None else int(round(fix_period_s * imu_hz))
    log = FlightLog()
    times = (np.arange(steps + 1) * dt)[:, None]
    P_all, V_all, _, R_all = truth(times, phase, yaw0)
    A_imu, R_imu, W_imu = imu_truth(times, phase, yaw0)
    RPY_all = rotation_to_rpy(R_all)
    for k in range(steps):
        acc_m, gyr_m = imu.measure(A_imu[k], R_imu[k], W_imu[k], r_imu)
        st = ins_predict(st, acc_m, gyr_m, dt, cfg)
        p, v, rpy = P_all[k + 1], V_all[k + 1], RPY_all[k + 1]
        if (k + 1) % baro_every == 0:
            st, _ = update_baro_altitude(st, baro.measure(p[:, 2], r_baro), baro_cfg.noise_sigma_m)
        if (k + 1) % mag_every == 0:
            st, _ = update_mag_heading(st, mag.measure(rpy[:, 2], r_mag), mag_cfg.heading_sigma_rad)
        if fix_every is not None and (k + 1) % fix_every == 0:
            z = p[:, :2] + fix_sigma_m * r_fix.standard_normal((n, 2))
            st, _ = update_position(st, z, fix_sigma_m**2 * np.eye(2))
        if (k + 1) % log_every == 0:
            log.t.append(times[k + 1, 0])
            log.nees.append(nees(st, p, v, rpy))
            log.pos_err.append(p - st.position_m)
            log.vel_err.append(v - st.velocity_m_s)
            log.att_err.append(attitude_error(st, rpy))
            log.pos_std.append(np.sqrt(np.diagonal(st.cov[:, :3, :3], axis1=1, axis2=2)))
    return st, log.arrays()


def summary(log: dict[str, np.ndarray]) -> dict[str, float]:
    """Fleet error figures of one flight log."""

    def rmse(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum(e**2, axis=-1))))

    t = log["t"]
    horiz = np.sqrt(np.mean(np.sum(log["pos_err"][..., :2] ** 2, axis=-1), axis=1))
    return {
        "nees_mean": float(np.mean(log["nees"])),
        "nees_drone_min": float(log["nees"].mean(axis=0).min()),
        "nees_drone_max": float(log["nees"].mean(axis=0).max()),
        "position_rmse_m": rmse(log["pos_err"]),
        "altitude_rmse_m": float(np.sqrt(np.mean(log["pos_err"][..., 2] ** 2))),
        "velocity_rmse_m_s": rmse(log["vel_err"]),
        "attitude_rmse_deg": float(np.degrees(rmse(log["att_err"]))),
        "roll_pitch_rmse_deg": float(np.degrees(rmse(log["att_err"][..., :2]))),
        "horizontal_rms_3s_m": float(horiz[(t > 2) & (t < 4)].mean()),
        "horizontal_rms_end_m": float(horiz[t > t[-1] - 2].mean()),
    }


if __name__ == "__main__":  # the figures quoted for the tests: PYTHONPATH=. python tests/ins_flight.py
    for name, kw in [
        ("baro + mag + 1 Hz fix", {"seed": 1}),
        ("imu_noise_scale 20", {"seed": 1, "imu_noise_scale": 20.0}),
        ("no position fix", {"seed": 2, "fix_period_s": None}),
    ]:
        _, flight = fly(n=8, duration_s=15.0, **kw)
        print(name, {k: round(v, 3) for k, v in summary(flight).items()})
