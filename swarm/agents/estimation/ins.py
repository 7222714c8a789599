"""An error-state Kalman filter INS for a whole fleet: strapdown IMU propagation and aiding updates, batched.

The construction is Sola's "Quaternion kinematics for the error-state Kalman filter" (2017), sections 5 and 7,
with the *global* (world-frame) attitude error, and the state set of PX4's EKF2 and ArduPilot's EKF3
(position, velocity, attitude, accelerometer and gyroscope biases) plus the two slowly varying sensor errors
the aiding sensors bring (barometer bias, magnetometer heading offset), so their time-correlated errors are
modelled rather than taken for white noise.

Frames and units: world ``W`` is z up (m); body ``B`` is FLU (x forward, y left, z up); the attitude is the
unit quaternion ``[w, x, y, z]`` of the rotation body -> world (Drake's order), ``v_W = R v_B``. The
accelerometer gives specific force in the body frame (``+g`` along body z at rest), the gyroscope body rates.

Nominal state (per drone): ``p`` (3), ``v`` (3), ``q`` (4), ``b_a`` (3), ``b_g`` (3), ``b_baro`` (1),
``b_mag`` (1). Error state (17): ``[dp, dv, dtheta, db_a, db_g, db_baro, db_mag]`` with
``R_true = Exp(dtheta) R`` (world-frame rotation error, so ``dtheta_z`` is the heading error when level).

Continuous error dynamics (white ``n``; Sola eq. 7.4 in its global-error form)::

    dp' = dv
    dv' = -[R (a_m - b_a)]x dtheta - R db_a - R n_a
    dtheta' = -R db_g - R n_g
    db_a' = n_ba,  db_g' = n_bg,  db_baro' = -db_baro / tau + n_b,  db_mag' = 0

discretised to first order, ``Phi = I + F dt`` (the full ``Phi P Phi^T`` is kept, ``dt^2`` term included),
``Q = diag(sigma_a^2 dt, sigma_g^2 dt, sigma_ba^2 dt, sigma_bg^2 dt, sigma_b^2 (1 - e^{-2 dt / tau}), 0)``
from the IMU's noise densities and bias random walks (each multiplied by ``imu_noise_scale``).

Every update is the Kalman update in Joseph form ``P = (I - K H) P (I - K H)^T + K R K^T`` followed by the
error injection and the reset ``G = blockdiag(I, I, I + [dtheta / 2]x, I, ...)`` (Sola 7.2). Every function
is pure: it returns a new :class:`InsState`; inactive drones (``active``/``valid`` False) are returned
unchanged. Each update also returns an :class:`Innovation` (normalised innovation squared for NIS tests).

Backends: every public function runs the compiled fleet kernels of
:mod:`~swarm.agents.estimation.ins_kernels` by default (``backend="numba"``: scalar loops over the drones, the
update on each drone's fused rows only, Cholesky solves); ``backend="numpy"`` runs the batched numpy bodies
below, the reference ``tests/test_ins_kernels.py`` holds the kernels to (1e-10).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields, replace

import numpy as np

from swarm.agents.estimation import ins_kernels as _k
from swarm.agents.estimation.rotations import (
    quat_conjugate,
    quat_exp,
    quat_log,
    quat_multiply,
    quat_normalize,
    quat_to_rotation,
    rotation_to_rpy,
    rpy_to_quat,
    skew,
)
from swarm.errors import SwarmInputError
from swarm.geometry import wrap_angle
from swarm.world.barometer import BarometerConfig
from swarm.world.magnetometer import MagnetometerConfig
from swarm.world.sensors import ImuConfig

#: Error-state layout.
POS = slice(0, 3)
VEL = slice(3, 6)
ATT = slice(6, 9)
ACC_BIAS = slice(9, 12)
GYRO_BIAS = slice(12, 15)
BARO_BIAS = 15
MAG_OFFSET = 16
DIM = 17


@dataclass(frozen=True)
class InsConfig:
    """Filter noise model and initial uncertainty (SI units).

    Build it from the sensor parts with :meth:`from_sensors` so the filter models what the sensors do.

    Attributes:
        accel_noise_density: Accelerometer white noise (m/s^2/sqrt(Hz)), before ``imu_noise_scale``.
        gyro_noise_density: Gyroscope white noise (rad/s/sqrt(Hz)), before ``imu_noise_scale``.
        accel_bias_random_walk: (m/s^3/sqrt(Hz)), before ``imu_noise_scale``.
        gyro_bias_random_walk: (rad/s^2/sqrt(Hz)), before ``imu_noise_scale``.
        accel_bias_sigma: Initial accelerometer bias uncertainty (m/s^2).
        gyro_bias_sigma: Initial gyroscope bias uncertainty (rad/s).
        imu_noise_scale: One multiplier on the four densities and walks above.
        baro_bias_sigma_m: Stationary spread of the barometer's Gauss-Markov bias.
        baro_bias_time_constant_s: Its correlation time.
        baro_initial_bias_sigma_m: Its spread at start.
        mag_offset_sigma_rad: Spread of the constant magnetometer heading offset.
        position_sigma_m: Initial position uncertainty.
        velocity_sigma_m_s: Initial velocity uncertainty.
        tilt_sigma_rad: Initial roll/pitch uncertainty.
        yaw_sigma_rad: Initial heading uncertainty.
        gravity_m_s2: Magnitude of gravity (world -z).
    """

    accel_noise_density: float = ImuConfig.accel_noise_density
    gyro_noise_density: float = ImuConfig.gyro_noise_density
    accel_bias_random_walk: float = ImuConfig.accel_bias_random_walk
    gyro_bias_random_walk: float = ImuConfig.gyro_bias_random_walk
    accel_bias_sigma: float = ImuConfig.accel_bias_sigma
    gyro_bias_sigma: float = ImuConfig.gyro_bias_sigma
    imu_noise_scale: float = 1.0
    baro_bias_sigma_m: float = BarometerConfig.bias_sigma_m
    baro_bias_time_constant_s: float = BarometerConfig.bias_time_constant_s
    baro_initial_bias_sigma_m: float = BarometerConfig.initial_bias_sigma_m
    mag_offset_sigma_rad: float = MagnetometerConfig.offset_sigma_rad
    position_sigma_m: float = 0.1
    velocity_sigma_m_s: float = 0.05
    tilt_sigma_rad: float = math.radians(1.0)
    yaw_sigma_rad: float = math.radians(2.0)
    gravity_m_s2: float = 9.80665

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0.0):
                raise SwarmInputError(f"ins.{f.name}", f"must be a finite non-negative number, got {v}")
        for name in ("baro_bias_time_constant_s", "gravity_m_s2"):
            if getattr(self, name) <= 0.0:
                raise SwarmInputError(f"ins.{name}", f"must be positive, got {getattr(self, name)}")

    @classmethod
    def from_sensors(
        cls,
        imu: ImuConfig,
        *,
        imu_noise_scale: float = 1.0,
        baro: BarometerConfig | None = None,
        mag: MagnetometerConfig | None = None,
        **initial: float,
    ) -> InsConfig:
        """The filter matched to these parts (unscaled ``imu``; the scale is applied here).

        Args:
            imu: The IMU part, *before* ``imu_noise_scale`` (the sensor model uses ``imu.scaled(scale)``).
            imu_noise_scale: The scenario's ``sensors.imu_noise_scale``.
            baro: The barometer (default part if None).
            mag: The magnetometer (default part if None).
            **initial: Overrides of the initial uncertainties (``position_sigma_m`` ...).
        """
        baro = BarometerConfig() if baro is None else baro
        mag = MagnetometerConfig() if mag is None else mag
        return cls(
            accel_noise_density=imu.accel_noise_density,
            gyro_noise_density=imu.gyro_noise_density,
            accel_bias_random_walk=imu.accel_bias_random_walk,
            gyro_bias_random_walk=imu.gyro_bias_random_walk,
            accel_bias_sigma=imu.accel_bias_sigma,
            gyro_bias_sigma=imu.gyro_bias_sigma,
            imu_noise_scale=imu_noise_scale,
            baro_bias_sigma_m=baro.bias_sigma_m,
            baro_bias_time_constant_s=baro.bias_time_constant_s,
            baro_initial_bias_sigma_m=baro.initial_bias_sigma_m,
            mag_offset_sigma_rad=mag.offset_sigma_rad,
            **initial,
        )


@dataclass(frozen=True)
class InsState:
    """Nominal state and error covariance of ``n`` drones (leading axis ``n`` everywhere).

    Attributes:
        position_m: (n, 3) world position.
        velocity_m_s: (n, 3) world velocity.
        quat_wxyz: (n, 4) attitude, body -> world.
        accel_bias_m_s2: (n, 3) accelerometer bias (body).
        gyro_bias_rad_s: (n, 3) gyroscope bias (body).
        baro_bias_m: (n,) barometer bias.
        mag_offset_rad: (n,) magnetometer heading offset.
        cov: (n, 17, 17) error-state covariance (layout: ``POS, VEL, ATT, ACC_BIAS, GYRO_BIAS, BARO_BIAS,
            MAG_OFFSET``).
    """

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    quat_wxyz: np.ndarray
    accel_bias_m_s2: np.ndarray
    gyro_bias_rad_s: np.ndarray
    baro_bias_m: np.ndarray
    mag_offset_rad: np.ndarray
    cov: np.ndarray

    @property
    def n(self) -> int:
        """Number of drones."""
        return len(self.position_m)

    def rotation(self) -> np.ndarray:
        """(n, 3, 3) body -> world rotation matrices."""
        return quat_to_rotation(self.quat_wxyz)

    def select(self, mask: np.ndarray, other: InsState) -> InsState:
        """Per drone: this state where ``mask``, else ``other``."""
        m = np.asarray(mask, dtype=bool)
        out = {}
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            out[f.name] = np.where(m.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
        return InsState(**out)


@dataclass(frozen=True)
class Innovation:
    """What one update saw, per drone.

    Attributes:
        residual: (n, m) measurement minus prediction (0 in rows not fused).
        nis: (n,) normalised innovation squared ``y^T S^-1 y`` over the fused rows (NaN: nothing fused).
        dof: (n,) number of fused rows.
        accepted: (n,) whether the drone's update was applied (False: inactive, nothing valid, or gated).
    """

    residual: np.ndarray
    nis: np.ndarray
    dof: np.ndarray
    accepted: np.ndarray


# ----- construction ---------------------------------------------------------------------------------------
def initial_covariance(config: InsConfig, n: int) -> np.ndarray:
    """(n, 17, 17) diagonal prior from the configuration's initial uncertainties."""
    c = config
    d = np.concatenate(
        [
            np.full(3, c.position_sigma_m**2),
            np.full(3, c.velocity_sigma_m_s**2),
            [c.tilt_sigma_rad**2, c.tilt_sigma_rad**2, c.yaw_sigma_rad**2],
            np.full(3, c.accel_bias_sigma**2),
            np.full(3, c.gyro_bias_sigma**2),
            [c.baro_initial_bias_sigma_m**2, c.mag_offset_sigma_rad**2],
        ]
    )
    return np.broadcast_to(np.diag(d), (n, DIM, DIM)).copy()


