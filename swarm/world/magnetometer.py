"""A magnetometer heading for a fleet: true heading plus a small constant offset and white noise (batched).

The defaults are a PNI RM3100 (the compass of the Holybro/CubePilot GNSS masts): noise 15 nT at its default
cycle count of 200, read at about 50 Hz for three axes. Against a horizontal Earth field of 20 uT (mid
latitudes) that is ``atan(15 nT / 20 uT) = 0.043 deg`` of heading noise. What dominates a real compass heading
is what calibration leaves of the hard- and soft-iron distortion: a constant offset per drone, here drawn
once from N(0, 0.5 deg). Tilt compensation is assumed done (the reading is a heading, ``yaw`` of ZYX Euler).

The INS (:mod:`swarm.agents.estimation.ins`) carries the offset as a constant state, so its heading variance
never falls below what the calibration allows unless a visual heading (landmark bearings, SLAM yaw) is fused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.errors import SwarmInputError
from swarm.geometry import wrap_angle


@dataclass(frozen=True)
class MagnetometerConfig:
    """Magnetometer heading.

    Attributes:
        rate_hz: Sample rate.
        noise_t: Field noise per axis (tesla, RMS).
        horizontal_field_t: Horizontal component of the Earth's field at the site (tesla).
        offset_sigma_rad: Spread of the constant heading offset left by the hard/soft-iron calibration.
    """

    rate_hz: float = 50.0
    noise_t: float = 15e-9
    horizontal_field_t: float = 20e-6
    offset_sigma_rad: float = math.radians(0.5)

    def __post_init__(self) -> None:
        for name in ("rate_hz", "horizontal_field_t"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise SwarmInputError(f"magnetometer.{name}", f"must be positive, got {getattr(self, name)}")
        for name in ("noise_t", "offset_sigma_rad"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise SwarmInputError(
                    f"magnetometer.{name}", f"must be non-negative, got {getattr(self, name)}"
                )

    @property
    def heading_sigma_rad(self) -> float:
        """White heading noise per sample: the field noise over the horizontal field."""
        return math.atan2(self.noise_t, self.horizontal_field_t)

    @property
    def period_s(self) -> float:
        """Sample period."""
        return 1.0 / self.rate_hz


class Magnetometer:
    """``n`` magnetometers (one per drone); each keeps its calibration offset for the whole run.

    Args:
        config: The part.
        n: Number of drones.
        rng: Draws the offsets.
    """

    def __init__(self, config: MagnetometerConfig, n: int, rng: np.random.Generator) -> None:
        self.config = config
        self.offset_rad = config.offset_sigma_rad * rng.standard_normal(n)

    def measure(self, yaw_rad: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(n,) heading readings (rad, wrapped to [-pi, pi)) of the true ZYX yaw."""
        yaw = np.asarray(yaw_rad, dtype=float)
        h = yaw + self.offset_rad + self.config.heading_sigma_rad * rng.standard_normal(yaw.shape)
        return wrap_angle(h)
