"""The small interface the env and the Drake wrapper need from a flight controller."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from swarm.agents.control.setpoint import Setpoint
from swarm.agents.control.state import ControllerState


class Controller(Protocol):
    """What the env and the Drake wrapper need from a flight controller."""

    rate_hz: float

    def initial_state(self, n: int) -> ControllerState: ...

    def step(
        self,
        cstate: ControllerState,
        states: np.ndarray,
        setpoint: Setpoint,
        *,
        mass_kg: np.ndarray | None = None,
    ) -> tuple[ControllerState, np.ndarray]:
        """One update: (N, 12) states (see :mod:`swarm.world.rigid_body`) -> new state, (N, 4) rad/s.

        ``mass_kg`` (N,): each drone's current total mass (airframe plus payload), default the airframe's.
        """
        ...