def ins_init(
    position_m: np.ndarray,
    yaw_rad: np.ndarray,
    config: InsConfig,
    velocity: np.ndarray | None = None,
    cov: np.ndarray | None = None,
    *,
    roll_pitch_rad: np.ndarray | None = None,
) -> InsState:
    """The filter of ``n`` drones at their start: given position and heading, level unless told, biases 0.

    Args:
        position_m: (n, 3) world position.
        yaw_rad: (n,) heading (ZYX yaw).
        config: Filter configuration (initial uncertainties).
        velocity: (n, 3) world velocity (default at rest).
        cov: (n, 17, 17) or (17, 17) prior covariance (default :func:`initial_covariance`).
        roll_pitch_rad: (n, 2) initial roll and pitch (default level).
    """
    p = np.array(position_m, dtype=float).reshape(-1, 3)
    n = len(p)
    yaw = np.broadcast_to(np.asarray(yaw_rad, dtype=float), (n,))
    rp = np.zeros((n, 2)) if roll_pitch_rad is None else np.asarray(roll_pitch_rad, float).reshape(n, 2)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(yaw)) and np.all(np.isfinite(rp))):
        raise SwarmInputError("ins_init", "position, yaw and roll/pitch must be finite")
    v = np.zeros((n, 3)) if velocity is None else np.array(velocity, dtype=float).reshape(n, 3)
    if cov is None:
        P = initial_covariance(config, n)
    else:
        P = np.broadcast_to(np.asarray(cov, dtype=float), (n, DIM, DIM)).copy()
    return InsState(
        position_m=p.copy(),
        velocity_m_s=v,
        quat_wxyz=quat_normalize(rpy_to_quat(np.column_stack([rp, yaw]))),
        accel_bias_m_s2=np.zeros((n, 3)),
        gyro_bias_rad_s=np.zeros((n, 3)),
        baro_bias_m=np.zeros(n),
        mag_offset_rad=np.zeros(n),
        cov=P,
    )


