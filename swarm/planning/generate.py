"""Seeded random instances (benchmarks and tests)."""

from __future__ import annotations

import numpy as np

from swarm.planning.instance import Instance, precheck


def random_instance(
    rng: np.random.Generator,
    n_requests: int,
    n_drones: int,
    n_stations: int,
    *,
    side_m: float = 1000.0,
    max_range_m: float = 1800.0,
    capacity_kg: float = 2.0,
    name: str = "random",
    max_tries: int = 100,
    serviceable: bool = False,
) -> Instance:
    """A random feasible-looking instance (it passes :func:`precheck`) in a ``side_m`` square.

    Items: ``medkit`` (0.5 kg) and ``water`` (1.0 kg). Each request delivers one or two medkits, delivers a
    water, or picks up a water; drones start with charge in [0.6, 1] and up to one medkit. With
    ``serviceable`` every request lies within 0.45 range of a station and the stations are connected by
    legs within range (so a plan exists that serves each request from a station).
    """
    for _ in range(max_tries):
        pts = rng.uniform(0.0, side_m, size=(n_requests + n_drones + n_stations, 2)).round(1)
        requests = []
        for i in range(n_requests):
            kind = int(rng.integers(4))
            items = [{"medkit": 1}, {"medkit": 2}, {"water": 1}, {"water": -1}][kind]
            requests.append({"name": f"r{i + 1}", "position": pts[i].tolist(), "items": items})
        drones = []
        for h in range(n_drones):
            drones.append(
                {
                    "name": f"q{h + 1}",
                    "start": pts[n_requests + h].tolist(),
                    "capacity": capacity_kg,
                    "max_range": max_range_m,
                    "charge": round(float(rng.uniform(0.6, 1.0)), 3),
                    "load": {"medkit": int(rng.integers(2))},
                }
            )
        stations = [
            {"name": f"v{k + 1}", "position": pts[n_requests + n_drones + k].tolist()}
            for k in range(n_stations)
        ]
        inst = Instance.from_dict(
            {
                "name": name,
                "items": {"medkit": {"weight": 0.5}, "water": {"weight": 1.0}},
                "drones": drones,
                "stations": stations,
                "requests": requests,
            }
        )
        if precheck(inst) is None and (not serviceable or _serviceable(inst, max_range_m)):
            return inst
    raise RuntimeError("no feasible-looking instance found; loosen the parameters")


def _serviceable(inst: Instance, max_range_m: float) -> bool:
    dist = inst.distances()
    stations = list(inst.station_nodes())
    if any(min(dist[r, v] for v in stations) > 0.45 * max_range_m for r in inst.request_nodes()):
        return False
    reach, frontier = {stations[0]}, [stations[0]]
    while frontier:
        a = frontier.pop()
        for b in stations:
            if b not in reach and dist[a, b] <= max_range_m:
                reach.add(b)
                frontier.append(b)
    return len(reach) == len(stations)
