"""The request board (ODESA: dynamic): requests appear during the episode and are served by the drones.

Requests come from the scenario (each with its ``arrival_s``) and, optionally, from a seeded Poisson process
(``random_rate_per_min`` new requests per minute at random free street sites). The board is plain state; the
env advances it with :meth:`RequestBoard.advance` and marks requests served.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm.scenario import Request, Scenario


@dataclass
class BoardRequest:
    """A request on the board."""

    name: str
    position_m: np.ndarray  # (2,)
    items: dict[str, int]
    arrival_s: float
    served_s: float = float("nan")
    served_by: str = ""

    @property
    def open(self) -> bool:
        return not self.served_by

    @property
    def is_pickup(self) -> bool:
        return any(n < 0 for n in self.items.values())


@dataclass
class RequestBoard:
    """All requests of an episode: the ones that have arrived (``visible``) and the ones still to come."""

    requests: list[BoardRequest]
    time_s: float = 0.0
    new_arrivals: list[str] = field(default_factory=list)

    @classmethod
    def from_scenario(
        cls,
        scenario: Scenario,
        rng: np.random.Generator,
        *,
        random_rate_per_min: float = 0.0,
        horizon_s: float | None = None,
    ) -> RequestBoard:
        """The scenario's requests, plus Poisson arrivals drawn now from ``rng`` (so a seed fixes them)."""
        reqs = [_from_spec(r) for r in scenario.requests]
        if random_rate_per_min > 0 and scenario.items:
            horizon = scenario.max_duration_s if horizon_s is None else horizon_s
            t = 0.0
            items = sorted(scenario.items)
            k = 0
            while True:
                t += rng.exponential(60.0 / random_rate_per_min)
                if t >= horizon:
                    break
                site = _random_site(scenario, rng)
                item = items[int(rng.integers(len(items)))]
                reqs.append(BoardRequest(f"random_{k}", site, {item: 1}, t))
                k += 1
        return cls(reqs)

    def advance(self, time_s: float) -> list[str]:
        """Move the clock; return the names of requests that arrived since the last call."""
        arrived = [r.name for r in self.requests if self.time_s < r.arrival_s <= time_s]
        if self.time_s == 0.0 and time_s == 0.0:
            arrived = []
        self.time_s = time_s
        self.new_arrivals = arrived
        return arrived

    def visible(self) -> list[BoardRequest]:
        """Requests that have arrived (served or not)."""
        return [r for r in self.requests if r.arrival_s <= self.time_s]

    def open_requests(self) -> list[BoardRequest]:
        """Arrived and not yet served."""
        return [r for r in self.visible() if r.open]

    def all_served(self) -> bool:
        return all(not r.open for r in self.requests)

    def get(self, name: str) -> BoardRequest:
        for r in self.requests:
            if r.name == name:
                return r
        raise KeyError(name)

    def serve(self, name: str, drone: str, time_s: float) -> None:
        r = self.get(name)
        r.served_by, r.served_s = drone, time_s


def _from_spec(r: Request) -> BoardRequest:
    return BoardRequest(r.name, np.asarray(r.position_m, dtype=float), dict(r.items), float(r.arrival_s))


def _random_site(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    sx, sy = scenario.world.size_m
    for _ in range(1000):
        p = rng.uniform([2.0, 2.0], [sx - 2.0, sy - 2.0])
        if not any(b.contains(p[0], p[1], 0.0, 2.5) for b in scenario.buildings):
            return p
    raise RuntimeError("no free site for a random request")