# ----- propagation -------------------------------------------------------------------------------------------
def _f_times(
    A: np.ndarray, B_vel: np.ndarray, R: np.ndarray, inv_tau: np.ndarray, scale: np.ndarray
) -> np.ndarray:
    """``(F @ A) * scale`` for the error-state Jacobian F, using its structure (four nonzero row blocks).

    ``B_vel`` is the (n, 3, 6) velocity row ``[-[R f]x, -R]`` acting on ``[dtheta, db_a]`` and ``R`` the
    rotation, both already multiplied by ``scale``; ``inv_tau`` (n, 1) is ``scale / tau``.
    """
    out = np.zeros_like(A)
    out[:, POS] = A[:, VEL] * scale
    out[:, VEL] = B_vel @ A[:, 6:12]
    out[:, ATT] = -R @ A[:, GYRO_BIAS]
    out[:, BARO_BIAS] = -inv_tau * A[:, BARO_BIAS]
    return out


_DIAG = np.arange(DIM)


@functools.lru_cache(maxsize=64)
def noise_rates(config: InsConfig) -> np.ndarray:
    """(17,) continuous noise intensities of the error state (per second), IMU terms scaled."""
    k = config.imu_noise_scale
    q = np.zeros(DIM)
    q[VEL] = (k * config.accel_noise_density) ** 2
    q[ATT] = (k * config.gyro_noise_density) ** 2
    q[ACC_BIAS] = (k * config.accel_bias_random_walk) ** 2
    q[GYRO_BIAS] = (k * config.gyro_bias_random_walk) ** 2
    q.setflags(write=False)
    return q


_BACKENDS = ("numba", "numpy")


def _backend(name: str) -> str:
    if name not in _BACKENDS:
        raise SwarmInputError("ins backend", f"must be one of {_BACKENDS}, got {name!r}")
    return name


def _f(x) -> np.ndarray:
    """``x`` as a C-contiguous, writable float64 array (one compiled signature per kernel)."""
    a = np.ascontiguousarray(x, dtype=np.float64)
    return a if a.flags.writeable else a.copy()


def _active(mask, n: int) -> np.ndarray:
    if mask is None:
        return np.ones(n, dtype=np.bool_)
    if (
        isinstance(mask, np.ndarray)
        and mask.dtype == np.bool_
        and mask.shape == (n,)
        and mask.flags.c_contiguous
    ):
        return mask if mask.flags.writeable else mask.copy()  # the kernels only read it
    m = np.ascontiguousarray(np.broadcast_to(np.asarray(mask, dtype=np.bool_), (n,)))
    return m if m.flags.writeable else m.copy()


def _state_arrays(state: InsState) -> tuple[np.ndarray, ...]:
    return (_f(state.position_m), _f(state.velocity_m_s), _f(state.quat_wxyz), _f(state.accel_bias_m_s2),
            _f(state.gyro_bias_rad_s), _f(state.baro_bias_m), _f(state.mag_offset_rad), _f(state.cov))  # fmt: skip


def _gate(gate_nis: float | None) -> float:
    return math.inf if gate_nis is None else float(gate_nis)


def _compiled_result(result) -> tuple[InsState, Innovation]:
    (pos, vel, quat, ba, bg, bb, bm, P), y, nis, dof, accepted = result
    new = InsState(position_m=pos, velocity_m_s=vel, quat_wxyz=quat, accel_bias_m_s2=ba, gyro_bias_rad_s=bg,
                   baro_bias_m=bb, mag_offset_rad=bm, cov=P)  # fmt: skip
    return new, Innovation(residual=y, nis=nis, dof=dof, accepted=accepted)


