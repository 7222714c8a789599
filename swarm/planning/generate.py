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


CITY_ITEMS = {"medkit": 0.3, "water": 0.5, "sample": 0.2}


def city_instance(
    rng: np.random.Generator,
    n_requests: int = 300,
    n_drones: int = 40,
    n_stations: int = 6,
    *,
    side_m: float = 4000.0,
    max_range_m: float = 2500.0,
    capacity_kg: float = 1.5,
    name: str = "city",
    timing: dict | None = None,
) -> Instance:
    """A seeded city: stations on a jittered grid, requests in neighbourhoods, drones parked at the stations.

    The square of ``side_m`` holds ``n_stations`` stations (jittered grid cells) and a dozen neighbourhoods
    (Gaussian clusters of requests, kept within 0.4 range of a station so each is servable from one). Items are
    the default scenario's (medkit 0.3 kg, water 0.5 kg, sample 0.2 kg): half the requests deliver one or two
    units, a third deliver two kinds, the rest pick up a sample. Drones start on their station's pad ring with
    charge in [0.5, 1] and a quarter carry a medkit. With the defaults (300 requests, 40 drones, 6 stations,
    4 km square, 2.5 km range, 1.5 kg) a drone serves ~8 requests in ~3 reloads, ~5 km: the battery binds.
    ``timing`` (the :class:`~swarm.planning.instance.Timing` fields) adds the time objective, with a 200 kJ
    battery per drone and 400 W per station.
    """
    cols = int(np.ceil(np.sqrt(n_stations)))
    rows = int(np.ceil(n_stations / cols))
    cells = [(c, r) for r in range(rows) for c in range(cols)][:n_stations]
    stations = []
    for k, (c, r) in enumerate(cells):
        centre = np.array([(c + 0.5) * side_m / cols, (r + 0.5) * side_m / rows])
        pos = centre + rng.uniform(-0.15, 0.15, 2) * side_m / max(cols, rows)
        stations.append({"name": f"s{k + 1}", "position": np.round(pos, 1).tolist()})
    spos = np.array([s["position"] for s in stations])
    hoods = rng.uniform(0.1 * side_m, 0.9 * side_m, size=(max(4, n_requests // 25), 2))
    requests = []
    kinds = list(CITY_ITEMS)
    while len(requests) < n_requests:
        centre = hoods[int(rng.integers(len(hoods)))]
        p = np.clip(centre + rng.normal(0.0, 0.06 * side_m, 2), 0.0, side_m)
        if np.min(np.hypot(*(spos - p).T)) > 0.4 * max_range_m:
            continue
        u = rng.uniform()
        if u < 0.5:
            items = {kinds[int(rng.integers(2))]: int(rng.integers(1, 3))}
        elif u < 0.83:
            items = {"medkit": 1, "water": 1}
        else:
            items = {"sample": -1}
        requests.append(
            {"name": f"r{len(requests) + 1}", "position": np.round(p, 1).tolist(), "items": items}
        )
    drones = []
    for h in range(n_drones):
        base = spos[h % n_stations]
        angle = 2 * np.pi * (h // n_stations) / max(1, int(np.ceil(n_drones / n_stations)))
        start = base + 3.0 * np.array([np.cos(angle), np.sin(angle)])
        drone = {
            "name": f"d{h + 1}",
            "start": np.round(start, 2).tolist(),
            "capacity": capacity_kg,
            "max_range": max_range_m,
            "charge": round(float(rng.uniform(0.5, 1.0)), 3),
            "load": {"medkit": 1} if rng.uniform() < 0.25 else {},
        }
        if timing is not None:
            drone["battery_energy_j"] = 200_000.0
        drones.append(drone)
    if timing is not None:
        for s in stations:
            s["charge_power_w"] = 400.0
    data = {
        "name": name,
        "_note": f"swarm.planning.generate.city_instance: {n_requests} requests, {n_drones} drones, "
        f"{n_stations} stations, {side_m:g} m square, {max_range_m:g} m range",
        "items": {k: {"weight": v} for k, v in CITY_ITEMS.items()},
        "drones": drones,
        "stations": stations,
        "requests": requests,
    }
    if timing is not None:
        data["timing"] = dict(timing)
    inst = Instance.from_dict(data)
    reason = precheck(inst)
    if reason is not None:  # a guard: the construction keeps every request servable
        raise RuntimeError(f"city instance failed its pre-check: {reason}")
    return inst
