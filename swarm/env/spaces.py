"""Observation and action spaces of the delivery env, built once per env with explicit dtypes (float32).

The action modes and their bounds are :mod:`swarm.env.actions` (one ``ActionMode`` object per mode).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from swarm.scenario import Scenario


def action_space(mode, scenario: Scenario) -> spaces.Box:
    """The Box of an :class:`~swarm.env.actions.ActionMode` (float32, built once per env)."""
    low, high = mode.bounds(scenario)
    return spaces.Box(np.asarray(low, np.float32), np.asarray(high, np.float32), dtype=np.float32)


@dataclass(frozen=True)
class ObservationLayout:
    """Where each part sits in the flat observation vector (float32).

    Slots for requests and neighbours are filled nearest first and zero-padded; their ``valid`` entries are 1
    for a filled slot.
    """

    items: tuple[str, ...]
    max_requests: int
    max_neighbors: int

    OWN = (
        "x_est_m", "y_est_m", "yaw_est_rad", "x_std_m", "y_std_m", "yaw_std_rad", "altitude_m",
        "vx_body_m_s", "vy_body_m_s", "vz_m_s", "roll_rad", "pitch_rad", "gyro_x", "gyro_y", "gyro_z",
        "accel_x", "accel_y", "accel_z", "state_of_charge", "load_fraction", "time_fraction",
        "station_dx_m", "station_dy_m", "landed",
    )  # fmt: skip
    REQUEST = ("dx_m", "dy_m", "deliver_kg", "pickup_kg", "servable", "valid")
    NEIGHBOR = ("dx_m", "dy_m", "dz_m", "vx_m_s", "vy_m_s", "valid")

    @property
    def size(self) -> int:
        return (
            len(self.OWN)
            + len(self.items)
            + self.max_requests * len(self.REQUEST)
            + self.max_neighbors * len(self.NEIGHBOR)
        )

    def names(self) -> list[str]:
        out = list(self.OWN) + [f"cargo_{k}" for k in self.items]
        out += [f"request{i}_{f}" for i in range(self.max_requests) for f in self.REQUEST]
        out += [f"neighbor{i}_{f}" for i in range(self.max_neighbors) for f in self.NEIGHBOR]
        return out


def observation_space(layout: ObservationLayout, camera_shape: tuple[int, int] | None) -> spaces.Space:
    vec = spaces.Box(-np.inf, np.inf, shape=(layout.size,), dtype=np.float32)
    if camera_shape is None:
        return vec
    h, w = camera_shape
    return spaces.Dict({"vector": vec, "image": spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8)})