def ins_predict(
    state: InsState,
    accel_m_s2: np.ndarray,
    gyro_rad_s: np.ndarray,
    dt_s: float | np.ndarray,
    config: InsConfig,
    active: np.ndarray | None = None,
    *,
    backend: str = "numba",
) -> InsState:
    """Strapdown propagation over one IMU period and the covariance ``Phi P Phi^T + Q``.

    Args:
        state: The filter.
        accel_m_s2: (n, 3) accelerometer sample: specific force in the body frame.
        gyro_rad_s: (n, 3) gyroscope sample: body rates.
        dt_s: Time step (s), scalar or (n,): the IMU period. The sample is taken as the mean over the
            period (what an IMU's output filter or delta-angle/delta-velocity output gives); the attitude
            integrates it exactly, the velocity increment is rotated with the mid-period attitude.
        config: Noise model.
        active: (n,) bool; drones where False are returned unchanged (default all).
        backend: ``"numba"`` (compiled, :mod:`~swarm.agents.estimation.ins_kernels`) or ``"numpy"`` (the
            reference it is held to).
    """
    n = state.n
    if isinstance(dt_s, float | int) and math.isfinite(dt_s) and dt_s >= 0:
        dt = np.full(n, float(dt_s))
    else:
        dt = np.broadcast_to(np.asarray(dt_s, dtype=float), (n,))
        if np.any(~np.isfinite(dt)) or np.any(dt < 0):
            raise SwarmInputError("ins_predict.dt_s", "must be finite and non-negative")
    if _backend(backend) == "numba":
        pos, vel, quat, baro, P = _k.predict_fleet(
            _f(state.position_m), _f(state.velocity_m_s), _f(state.quat_wxyz), _f(state.accel_bias_m_s2),
            _f(state.gyro_bias_rad_s), _f(state.baro_bias_m), _f(state.cov), _f(accel_m_s2).reshape(n, 3),
            _f(gyro_rad_s).reshape(n, 3), _f(dt), float(config.gravity_m_s2),
            1.0 / config.baro_bias_time_constant_s, noise_rates(config), float(config.baro_bias_sigma_m**2),
            _active(active, n),
        )  # fmt: skip
        return replace(state, position_m=pos, velocity_m_s=vel, quat_wxyz=quat, baro_bias_m=baro, cov=P)
    f = np.asarray(accel_m_s2, dtype=float).reshape(n, 3) - state.accel_bias_m_s2
    w = np.asarray(gyro_rad_s, dtype=float).reshape(n, 3) - state.gyro_bias_rad_s
    d1 = dt[:, None]
    # the velocity increment is rotated with the mid-interval attitude (second order in the rotation)
    half = quat_exp(0.5 * w * d1)
    q_mid = quat_multiply(state.quat_wxyz, half)
    R = quat_to_rotation(q_mid)
    a_body_w = np.einsum("nij,nj->ni", R, f)
    acc_w = a_body_w + np.array([0.0, 0.0, -config.gravity_m_s2])
    pos = state.position_m + state.velocity_m_s * d1 + 0.5 * acc_w * d1**2
    vel = state.velocity_m_s + acc_w * d1
    quat = quat_normalize(quat_multiply(q_mid, half))  # Exp(w dt) = Exp(w dt / 2)^2
    inv_tau = 1.0 / config.baro_bias_time_constant_s
    phi_b = np.exp(-dt * inv_tau)
    baro = phi_b * state.baro_bias_m

    # Phi P Phi^T = P + M + M^T + F M^T dt with M = F P dt (F's blocks pre-scaled by dt: no full-size products)
    d3 = dt[:, None, None]
    B_dt = np.concatenate([-skew(a_body_w), -R], axis=2) * d3
    R_dt = R * d3
    tau_dt = dt[:, None] * inv_tau
    M = _f_times(state.cov, B_dt, R_dt, tau_dt, d3)
    Mt = np.ascontiguousarray(np.swapaxes(M, 1, 2))
    P = state.cov + M
    P += Mt  # P + M + M^T is symmetric to the last bit
    T = _f_times(Mt, B_dt, R_dt, tau_dt, d3)  # dt^2 F P F^T: symmetrised on its own (cheaper than all of P)
    T += np.swapaxes(T, 1, 2).copy()
    T *= 0.5
    P += T
    q_diag = noise_rates(config) * dt[:, None]  # white-noise and random-walk terms: density^2 dt
    q_diag[:, BARO_BIAS] = config.baro_bias_sigma_m**2 * (1.0 - phi_b**2)  # exact Gauss-Markov
    P[:, _DIAG, _DIAG] += q_diag
    new = replace(state, position_m=pos, velocity_m_s=vel, quat_wxyz=quat, baro_bias_m=baro, cov=P)
    if active is None:
        return new
    return new.select(active, state)


# ----- the update -------------------------------------------------------------------------------------------
def _inject(state: InsState, dx: np.ndarray, P: np.ndarray) -> InsState:
    """Add the error estimate to the nominal state and apply the reset Jacobian to ``P`` (modified in place)."""
    dth = dx[:, ATT]
    quat = quat_normalize(quat_multiply(quat_exp(dth), state.quat_wxyz))
    G = np.eye(3) + 0.5 * skew(dth)  # global-error reset (Sola eq. 7.30 with the sign of the global form)
    P[:, ATT, :] = G @ P[:, ATT, :]  # P is the caller's fresh array: updated in place
    P[:, :, ATT] = P[:, :, ATT] @ np.swapaxes(G, 1, 2)
    return InsState(
        position_m=state.position_m + dx[:, POS],
        velocity_m_s=state.velocity_m_s + dx[:, VEL],
        quat_wxyz=quat,
        accel_bias_m_s2=state.accel_bias_m_s2 + dx[:, ACC_BIAS],
        gyro_bias_rad_s=state.gyro_bias_rad_s + dx[:, GYRO_BIAS],
        baro_bias_m=state.baro_bias_m + dx[:, BARO_BIAS],
        mag_offset_rad=state.mag_offset_rad + dx[:, MAG_OFFSET],
        cov=0.5 * (P + np.swapaxes(P, 1, 2)),
    )


def _sym_inverse(S: np.ndarray) -> np.ndarray:
    """Inverse of a batch of small symmetric positive-definite matrices (closed form up to 3x3)."""
    m = S.shape[-1]
    if m == 1:
        return 1.0 / S
    if m == 2:
        a, b, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        det = a * d - b * b
        return np.stack([np.stack([d, -b], -1), np.stack([-b, a], -1)], -2) / det[:, None, None]
    if m == 3:
        c0, c1, c2 = S[:, :, 0], S[:, :, 1], S[:, :, 2]
        adj = np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], axis=1)
        det = np.einsum("ni,ni->n", c0, adj[:, 0])
        return adj / det[:, None, None]
    return np.linalg.inv(S)


