"""Pure, seeded sensor models the env calls on the plant's state: an IMU and a landmark detector.

Both are plain numpy over arrays (no Drake); all randomness comes from a ``numpy.random.Generator`` passed in.

* :class:`ImuModel`: accelerometer (specific force ``f_B = R_WB^T (a_W - g_W)``) and gyroscope (``omega_B``),
  each with white noise and a bias that follows a random walk, sampled at the IMU's own rate (defaults: a
  Bosch BMI088); :class:`ImuArray` is the same model batched over a fleet.
* :class:`LandmarkDetector`: range-bearing detections of world landmarks inside the field of view and range,
  with Gaussian noise, misses and Poisson clutter (false detections, id -1). This is what the SLAM consumes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from swarm.errors import SwarmInputError
from swarm.geometry import wrap_angle

GRAVITY_W = np.array([0.0, 0.0, -9.80665])


def _positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    ok = np.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise SwarmInputError(name, f"must be {'non-negative' if allow_zero else 'positive'}, got {value}")


#: Bosch BMI088 figures (data sheet BST-BMI088-DS001, typical values). The seed airframe's sources name no IMU;
#: this is the one on Pixhawk-class flight controllers (Pixhawk 4/6, Cube Orange): accelerometer output noise density 175 ug/sqrt(Hz), gyroscope
#: rate noise density 0.014 deg/s/sqrt(Hz), temperature coefficient of the offset (TCO) 0.2 mg/K
#: (accelerometer) and 0.015 deg/s/K (gyroscope).
BMI088_ACCEL_NOISE_DENSITY = 175e-6 * 9.80665  # m/s^2/sqrt(Hz)
BMI088_GYRO_NOISE_DENSITY = math.radians(0.014)  # rad/s/sqrt(Hz)
#: The data sheet gives no random-walk figure; the walks are sized so that over a 60 s warm-up of 1 K
#: their one-sigma equals the TCO: ``walk = TCO * 1 K / sqrt(60 s)``.
BMI088_ACCEL_BIAS_RANDOM_WALK = 0.2e-3 * 9.80665 / math.sqrt(60.0)  # m/s^3/sqrt(Hz), ~2.5e-4
BMI088_GYRO_BIAS_RANDOM_WALK = math.radians(0.015) / math.sqrt(60.0)  # rad/s^2/sqrt(Hz), ~3.4e-5


@dataclass(frozen=True)
class ImuConfig:
    """IMU noise parameters (continuous-time densities, as on a datasheet).

    The defaults are a Bosch BMI088 (see ``BMI088_*`` above); the initial biases are what is left after the
    usual calibration (accelerometer: 2 mg of the data sheet's 20 mg zero-g offset; gyroscope: 0.06 deg/s
    after the at-rest calibration at boot, of the raw 1 deg/s zero-rate offset).

    Attributes:
        rate_hz: Sample rate.
        accel_noise_density: Accelerometer white noise (m/s^2/sqrt(Hz)).
        gyro_noise_density: Gyroscope white noise (rad/s/sqrt(Hz)).
        accel_bias_random_walk: Accelerometer bias random walk (m/s^3/sqrt(Hz)).
        gyro_bias_random_walk: Gyroscope bias random walk (rad/s^2/sqrt(Hz)).
        accel_bias_sigma: Standard deviation of the initial accelerometer bias (m/s^2).
        gyro_bias_sigma: Standard deviation of the initial gyroscope bias (rad/s).
    """

    rate_hz: float = 200.0
    accel_noise_density: float = BMI088_ACCEL_NOISE_DENSITY
    gyro_noise_density: float = BMI088_GYRO_NOISE_DENSITY
    accel_bias_random_walk: float = BMI088_ACCEL_BIAS_RANDOM_WALK
    gyro_bias_random_walk: float = BMI088_GYRO_BIAS_RANDOM_WALK
    accel_bias_sigma: float = 0.02
    gyro_bias_sigma: float = 1.0e-3

    def __post_init__(self) -> None:
        _positive("imu.rate_hz", self.rate_hz)
        for name in (
            "accel_noise_density",
            "gyro_noise_density",
            "accel_bias_random_walk",
            "gyro_bias_random_walk",
            "accel_bias_sigma",
            "gyro_bias_sigma",
        ):
            _positive(f"imu.{name}", getattr(self, name), allow_zero=True)

    @property
    def period_s(self) -> float:
        """Sample period."""
        return 1.0 / self.rate_hz

    def scaled(self, noise_scale: float) -> ImuConfig:
        """This IMU with every noise density and bias random walk multiplied by ``noise_scale``.

        The initial bias spreads (a calibration residual, not a noise) are kept. This is the scenario's
        ``sensors.imu_noise_scale``.
        """
        _positive("sensors.imu_noise_scale", noise_scale, allow_zero=True)
        k = float(noise_scale)
        return replace(
            self,
            accel_noise_density=k * self.accel_noise_density,
            gyro_noise_density=k * self.gyro_noise_density,
            accel_bias_random_walk=k * self.accel_bias_random_walk,
            gyro_bias_random_walk=k * self.gyro_bias_random_walk,
        )


def specific_force(accel_world: np.ndarray, R_world_body: np.ndarray) -> np.ndarray:
    """Specific force in the body frame, ``R_WB^T (a_W - g_W)`` (what an ideal accelerometer reads)."""
    a = np.asarray(accel_world, dtype=float)
    R = np.asarray(R_world_body, dtype=float)
    return np.einsum("...ji,...j->...i", R, a - GRAVITY_W)


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading: ``accel`` (m/s^2, body) and ``gyro`` (rad/s, body) at time ``t`` (s)."""

    t: float
    accel: np.ndarray
    gyro: np.ndarray


