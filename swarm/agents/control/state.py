"""Internal state of N controllers (:class:`ControllerState`) and its flat vector layout."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.agents.control.setpoint import Setpoint

#: Layout of one drone's controller state in the flat vector of :meth:`ControllerState.to_vector`.
CONTROLLER_STATE_SIZE = 4 + 4 + 4 + 1 + 1 + 4 + 3


@dataclass(frozen=True)
class ControllerState:
    """Internal state of N controllers.

    Attributes:
        integrator: (N, 4) integrals of the altitude, roll, pitch, yaw errors (clamped).
        filtered: (N, 4) first-order filtered measurements of z, roll, pitch, yaw (derivative filter states).
        reference: (N, 4) moving reference x, y, z, yaw (velocity mode integrates it; other modes track the
            current setpoint).
        mode: (N,) the mode of the previous update (a change re-seeds the reference).
        initialised: (N,) False until the first update seeds the filters with the measurement.
        reference_velocity: (N, 4) the shaped reference's velocity (world x, y, z; yaw rate) when
            :class:`FeedForward` is enabled; ``None`` reads as zeros.
        reference_accel: (N, 3) the shaped reference's acceleration (world); ``None`` reads as zeros.
    """

    integrator: np.ndarray
    filtered: np.ndarray
    reference: np.ndarray
    mode: np.ndarray
    initialised: np.ndarray
    reference_velocity: np.ndarray | None = None
    reference_accel: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = int(np.shape(self.mode)[0])
        if self.reference_velocity is None:
            object.__setattr__(self, "reference_velocity", np.zeros((n, 4)))
        if self.reference_accel is None:
            object.__setattr__(self, "reference_accel", np.zeros((n, 3)))

    @classmethod
    def zeros(cls, n: int) -> ControllerState:
        return cls(
            np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)), np.full(n, -1), np.zeros(n, dtype=bool)
        )

    @classmethod
    def settled(cls, integrator: np.ndarray, filtered: np.ndarray, sp: Setpoint) -> ControllerState:
        """A controller that has been tracking the (constant) setpoint ``sp``: reference at the setpoint, at rest
        (the state the continuous-time equivalent and the linearisations assume)."""
        n = sp.n
        ref = np.concatenate(
            [np.asarray(sp.position_m, dtype=float), np.asarray(sp.yaw_rad)[:, None]], axis=1
        )
        return cls(integrator, filtered, ref, np.asarray(sp.mode).copy(), np.ones(n, dtype=bool))

    @property
    def n(self) -> int:
        return int(np.shape(self.mode)[0])

    def to_vector(self) -> np.ndarray:
        cols = [
            self.integrator,
            self.filtered,
            self.reference,
            self.mode[:, None],
            self.initialised[:, None],
            self.reference_velocity,
            self.reference_accel,
        ]
        return np.concatenate([np.asarray(c, dtype=float) for c in cols], axis=1).reshape(-1)

    @classmethod
    def from_vector(cls, vector: np.ndarray, n: int) -> ControllerState:
        rows = np.asarray(vector, dtype=float).reshape(n, CONTROLLER_STATE_SIZE)
        return cls(
            rows[:, 0:4].copy(),
            rows[:, 4:8].copy(),
            rows[:, 8:12].copy(),
            np.rint(rows[:, 12]).astype(int),
            rows[:, 13] > 0.5,
            rows[:, 14:18].copy(),
            rows[:, 18:21].copy(),
        )