def kalman_update(
    state: InsState,
    residual: np.ndarray,
    H: np.ndarray,
    R: np.ndarray,
    valid: np.ndarray,
    gate_nis: float | None = None,
    *,
    backend: str = "numba",
) -> tuple[InsState, Innovation]:
    """The generic batched update: ``m`` scalar rows per drone, rows masked by ``valid``.

    Args:
        state: The filter.
        residual: (n, m) measurement minus predicted measurement.
        H: (n, m, 17) measurement Jacobian w.r.t. the error state.
        R: (n, m, m) measurement noise covariance.
        valid: (n, m) bool, rows to fuse.
        gate_nis: If given, a drone whose NIS exceeds it fuses nothing this time (outlier rejection).
        backend: ``"numba"`` (compiled) or ``"numpy"`` (the reference).
    """
    valid = np.asarray(valid, dtype=bool)
    n, m = valid.shape
    if _backend(backend) == "numba":
        return _compiled_result(
            _k.kalman_fleet(
                *_state_arrays(state),
                _f(np.broadcast_to(residual, (n, m))),
                _f(np.broadcast_to(H, (n, m, DIM))),
                _f(np.broadcast_to(R, (n, m, m))),
                np.ascontiguousarray(valid),
                _gate(gate_nis),
            )  # fmt: skip
        )
    vm = valid.astype(float)
    y = np.where(valid, residual, 0.0)
    Hm = H * vm[:, :, None]
    pair = valid[:, :, None] & valid[:, None, :]
    Rm = np.where(pair, R, 0.0) + np.eye(m) * (1.0 - vm)[:, :, None]  # unused rows: unit noise, no coupling
    P = state.cov
    PHt = P @ np.swapaxes(Hm, 1, 2)
    S = Hm @ PHt + Rm
    S_inv = _sym_inverse(0.5 * (S + np.swapaxes(S, 1, 2)))
    Sinv_y = np.einsum("nij,nj->ni", S_inv, y)
    dof = valid.sum(axis=1)
    nis = np.where(dof > 0, np.einsum("nm,nm->n", y, Sinv_y), np.nan)
    accepted = dof > 0
    if gate_nis is not None:
        accepted &= ~(nis > gate_nis)
    K = (PHt @ S_inv) * accepted[:, None, None]  # (n, 17, m)
    dx = np.einsum("nij,nj->ni", K, y)
    IKH = np.eye(DIM) - K @ Hm
    P_new = IKH @ P @ np.swapaxes(IKH, 1, 2) + K @ Rm @ np.swapaxes(K, 1, 2)
    new = _inject(state, dx, P_new)
    if not accepted.all():
        new = new.select(accepted, state)
    return new, Innovation(residual=y, nis=nis, dof=dof, accepted=accepted)


def _mask(valid: np.ndarray | None, n: int, m: int | None = None) -> np.ndarray:
    if valid is None:
        return np.ones((n,) if m is None else (n, m), dtype=bool)
    v = np.asarray(valid, dtype=bool)
    return v if m is None else np.broadcast_to(v.reshape(n, -1), (n, m))


def _variance(value, n: int) -> np.ndarray:
    if isinstance(value, float | int) and math.isfinite(value) and value > 0:
        return np.full(n, float(value))
    v = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    if np.any(~np.isfinite(v)) or np.any(v <= 0):
        raise SwarmInputError("ins update noise", "sigma/variance must be positive and finite")
    return v


