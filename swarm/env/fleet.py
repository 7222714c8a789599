"""The fleet's book-keeping outside the physics, as arrays over drones (cargo, battery, events, life)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.env import cargo as cg


@dataclass
class FleetStatus:
    """Per-drone status, arrays of the fleet size (cargo as one ``{item: count}`` dict per drone).

    Attributes:
        cargo: Items aboard, per drone.
        cargo_counts: (N, I) the same as counts in the world's item order.
        cargo_kg: (N,) their weight (kept in step with ``cargo``).
        capacity_kg: (N,) payload capacity.
        soc: (N,) battery state of charge 0..1.
        energy_j: (N,) electrical energy used.
        alive: (N,) still flying the mission (not crashed, collided or emptied on the ground).
        reason: Why a drone's episode ended ("" while it runs).
        deliveries, pickups: (N,) requests served.
        at_station: (N,) index of the station a drone is at (-1: none).
        loading_order: What each drone loads at its next station stop (``None``: the greedy default).
        battery_empty: (N,) the battery ran empty.
        rotor_failed: (N,) a rotor has failed.
    """

    cargo: list[dict[str, int]]
    cargo_counts: np.ndarray
    cargo_kg: np.ndarray
    capacity_kg: np.ndarray
    soc: np.ndarray
    energy_j: np.ndarray
    alive: np.ndarray
    reason: list[str]
    deliveries: np.ndarray
    pickups: np.ndarray
    at_station: np.ndarray
    loading_order: list[dict[str, int] | None]
    battery_empty: np.ndarray
    rotor_failed: np.ndarray

    @classmethod
    def start(cls, scenario, capacity_kg: np.ndarray, item_weights: dict[str, float]) -> FleetStatus:
        n = len(scenario.drones)
        cargo = [{k: v for k, v in d.load.items() if v} for d in scenario.drones]
        items = sorted(item_weights)
        return cls(
            cargo=cargo,
            cargo_counts=np.array([[c.get(k, 0) for k in items] for c in cargo], dtype=float).reshape(n, -1),
            cargo_kg=np.array([cg.cargo_weight_kg(c, item_weights) for c in cargo], dtype=float),
            capacity_kg=np.asarray(capacity_kg, dtype=float).copy(),
            soc=np.array([d.charge for d in scenario.drones], dtype=float),
            energy_j=np.zeros(n),
            alive=np.ones(n, dtype=bool),
            reason=[""] * n,
            deliveries=np.zeros(n, dtype=int),
            pickups=np.zeros(n, dtype=int),
            at_station=np.full(n, -1, dtype=int),
            loading_order=[None] * n,
            battery_empty=np.zeros(n, dtype=bool),
            rotor_failed=np.zeros(n, dtype=bool),
        )

    def set_cargo(self, i: int, cargo: dict[str, int], item_weights: dict[str, float]) -> None:
        self.cargo[i] = cargo
        self.cargo_counts[i] = [cargo.get(k, 0) for k in sorted(item_weights)]
        self.cargo_kg[i] = cg.cargo_weight_kg(cargo, item_weights)

    def end(self, mask: np.ndarray, reason: str) -> None:
        """End the episode of the live drones in ``mask`` with ``reason``."""
        for i in np.flatnonzero(mask & self.alive):
            self.reason[i] = reason
        self.alive &= ~mask

    def counters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (energy, deliveries, pickups, battery_empty), to difference over a step."""
        return self.energy_j.copy(), self.deliveries.copy(), self.pickups.copy(), self.battery_empty.copy()
