"""The cascaded PID controller object of an airframe (:class:`CascadedPID`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm.agents.control.gains import ControlGains
from swarm.agents.control.law import step
from swarm.agents.control.params import ControlParams
from swarm.agents.control.setpoint import Setpoint
from swarm.agents.control.state import ControllerState
from swarm.errors import SwarmInputError
from swarm.world.airframe import Airframe


@dataclass(frozen=True)
class CascadedPID:
    """The cascaded PID controller of an airframe (a :class:`Controller`)."""

    gains: ControlGains
    params: ControlParams
    airframe_name: str = ""
    rate_hz: float = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate_hz", self.gains.rate_hz)

    @classmethod
    def for_airframe(cls, airframe: Airframe, gains: ControlGains | None = None) -> CascadedPID:
        return cls(
            gains or ControlGains.preset(airframe.name), ControlParams.from_airframe(airframe), airframe.name
        )

    def initial_state(self, n: int) -> ControllerState:
        return ControllerState.zeros(n)

    @property
    def airframe_mass_kg(self) -> float:
        """The empty airframe's mass (the default of ``mass_kg``)."""
        return self.params.mass_kg

    def mass_with_payload(self, payload_kg: np.ndarray | float, n: int | None = None) -> np.ndarray:
        """(N,) total masses for payloads (kg, scalar or (N,)), checked: finite and non-negative."""
        payload = np.asarray(payload_kg, dtype=float)
        if n is not None and payload.shape in ((), (1,), (n,)):
            payload = np.broadcast_to(payload, (n,))
        if (
            payload.ndim != 1
            or (n is not None and payload.shape != (n,))
            or not np.all(np.isfinite(payload))
            or np.any(payload < 0.0)
        ):
            raise SwarmInputError(
                "payload_kg",
                f"expected finite non-negative kg per drone, got {payload_kg!r}",
                "give (N,) kg >= 0",
            )
        return self.params.mass_kg + payload

    def step(
        self,
        cstate: ControllerState,
        states: np.ndarray,
        setpoint: Setpoint,
        *,
        mass_kg: np.ndarray | float | None = None,
        payload_kg: np.ndarray | float | None = None,
    ) -> tuple[ControllerState, np.ndarray]:
        """One update for N drones; give each drone's current ``mass_kg`` (total) or ``payload_kg`` (not both).

        Without either the hover feed-forward is the empty airframe's (a drone carrying cargo then sinks).
        """
        mass = self.resolve_mass(setpoint.n, mass_kg, payload_kg)
        return step(self.gains, self.params, cstate, np.asarray(states, dtype=float), setpoint, mass_kg=mass)

    def resolve_mass(self, n: int, mass_kg=None, payload_kg=None) -> np.ndarray | None:
        """The (N,) total masses :meth:`step` flies with (``None``: the empty airframe's), with its errors."""
        if mass_kg is not None and payload_kg is not None:
            raise SwarmInputError("mass_kg", "both mass_kg and payload_kg given", "give one of them")
        if payload_kg is not None:
            return np.ascontiguousarray(self.mass_with_payload(payload_kg, n), dtype=float)
        if mass_kg is None:
            return None
        mass = np.asarray(mass_kg, dtype=float)
        if mass.shape in ((), (1,)):
            mass = np.full(n, float(mass.reshape(-1)[0]))
        if mass.shape != (n,) or not np.all(np.isfinite(mass)) or np.any(mass <= 0.0):
            raise SwarmInputError(
                "mass_kg", f"expected finite positive kg per drone, got {mass_kg!r}", "give (N,) kg > 0"
            )
        return np.ascontiguousarray(mass)