def _yaw_and_jacobian(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ZYX yaw of ``R`` and its (n, 3) derivative w.r.t. the global rotation error."""
    r0 = R[:, :, 0]
    h2 = np.maximum(r0[:, 0] ** 2 + r0[:, 1] ** 2, 1e-12)
    J = np.column_stack([-r0[:, 0] * r0[:, 2] / h2, -r0[:, 1] * r0[:, 2] / h2, np.ones(len(R))])
    return np.arctan2(r0[:, 1], r0[:, 0]), J


def update_baro_altitude(
    state: InsState,
    z_m: np.ndarray,
    sigma_m: float | np.ndarray,
    valid: np.ndarray | None = None,
    *,
    gate_nis: float | None = None,
    backend: str = "numba",
) -> tuple[InsState, Innovation]:
    """Fuse barometric altitudes ``z = p_z + b_baro + noise`` (m, world z up).

    Args:
        state: The filter.
        z_m: (n,) readings.
        sigma_m: White noise of one reading (the part's ``noise_sigma_m``), scalar or (n,).
        valid: (n,) drones with a reading.
        gate_nis: Optional chi-square gate (1 dof).
    """
    n = state.n
    z = np.asarray(z_m, dtype=float).reshape(n)
    R = _variance(sigma_m, n) ** 2
    if _backend(backend) == "numba":
        return _compiled_result(
            _k.baro_fleet(*_state_arrays(state), _f(z), _f(R), _active(valid, n), _gate(gate_nis))
        )
    H = np.zeros((n, 1, DIM))
    H[:, 0, 2] = 1.0
    H[:, 0, BARO_BIAS] = 1.0
    y = (z - state.position_m[:, 2] - state.baro_bias_m)[:, None]
    ok = _mask(valid, n) & np.isfinite(z)
    return kalman_update(state, np.nan_to_num(y), H, R[:, None, None], ok[:, None], gate_nis, backend="numpy")


def _heading_update(
    state, yaw_rad, var_rad2, offset: bool, valid, gate_nis, backend
) -> tuple[InsState, Innovation]:
    """Fuse ``z = yaw (+ b_mag when offset) + noise`` of variance ``var_rad2`` (the two heading aids)."""
    n = state.n
    z = np.asarray(yaw_rad, dtype=float).reshape(n)
    if _backend(backend) == "numba":
        return _compiled_result(
            _k.heading_fleet(
                *_state_arrays(state), _f(z), _f(var_rad2), bool(offset), _active(valid, n), _gate(gate_nis)
            )  # fmt: skip
        )
    yaw, J = _yaw_and_jacobian(state.rotation())
    H = np.zeros((n, 1, DIM))
    H[:, 0, ATT] = J
    if offset:
        H[:, 0, MAG_OFFSET] = 1.0
    y = wrap_angle(z - yaw - (state.mag_offset_rad if offset else 0.0))[:, None]
    ok = _mask(valid, n) & np.isfinite(z)
    return kalman_update(
        state, np.nan_to_num(y), H, var_rad2[:, None, None], ok[:, None], gate_nis, backend="numpy"
    )


def update_mag_heading(
    state: InsState,
    yaw_rad: np.ndarray,
    sigma_rad: float | np.ndarray,
    valid: np.ndarray | None = None,
    *,
    gate_nis: float | None = None,
    backend: str = "numba",
) -> tuple[InsState, Innovation]:
    """Fuse magnetometer headings ``z = yaw + b_mag + noise`` (rad; the offset state absorbs calibration)."""
    return _heading_update(state, yaw_rad, _variance(sigma_rad, state.n) ** 2, True, valid, gate_nis, backend)


def update_yaw(
    state: InsState,
    yaw_rad: np.ndarray,
    var_rad2: float | np.ndarray,
    valid: np.ndarray | None = None,
    *,
    gate_nis: float | None = None,
    backend: str = "numba",
) -> tuple[InsState, Innovation]:
    """Fuse an absolute heading without offset (e.g. the SLAM pose's yaw), variance ``var_rad2``."""
    return _heading_update(state, yaw_rad, _variance(var_rad2, state.n), False, valid, gate_nis, backend)


def update_position(
    state: InsState,
    pos_m: np.ndarray,
    cov_m2: np.ndarray,
    valid: np.ndarray | None = None,
    *,
    gate_nis: float | None = None,
    backend: str = "numba",
) -> tuple[InsState, Innovation]:
    """Fuse a position fix of the first ``k`` world axes (k = 2: the planar SLAM's x, y; k = 3: x, y, z).

    Args:
        state: The filter.
        pos_m: (n, k) measured position.
        cov_m2: (n, k, k) or (k, k) its covariance.
        valid: (n,) drones with a fix.
        gate_nis: Optional chi-square gate (k dof).
    """
    n = state.n
    z = np.asarray(pos_m, dtype=float).reshape(n, -1)
    k = z.shape[1]
    if k not in (2, 3):
        raise SwarmInputError("update_position.pos_m", f"must be (n, 2) or (n, 3), got {z.shape}")
    C = np.broadcast_to(np.asarray(cov_m2, dtype=float), (n, k, k))
    if _backend(backend) == "numba":
        return _compiled_result(
            _k.fix_fleet(*_state_arrays(state), _f(z), _f(C), 0, _active(valid, n), _gate(gate_nis))
        )
    H = np.zeros((n, k, DIM))
    H[:, np.arange(k), np.arange(k)] = 1.0
    y = z - state.position_m[:, :k]
    ok = _mask(valid, n) & np.all(np.isfinite(z), axis=1)
    return kalman_update(
        state, np.nan_to_num(y), H, C, np.repeat(ok[:, None], k, 1), gate_nis, backend="numpy"
    )


def update_velocity(
    state: InsState,
    vel_m_s: np.ndarray,
    cov_m2_s2: np.ndarray | float,
    valid: np.ndarray | None = None,
    *,
    gate_nis: float | None = None,
    backend: str = "numba",
) -> tuple[InsState, Innovation]:
    """Fuse a world-frame velocity (e.g. zero velocity while landed, contact sensing).

    Args:
        state: The filter.
        vel_m_s: (n, 3) measured velocity.
        cov_m2_s2: (n, 3, 3), (3, 3) or a scalar variance.
        valid: (n,) drones with a measurement.
        gate_nis: Optional chi-square gate (3 dof).
    """
    n = state.n
    z = np.asarray(vel_m_s, dtype=float).reshape(n, 3)
    C = np.asarray(cov_m2_s2, dtype=float)
    C = np.broadcast_to(C * np.eye(3) if C.ndim == 0 else C, (n, 3, 3))
    if _backend(backend) == "numba":
        return _compiled_result(
            _k.fix_fleet(*_state_arrays(state), _f(z), _f(C), 3, _active(valid, n), _gate(gate_nis))
        )
    H = np.zeros((n, 3, DIM))
    H[:, np.arange(3), 3 + np.arange(3)] = 1.0
    y = z - state.velocity_m_s
    ok = _mask(valid, n) & np.all(np.isfinite(z), axis=1)
    return kalman_update(
        state, np.nan_to_num(y), H, C, np.repeat(ok[:, None], 3, 1), gate_nis, backend="numpy"
    )


def env_step(
    nominal: InsState,
    cov_state: InsState,
    accel_m_s2: np.ndarray,
    gyro_rad_s: np.ndarray,
    dt_s: float,
    config: InsConfig,
    alive: np.ndarray,
    *,
    baro_m: np.ndarray,
    baro_sigma_m: float,
    mag_yaw_rad: np.ndarray,
    mag_sigma_rad: float,
    zero_velocity: np.ndarray,
    zero_velocity_var: float,
    backend: str = "numba",
) -> InsState:
    """The filter's once-per-env-step work before the camera, as the fleet runs it (PX4's EKF2 split).

    The nominal state comes from the strapdown at the IMU rate (``nominal``); the covariance (and the
    barometer bias) is propagated over the env step from ``cov_state``, the state of the last covariance step
    (its attitude and biases set the transition) with the step's mean IMU sample; then the barometer and
    magnetometer updates where ``alive`` and the zero-velocity update where ``zero_velocity``. The same as
    :func:`ins_predict`, :func:`update_baro_altitude`, :func:`update_mag_heading` and :func:`update_velocity`
    in turn (the ``"numpy"`` backend calls exactly those), in one compiled call.
    """
    if _backend(backend) == "numpy":
        prior = ins_predict(cov_state, accel_m_s2, gyro_rad_s, dt_s, config, active=alive, backend="numpy")
        st = replace(nominal, cov=prior.cov, baro_bias_m=prior.baro_bias_m)
        st, _ = update_baro_altitude(st, baro_m, baro_sigma_m, valid=alive, backend="numpy")
        st, _ = update_mag_heading(st, mag_yaw_rad, mag_sigma_rad, valid=alive, backend="numpy")
        if np.any(zero_velocity):
            st, _ = update_velocity(
                st, np.zeros((st.n, 3)), zero_velocity_var, valid=zero_velocity, backend="numpy"
            )
        return st
    n = nominal.n
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise SwarmInputError("env_step.dt_s", "must be finite and non-negative")
    pos, vel, quat, ba, bg, bb, bm, P = _k.env_step_fleet(
        _f(nominal.position_m), _f(nominal.velocity_m_s), _f(nominal.quat_wxyz), _f(nominal.accel_bias_m_s2),
        _f(nominal.gyro_bias_rad_s), _f(nominal.mag_offset_rad), _f(cov_state.quat_wxyz),
        _f(cov_state.accel_bias_m_s2), _f(cov_state.gyro_bias_rad_s), _f(cov_state.baro_bias_m), _f(cov_state.cov),
        _f(accel_m_s2).reshape(n, 3), _f(gyro_rad_s).reshape(n, 3), np.full(n, float(dt_s)),
        float(config.gravity_m_s2), 1.0 / config.baro_bias_time_constant_s, noise_rates(config),
        float(config.baro_bias_sigma_m**2), _active(alive, n), _f(baro_m).reshape(n),
        _variance(baro_sigma_m, n) ** 2, _f(mag_yaw_rad).reshape(n), _variance(mag_sigma_rad, n) ** 2,
        _active(zero_velocity, n), float(_variance(zero_velocity_var, 1)[0]),
    )  # fmt: skip
    return InsState(position_m=pos, velocity_m_s=vel, quat_wxyz=quat, accel_bias_m_s2=ba, gyro_bias_rad_s=bg,
                    baro_bias_m=bb, mag_offset_rad=bm, cov=P)  # fmt: skip


def landmark_model(
    state: InsState,
    landmarks_m: np.ndarray,
    mount_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    *,
    backend: str = "numba",
) -> tuple[np.ndarray, np.ndarray]:
    """Predicted ``[azimuth, elevation, range]`` (n, K, 3) of known points and its Jacobian (n, K, 3, 17).

    ``d_B = R^T (L - p) - m``; azimuth ``atan2(d_y, d_x)``, elevation ``atan2(d_z, |d_xy|)``, range ``|d_B|``;
    ``d d_B / d dp = -R^T`` and ``d d_B / d dtheta = R^T [L - p]x`` (global attitude error).
    """
    n = state.n
    L = np.asarray(landmarks_m, dtype=float).reshape(n, -1, 3)
    if _backend(backend) == "numba":
        return _k.landmark_model_fleet(_f(state.quat_wxyz), _f(state.position_m), _f(L), _f(mount_xyz_m))
    K = L.shape[1]
    R = state.rotation()
    w = L - state.position_m[:, None, :]  # (n, K, 3) world
    d = np.einsum("nji,nkj->nki", R, w) - np.asarray(mount_xyz_m, dtype=float)
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    rho2 = np.maximum(dx**2 + dy**2, 1e-12)
    rho = np.sqrt(rho2)
    r2 = rho2 + dz**2
    r = np.sqrt(r2)
    zero = np.zeros_like(dx)
    J = np.stack(
        [
            np.stack([-dy / rho2, dx / rho2, zero], -1),
            np.stack([-dx * dz / (r2 * rho), -dy * dz / (r2 * rho), rho / r2], -1),
            d / r[..., None],
        ],
        axis=2,
    )  # (n, K, 3 measurements, 3 components of d_B)
    Rt = np.swapaxes(R, 1, 2)
    H = np.zeros((n, K, 3, DIM))
    H[..., POS] = -J @ Rt[:, None]
    H[..., ATT] = J @ (Rt[:, None] @ skew(w))
    pred = np.stack([np.arctan2(dy, dx), np.arctan2(dz, rho), r], -1)
    return pred, H


def update_landmark_bearings(
    state: InsState,
    landmarks_m: np.ndarray,
    azimuth_rad: np.ndarray,
    elevation_rad: np.ndarray,
    sigma_rad: float,
    valid: np.ndarray,
    *,
    range_m: np.ndarray | None = None,
    range_sigma_m: np.ndarray | float | None = None,
    mount_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    gate_nis: float | None = None,
    backend: str = "numba",
) -> tuple[InsState, Innovation]:
    """Fuse camera bearings (and optionally ranges) to known 3-D points, ``K`` per drone at most.

    The measurement model is :func:`landmark_model` (bearings in the body frame from the camera centre
    ``mount_xyz_m``). Rows are ``[az_0, el_0, (r_0), az_1, ...]`` in the returned innovation.

    Args:
        state: The filter.
        landmarks_m: (n, K, 3) world positions of the observed landmarks (any value where not valid).
        azimuth_rad: (n, K) measured azimuths (body frame, CCW from x forward).
        elevation_rad: (n, K) measured elevations (up positive).
        sigma_rad: Bearing noise (both angles).
        valid: (n, K) observed entries.
        range_m: (n, K) measured ranges (camera centre to landmark, NaN: none); None: bearings only.
        range_sigma_m: Range noise, scalar or (n, K) (required with ``range_m``).
        mount_xyz_m: Camera centre in the body frame.
        gate_nis: Optional chi-square gate on the drone's whole scan.
        backend: ``"numba"`` (compiled) or ``"numpy"`` (the reference).
    """
    n = state.n
    L = np.asarray(landmarks_m, dtype=float).reshape(n, -1, 3)
    K = L.shape[1]
    if range_m is not None and range_sigma_m is None:
        raise SwarmInputError("update_landmark_bearings.range_sigma_m", "is required with range_m")
    if _backend(backend) == "numba":
        with_range = range_m is not None
        rng = _f(np.broadcast_to(range_m if with_range else 0.0, (n, K)))
        var_r = _f(
            np.broadcast_to(np.asarray(range_sigma_m if with_range else 1.0, dtype=float), (n, K)) ** 2
        )
        return _compiled_result(
            _k.landmark_fleet(
                *_state_arrays(state),
                _f(L),
                _f(np.reshape(azimuth_rad, (n, K))),
                _f(np.reshape(elevation_rad, (n, K))),
                rng,
                float(sigma_rad) ** 2,
                var_r,
                with_range,
                _f(mount_xyz_m),
                np.ascontiguousarray(np.reshape(valid, (n, K)), dtype=np.bool_),
                _gate(gate_nis),
            )  # fmt: skip
        )
    ok = np.asarray(valid, dtype=bool).reshape(n, K) & np.all(np.isfinite(L), axis=2)
    pred, H = landmark_model(state, np.nan_to_num(L), mount_xyz_m, backend="numpy")
    y = [
        wrap_angle(np.asarray(azimuth_rad, float).reshape(n, K) - pred[..., 0]),
        wrap_angle(np.asarray(elevation_rad, float).reshape(n, K) - pred[..., 1]),
    ]
    var = [np.broadcast_to(float(sigma_rad) ** 2, (n, K))] * 2
    rows = 2
    if range_m is not None:
        if range_sigma_m is None:
            raise SwarmInputError("update_landmark_bearings.range_sigma_m", "is required with range_m")
        y.append(np.asarray(range_m, float).reshape(n, K) - pred[..., 2])
        var.append(np.broadcast_to(np.asarray(range_sigma_m, dtype=float), (n, K)) ** 2)
        rows = 3
    y = np.stack(y, -1)
    ok_rows = ok[..., None] & np.isfinite(y) & (pred[..., 2:] > 1e-6)
    m = K * rows
    Rm = np.zeros((n, m, m))
    Rm[:, np.arange(m), np.arange(m)] = np.stack(var, -1).reshape(n, m)
    return kalman_update(
        state,
        np.nan_to_num(y.reshape(n, m)),
        H[:, :, :rows].reshape(n, m, DIM),
        Rm,
        ok_rows.reshape(n, m),
        gate_nis,
        backend="numpy",
    )


# ----- read-outs --------------------------------------------------------------------------------------------
def euler_rpy(state: InsState, *, backend: str = "numba") -> np.ndarray:
    """(n, 3) estimated ZYX roll, pitch, yaw (rad)."""
    if _backend(backend) == "numba":
        return _k.rpy_fleet(_f(state.quat_wxyz))
    return rotation_to_rpy(state.rotation())


def body_rates(gyro_rad_s: np.ndarray, state: InsState) -> np.ndarray:
    """(n, 3) bias-corrected gyro: the body rates the controller should fly on."""
    return np.asarray(gyro_rad_s, dtype=float) - state.gyro_bias_rad_s


def std(state: InsState) -> np.ndarray:
    """(n, 17) one-sigma of every error-state component (layout as ``InsState.cov``)."""
    return np.sqrt(np.maximum(np.diagonal(state.cov, axis1=1, axis2=2), 0.0))


def attitude_error(state: InsState, true_rpy: np.ndarray, *, backend: str = "numba") -> np.ndarray:
    """(n, 3) world-frame rotation error ``Log(R_true R_est^T)`` (rad), the filter's ``dtheta``."""
    if _backend(backend) == "numba":
        return _k.attitude_error_fleet(_f(state.quat_wxyz), _f(true_rpy).reshape(-1, 3))
    q_true = rpy_to_quat(np.asarray(true_rpy, dtype=float).reshape(-1, 3))
    return quat_log(quat_multiply(q_true, quat_conjugate(state.quat_wxyz)))


def nees(
    state: InsState,
    true_pos: np.ndarray,
    true_vel: np.ndarray,
    true_rpy: np.ndarray,
    *,
    backend: str = "numba",
) -> np.ndarray:
    """(n,) normalised estimation error squared over position, velocity and attitude, divided by its 9 dof.

    1.0 on average when the filter is consistent (its covariance matches its errors).
    """
    if _backend(backend) == "numba":
        return navigation_errors(state, true_pos, true_vel, true_rpy)[1]
    e = np.concatenate(
        [
            np.asarray(true_pos, dtype=float).reshape(-1, 3) - state.position_m,
            np.asarray(true_vel, dtype=float).reshape(-1, 3) - state.velocity_m_s,
            attitude_error(state, true_rpy, backend="numpy"),
        ],
        axis=1,
    )
    P9 = state.cov[:, :9, :9]
    return np.einsum("ni,ni->n", e, np.linalg.solve(P9, e[:, :, None])[:, :, 0]) / 9.0


def navigation_errors(
    state: InsState, true_pos: np.ndarray, true_vel: np.ndarray, true_rpy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One compiled pass: errors ``[p - p_true, v - v_true, attitude_error]`` (n, 9), :func:`nees` (n,) and
    the one sigma of position, velocity and attitude (n, 9) (what a flight log records per step)."""
    n = state.n
    return _k.nav_errors_fleet(
        _f(state.position_m), _f(state.velocity_m_s), _f(state.quat_wxyz), _f(state.cov),
        _f(true_pos).reshape(n, 3), _f(true_vel).reshape(n, 3), _f(true_rpy).reshape(n, 3),
    )  # fmt: skip
