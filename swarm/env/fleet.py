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

    def info(self, i: int, time_s: float, station_names: list[str], clipped: int = 0) -> dict:
        """Drone ``i``'s PettingZoo ``info`` dict."""
        k = self.at_station[i]
        return {"time_s": time_s, "soc": float(self.soc[i]), "cargo": dict(self.cargo[i]),
                "deliveries": int(self.deliveries[i]), "pickups": int(self.pickups[i]),
                "energy_j": float(self.energy_j[i]), "alive": bool(self.alive[i]), "reason": self.reason[i],
                "clipped_actions": clipped, "at_station": station_names[k] if k >= 0 else ""}  # fmt: skip

    def outcomes(self, agents, live, rewards, all_served: bool, timeout: bool, clipped, time_s: float,
                 station_names) -> tuple[dict, dict, dict, dict]:  # fmt: skip
        """PettingZoo's (rewards, terminations, truncations, infos) for the agents ``live`` at the step's start.

        Every drone ends when all requests are served (its reason says so if it was still flying); a drone whose
        mission ended (crash, collision, empty battery) terminates; the rest are truncated at ``timeout``.
        """
        if all_served:
            for i in np.flatnonzero(self.alive):
                self.reason[i] = "all_requests_served"
        rows = np.flatnonzero(live)
        names = [agents[i] for i in rows.tolist()]
        done = ~self.alive[rows] | all_served
        rew = dict(zip(names, np.asarray(rewards, dtype=float)[rows].tolist(), strict=True))
        term = dict(zip(names, done.tolist(), strict=True))
        trunc = dict(zip(names, (~done & bool(timeout)).tolist(), strict=True))
        # The info dicts, as :meth:`info` builds them, from whole-column conversions (one per field, not per drone).
        at = self.at_station[rows].tolist()
        cols = zip(rows.tolist(), self.soc[rows].tolist(), self.deliveries[rows].tolist(),
                   self.pickups[rows].tolist(), self.energy_j[rows].tolist(), self.alive[rows].tolist(),
                   np.asarray(clipped)[rows].tolist(), at, strict=True)  # fmt: skip
        info = {
            a: {"time_s": time_s, "soc": soc, "cargo": dict(self.cargo[i]), "deliveries": dl, "pickups": pk,
                "energy_j": e, "alive": al, "reason": self.reason[i], "clipped_actions": c,
                "at_station": station_names[k] if k >= 0 else ""}
            for a, (i, soc, dl, pk, e, al, c, k) in zip(names, cols, strict=True)
        }  # fmt: skip
        return rew, term, trunc, info

    def counters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (energy, deliveries, pickups, battery_empty), to difference over a step."""
        return self.energy_j.copy(), self.deliveries.copy(), self.pickups.copy(), self.battery_empty.copy()


def request_slots(num_requests: int, random_requests_per_min: float, max_duration_s: float) -> int:
    """Request slots of the global state: the scenario's requests and room for ~3x the expected random ones."""
    expected = random_requests_per_min * max_duration_s / 60.0
    return num_requests + (int(3 * expected + 10) if random_requests_per_min > 0 else 0)


def global_state_size(n: int, num_items: int, slots: int) -> int:
    """Length of :func:`global_state`: per drone 12 states, soc, alive, cargo kg, item counts; 4 per slot; time."""
    return n * (12 + 3 + num_items) + 4 * slots + 1


def global_state(states: np.ndarray, status: FleetStatus, requests, time_s: float, max_duration_s: float,
                 slots: int) -> np.ndarray:  # fmt: skip
    """The env's ``state()`` for centralised critics: true states, battery, cargo; each request's x, y, has it
    arrived, is it served; the elapsed share of the episode (float32)."""
    per_drone = np.column_stack([states, status.soc, status.alive.astype(float), status.cargo_kg,
                                 status.cargo_counts])  # fmt: skip
    rows = np.zeros((slots, 4))
    for k, r in enumerate(requests[:slots]):
        rows[k] = [r.position_m[0], r.position_m[1], float(r.arrival_s <= time_s), float(not r.open)]
    return np.concatenate([per_drone.ravel(), rows.ravel(), [time_s / max_duration_s]]).astype(np.float32)
