"""A barometric altimeter for a fleet: altitude with white noise and a slowly drifting bias (seeded, batched).

The defaults are a TE Connectivity MS5611-01BA03 at its highest oversampling (OSR 4096): pressure resolution
0.012 mbar RMS, i.e. ``1.2 Pa / (rho g) = 0.10 m`` of altitude at sea level (``rho = 1.225 kg/m^3``), one
pressure conversion every 9.04 ms, so about 50 Hz with the interleaved temperature conversions. The altitude
is zeroed on the ground before take-off; after that its error drifts (self-heating, airflow over the port,
weather): a first-order Gauss-Markov bias of 0.3 m standard deviation and 300 s correlation time.

``altitude = z + bias + white``, with ``bias_{k+1} = phi bias_k + sigma_b sqrt(1 - phi^2) w``,
``phi = exp(-dt / tau)`` (the exact discretisation, so the statistics do not depend on the rate). The INS
(:mod:`swarm.agents.estimation.ins`) carries the same bias as a state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.errors import SwarmInputError


@dataclass(frozen=True)
class BarometerConfig:
    """Barometric altimeter.

    Attributes:
        rate_hz: Sample rate.
        noise_sigma_m: White altitude noise per sample.
        bias_sigma_m: Stationary standard deviation of the drifting bias.
        bias_time_constant_s: Correlation time of the bias.
        initial_bias_sigma_m: Spread of the bias at start (0: zeroed on the ground just before).
    """

    rate_hz: float = 50.0
    noise_sigma_m: float = 0.10
    bias_sigma_m: float = 0.3
    bias_time_constant_s: float = 300.0
    initial_bias_sigma_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("rate_hz", "bias_time_constant_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise SwarmInputError(f"barometer.{name}", f"must be positive, got {getattr(self, name)}")
        for name in ("noise_sigma_m", "bias_sigma_m", "initial_bias_sigma_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise SwarmInputError(f"barometer.{name}", f"must be non-negative, got {getattr(self, name)}")

    @property
    def period_s(self) -> float:
        """Sample period."""
        return 1.0 / self.rate_hz


class Barometer:
    """``n`` barometers (one per drone) sharing a configuration; the bias state lives here.

    Args:
        config: The part.
        n: Number of drones.
        rng: Draws the initial biases.
    """

    def __init__(self, config: BarometerConfig, n: int, rng: np.random.Generator) -> None:
        self.config = config
        self.bias_m = config.initial_bias_sigma_m * rng.standard_normal(n)

    def measure(
        self, altitude_m: np.ndarray, rng: np.random.Generator, dt_s: float | None = None
    ) -> np.ndarray:
        """(n,) altitude readings (m, world z up) of the true ``altitude_m``; then the bias steps by ``dt_s``.

        Args:
            altitude_m: (n,) true altitude.
            rng: Source of the noise.
            dt_s: Time to the next sample (default the sample period).
        """
        c = self.config
        z = np.asarray(altitude_m, dtype=float)
        out = z + self.bias_m + c.noise_sigma_m * rng.standard_normal(z.shape)
        phi = math.exp(-(c.period_s if dt_s is None else float(dt_s)) / c.bias_time_constant_s)
        self.bias_m = phi * self.bias_m + c.bias_sigma_m * math.sqrt(1.0 - phi * phi) * rng.standard_normal(
            self.bias_m.shape
        )
        return out
