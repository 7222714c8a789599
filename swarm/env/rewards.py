"""The PEAS performance measure as a reward: "reach the destination quickly and correctly" (paper Table 1).

Per agent and step::

    r = w_delivery * deliveries + w_pickup * pickups - w_time * dt - w_energy * energy_kJ
        - w_crash * crashed - w_collision * collided - w_empty * battery_emptied
        + w_progress * progress_m

``progress_m`` (optional shaping, weight 0 by default) is how many metres the drone came horizontally closer to
its goal during the step (the nearest open request it can serve, else the nearest station). With ``team > 0``
every agent also receives ``team`` times the team's delivery and pickup terms (the paper's future performance
measure: collaboration among quadrotors as a swarm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (defaults: a delivery is worth 100 s of flying)."""

    delivery: float = 10.0
    pickup: float = 10.0
    time_per_s: float = 0.1
    energy_per_kj: float = 0.02
    crash: float = 50.0
    collision: float = 50.0
    battery_empty: float = 50.0
    progress_per_m: float = 0.0  # optional shaping: metres closer to the current goal
    team: float = 0.0


def step_rewards(
    weights: RewardWeights,
    dt_s: float,
    deliveries: np.ndarray,
    pickups: np.ndarray,
    energy_j: np.ndarray,
    crashed: np.ndarray,
    collided: np.ndarray,
    emptied: np.ndarray,
    progress_m: np.ndarray | None = None,
) -> np.ndarray:
    """Vectorised over agents; every argument but ``weights`` and ``dt_s`` is an (N,) array."""
    r = (
        weights.delivery * deliveries
        + weights.pickup * pickups
        - weights.time_per_s * dt_s
        - weights.energy_per_kj * energy_j / 1000.0
        - weights.crash * crashed
        - weights.collision * collided
        - weights.battery_empty * emptied
    )
    if progress_m is not None and weights.progress_per_m:
        r = r + weights.progress_per_m * progress_m
    if weights.team:
        r = r + weights.team * float(np.sum(weights.delivery * deliveries + weights.pickup * pickups))
    return r.astype(np.float64)