class ImuModel:
    """A sampled IMU with white noise and random-walk biases.

    The discrete white-noise standard deviation is ``density * sqrt(rate_hz)``; per sample the biases take a
    random-walk step of ``random_walk * sqrt(period_s)``. :meth:`due` says whether a sample is due at ``t`` so
    the env can call the IMU at its own rate from a faster simulation loop.

    Args:
        config: Noise parameters.
        rng: Draws the initial biases.
    """

    def __init__(self, config: ImuConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.accel_bias = config.accel_bias_sigma * rng.standard_normal(3)
        self.gyro_bias = config.gyro_bias_sigma * rng.standard_normal(3)
        self.next_t = 0.0

    def due(self, t: float) -> bool:
        """True when a sample is due at simulation time ``t`` (s)."""
        return t + 1e-12 >= self.next_t

    def measure(
        self,
        accel_world: np.ndarray,
        R_world_body: np.ndarray,
        omega_body: np.ndarray,
        rng: np.random.Generator,
        t: float | None = None,
    ) -> ImuSample:
        """Take one sample from the true state; advances the biases by one period.

        Args:
            accel_world: Linear acceleration of the body in the world frame (m/s^2), gravity not included.
            R_world_body: 3x3 rotation of the body in the world.
            omega_body: Angular velocity in the body frame (rad/s).
            rng: Source of the noise.
            t: Sample time (s); default the next due time.
        """
        c = self.config
        t = self.next_t if t is None else float(t)
        f = specific_force(accel_world, R_world_body)
        w = np.asarray(omega_body, dtype=float).reshape(3)
        sq = np.sqrt(c.rate_hz)
        accel = f + self.accel_bias + c.accel_noise_density * sq * rng.standard_normal(3)
        gyro = w + self.gyro_bias + c.gyro_noise_density * sq * rng.standard_normal(3)
        sdt = np.sqrt(c.period_s)
        self.accel_bias = self.accel_bias + c.accel_bias_random_walk * sdt * rng.standard_normal(3)
        self.gyro_bias = self.gyro_bias + c.gyro_bias_random_walk * sdt * rng.standard_normal(3)
        self.next_t = t + c.period_s
        return ImuSample(t, accel, gyro)


class ImuArray:
    """:class:`ImuModel` for ``n`` drones at once: the same noise model, one Generator, (n, 3) arrays.

    Args:
        config: Noise parameters (shared by all drones).
        n: Number of IMUs.
        rng: Draws the initial biases.
    """

    def __init__(self, config: ImuConfig, n: int, rng: np.random.Generator) -> None:
        self.config = config
        self.accel_bias = config.accel_bias_sigma * rng.standard_normal((n, 3))
        self.gyro_bias = config.gyro_bias_sigma * rng.standard_normal((n, 3))

    def measure(
        self,
        accel_world: np.ndarray,
        R_world_body: np.ndarray,
        omega_body: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One sample per drone: ``(accel (n, 3) m/s^2, gyro (n, 3) rad/s)``, body frame; biases step once.

        Args:
            accel_world: (n, 3) linear acceleration in the world frame (gravity not included).
            R_world_body: (n, 3, 3) body -> world rotations.
            omega_body: (n, 3) body angular velocity (rad/s).
            rng: Source of the noise.
        """
        return self.measure_body(specific_force(accel_world, R_world_body), omega_body, rng)

    def measure_body(
        self, specific_force_body: np.ndarray, omega_body: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`measure` from the true specific force already in the body frame."""
        n = len(self.accel_bias)
        white_a, white_g, walk_a, walk_g = self.noise_scales()
        accel = np.asarray(specific_force_body, dtype=float) + self.accel_bias
        accel = accel + white_a * rng.standard_normal((n, 3))
        gyro = np.asarray(omega_body, dtype=float) + self.gyro_bias
        gyro = gyro + white_g * rng.standard_normal((n, 3))
        self.accel_bias = self.accel_bias + walk_a * rng.standard_normal((n, 3))
        self.gyro_bias = self.gyro_bias + walk_g * rng.standard_normal((n, 3))
        return accel, gyro

    def noise_scales(self) -> np.ndarray:
        """(4,) per-sample standard deviations: accelerometer and gyroscope white noise, then their bias steps."""
        c = self.config
        sq, sdt = np.sqrt(c.rate_hz), np.sqrt(c.period_s)
        return np.array([c.accel_noise_density * sq, c.gyro_noise_density * sq,
                         c.accel_bias_random_walk * sdt, c.gyro_bias_random_walk * sdt])  # fmt: skip

    def draws(self, samples: int, rng: np.random.Generator) -> np.ndarray:
        """(samples, 4, n, 3) the standard normals of the next ``samples`` :meth:`measure_body` calls, in the
        order those calls draw them (white accelerometer, white gyroscope, accelerometer bias step,
        gyroscope bias step): scaled by :meth:`noise_scales`, they give the same samples from the same
        Generator (a compiled loop applies them, :func:`swarm.world.imu_kinematics.imu_sample_drone`)."""
        return rng.standard_normal((int(samples), 4, len(self.accel_bias), 3))


@dataclass(frozen=True)
class LandmarkDetectorConfig:
    """Range-bearing landmark detector.

    Attributes:
        max_range_m: Farthest detection.
        min_range_m: Nearest detection.
        fov_rad: Full horizontal field of view, centred on the body x axis (``2 pi``: all around).
        range_sigma_m: Range noise.
        bearing_sigma_rad: Bearing noise.
        miss_prob: Probability that a visible landmark is not detected.
        clutter_rate: Mean number of false detections per scan (Poisson), uniform in the sensed region.
        rate_hz: Scan rate.
    """

    max_range_m: float = 15.0
    min_range_m: float = 0.5
    fov_rad: float = 2.0 * np.pi
    range_sigma_m: float = 0.1
    bearing_sigma_rad: float = 0.02
    miss_prob: float = 0.0
    clutter_rate: float = 0.0
    rate_hz: float = 10.0

    def __post_init__(self) -> None:
        _positive("detector.max_range_m", self.max_range_m)
        _positive("detector.min_range_m", self.min_range_m, allow_zero=True)
        if self.min_range_m >= self.max_range_m:
            raise SwarmInputError("detector.min_range_m", "must be below max_range_m")
        if not 0.0 < self.fov_rad <= 2.0 * np.pi:
            raise SwarmInputError("detector.fov_rad", f"must be in (0, 2 pi], got {self.fov_rad}")
        _positive("detector.range_sigma_m", self.range_sigma_m, allow_zero=True)
        _positive("detector.bearing_sigma_rad", self.bearing_sigma_rad, allow_zero=True)
        if not 0.0 <= self.miss_prob < 1.0:
            raise SwarmInputError("detector.miss_prob", f"must be in [0, 1), got {self.miss_prob}")
        _positive("detector.clutter_rate", self.clutter_rate, allow_zero=True)
        _positive("detector.rate_hz", self.rate_hz)


@dataclass(frozen=True)
class Detections:
    """One scan: ``ranges`` (m), ``bearings`` (rad, body frame, CCW) and true ``ids`` (-1: clutter)."""

    ranges: np.ndarray
    bearings: np.ndarray
    ids: np.ndarray

    def __len__(self) -> int:
        return len(self.ranges)


def visible(
    pose: np.ndarray, landmarks: np.ndarray, config: LandmarkDetectorConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise-free ``(ids, ranges, bearings)`` of the landmarks inside the field of view and range."""
    lm = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    d = lm - np.asarray(pose[:2], dtype=float)
    r = np.hypot(d[:, 0], d[:, 1])
    b = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[2])
    ok = (r >= config.min_range_m) & (r <= config.max_range_m) & (np.abs(b) <= 0.5 * config.fov_rad)
    ids = np.flatnonzero(ok)
    return ids, r[ok], b[ok]


class LandmarkDetector:
    """Detects world landmarks from a planar pose ``[x, y, yaw]``.

    Args:
        config: Detector parameters.
        landmarks: ``(N, 2)`` world positions; the row index is the landmark id.
    """

    def __init__(self, config: LandmarkDetectorConfig, landmarks: np.ndarray) -> None:
        lm = np.asarray(landmarks, dtype=float)
        if lm.ndim != 2 or lm.shape[1] != 2 or not np.all(np.isfinite(lm)):
            raise SwarmInputError("landmarks", f"must be a finite (N, 2) array, got shape {lm.shape}")
        self.config = config
        self.landmarks = lm

    def detect(self, pose: np.ndarray, rng: np.random.Generator) -> Detections:
        """One scan from ``pose``: visible landmarks (minus misses) with noise, plus clutter, shuffled."""
        c = self.config
        ids, r, b = visible(np.asarray(pose, dtype=float), self.landmarks, c)
        keep = rng.random(len(ids)) >= c.miss_prob
        ids, r, b = ids[keep], r[keep], b[keep]
        r = r + c.range_sigma_m * rng.standard_normal(len(r))
        b = b + c.bearing_sigma_rad * rng.standard_normal(len(b))
        n_clutter = int(rng.poisson(c.clutter_rate)) if c.clutter_rate > 0 else 0
        # Clutter uniform over the sensed annulus sector (area-uniform in range).
        u = rng.random(n_clutter)
        rc = np.sqrt(c.min_range_m**2 + u * (c.max_range_m**2 - c.min_range_m**2))
        bc = (rng.random(n_clutter) - 0.5) * c.fov_rad
        ranges = np.concatenate([r, rc])
        bearings = wrap_angle(np.concatenate([b, bc]))
        all_ids = np.concatenate([ids, np.full(n_clutter, -1)]).astype(int)
        order = rng.permutation(len(ranges))
        ranges = np.maximum(ranges[order], 0.0)
        return Detections(ranges, bearings[order], all_ids[order])
