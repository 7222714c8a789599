"""Google OR-Tools' routing solver as a planning backend (``solve(..., solver="ortools")``).

The instance maps onto a vehicle routing problem with reload stops:

* vehicles are the drones, each from its start node to its own dummy end node; the leg into the end costs the
  distance to the nearest station when it leaves a request or a start (extraction appends that station), and
  nothing when it leaves a station copy, so every route ends at a station;
* requests are mandatory nodes; each station is split into ``copies`` optional nodes (zero penalty), one per
  possible visit; two copies of one station never follow each other (that would be a self loop);
* battery: a dimension holding the remaining charge (``SCALE`` = full, per-drone transits ``-|e|/R``), started
  at the drone's charge; at a station copy its slack refills it, with ``cumul + slack <= SCALE``;
* loads: one dimension per item counts what the drone carries (started at its initial load, minus each
  request's count, never negative), ``load`` is their weight (per-drone capacity; tied to the counts by a
  constraint at every node); a station copy's slack sets every count afresh (load or unload anything), so
  a pickup can serve a later delivery as the paper allows;
* objective: the makespan (global span of the cost dimension, metres or seconds) first, the total second.
  With the time objective (``solve(..., "ortools")`` on an instance with ``timing``) the arc cost is the
  fleet's mean :meth:`~swarm.planning.instance.Instance.leg_seconds`; charging time is not in OR-Tools'
  objective, the plan's ``makespan_s`` (:func:`~swarm.planning.instance.route_seconds`) counts it.

The paper's "no directed edge twice" holds by construction: a request is entered and left once, and a station
hop can only be flown from copy 0 to copy 0 of another station (a station-to-station edge once per plan). The returned routes go through the independent
validator like every other backend's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from swarm.planning.instance import Instance

SCALE = 1_000_000  # battery units per full charge
MM = 1000.0  # cost units per metre (or per second with the time objective)
GRAMS = 1000.0


@dataclass(frozen=True)
class OrtoolsResult:
    """Routes (node names per drone) or ``None``; timing of the first and the best solution found."""

    routes: dict[str, tuple[str, ...]] | None
    objective: float | None  # makespan in the cost unit (metres, or seconds with cost_matrix in seconds)
    first_seconds: float | None
    best_seconds: float | None
    seconds: float
    solutions: int
    reason: str | None = None


def default_copies(instance: Instance) -> int:
    """Station visits allowed per station: enough for a reload every ~2 requests plus one per drone."""
    n_r, n_h, n_v = len(instance.requests), len(instance.drones), len(instance.stations)
    return int(min(80, max(3, math.ceil((0.4 * n_r + n_h) / n_v) + 2)))


def solve_ortools(
    instance: Instance,
    *,
    time_limit_s: float = 60.0,
    cost_matrix: np.ndarray | None = None,
    copies: int | None = None,
    seed: int = 0,
    metaheuristic: str = "GUIDED_LOCAL_SEARCH",
    first_solution: str = "PATH_CHEAPEST_ARC",
    initial_routes: dict[str, tuple[str, ...]] | None = None,
) -> OrtoolsResult:
    """Plan with OR-Tools routing (see the module docstring).

    Args:
        instance: The instance.
        time_limit_s: Wall-clock limit of the search (model building included).
        cost_matrix: Leg cost between instance nodes (default: metres); the makespan minimised is its longest
            route sum. Battery and loads always use metres and kilograms.
        copies: Station copies (visits) per station (default :func:`default_copies`).
        seed: Unused by OR-Tools' deterministic search; kept for a uniform backend signature.
        metaheuristic: OR-Tools ``LocalSearchMetaheuristic`` name.
        first_solution: OR-Tools ``FirstSolutionStrategy`` name (used without ``initial_routes``).
        initial_routes: A plan (node names per drone) to start the local search from instead; OR-Tools' own
            first-solution strategies rarely find one past ~10 requests with reload stops. Ignored when it
            does not fit the model (e.g. a pickup reused for a later delivery).
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    del seed
    t0 = time.perf_counter()
    dist = instance.distances()
    cost = dist if cost_matrix is None else np.asarray(cost_matrix, dtype=float)
    n_r, n_h, n_v = len(instance.requests), len(instance.drones), len(instance.stations)
    k = default_copies(instance) if copies is None else int(copies)
    stations = list(instance.station_nodes())
    where = {n: i for i, n in enumerate(instance.node_names)}
    if initial_routes is not None:
        visits = {v: 0 for v in stations}
        for route in initial_routes.values():
            for name in route[1:]:
                if where[name] in visits:
                    visits[where[name]] += 1
        k = max(k, max(visits.values()) + 3)
    # OR nodes: requests, starts, station copies (station-major), ends
    phys = list(range(n_r)) + [instance.start_node(h) for h in range(n_h)]
    copy_of: list[int] = []
    for v in stations:
        phys += [v] * k
        copy_of += [v] * k
    first_copy = n_r + n_h
    first_end = first_copy + n_v * k
    n_or = first_end + n_h
    is_station = np.zeros(n_or, dtype=bool)
    is_station[first_copy:first_end] = True
    nearest = [min(stations, key=lambda v, i=i: dist[i, v]) for i in range(instance.n_nodes)]

    def leg(matrix: np.ndarray, a: int, b: int) -> float:
        if b >= first_end:  # into the end: to the nearest station unless already at one
            return 0.0 if is_station[a] else float(matrix[phys[a], nearest[phys[a]]])
        if a >= first_end:
            return 0.0
        return float(matrix[phys[a], phys[b]])

    p_idx = np.array(phys + [0] * n_h)
    end_cost = np.array([0.0 if is_station[a] else cost[phys[a], nearest[phys[a]]] for a in range(first_end)])
    end_dist = np.array([0.0 if is_station[a] else dist[phys[a], nearest[phys[a]]] for a in range(first_end)])

    def matrix_of(m: np.ndarray, to_end: np.ndarray) -> np.ndarray:
        full = m[np.ix_(p_idx, p_idx)].copy()
        full[:, first_end:] = np.concatenate([to_end, np.zeros(n_h)])[:, None]
        full[first_end:, :] = 0.0
        return full

    cost_full = matrix_of(cost, end_cost)
    dist_full = matrix_of(dist, end_dist)

    starts = [n_r + h for h in range(n_h)]
    ends = [first_end + h for h in range(n_h)]
    manager = pywrapcp.RoutingIndexManager(n_or, n_h, starts, ends)
    params = pywrapcp.DefaultRoutingModelParameters()
    routing = pywrapcp.RoutingModel(manager, params)
    solver = routing.solver()

    def ints(a: np.ndarray) -> list[list[int]]:
        return np.rint(a).astype(np.int64).tolist()

    cost_cb = routing.RegisterTransitMatrix(ints(cost_full * MM))
    routing.SetArcCostEvaluatorOfAllVehicles(cost_cb)
    big = int(cost_full.sum() * MM) + 1
    routing.AddDimension(cost_cb, 0, min(big, 2**62), True, "cost")
    cost_dim = routing.GetDimensionOrDie("cost")
    cost_dim.SetGlobalSpanCostCoefficient(100)

    # battery: remaining charge, per-drone consumption
    bat_cbs = []
    by_range: dict[float, int] = {}
    for d in instance.drones:
        if d.max_range_m not in by_range:  # one matrix per distinct range (building them dominates)
            use = np.ceil(dist_full / d.max_range_m * SCALE)
            by_range[d.max_range_m] = routing.RegisterTransitMatrix((-use).astype(np.int64).tolist())
        bat_cbs.append(by_range[d.max_range_m])
    routing.AddDimensionWithVehicleTransits(bat_cbs, SCALE, SCALE, False, "battery")
    bat = routing.GetDimensionOrDie("battery")

    # loads (grams)
    demand = instance.demand()
    w = instance.weights()
    deliver_g = np.zeros(n_or)
    pick_g = np.zeros(n_or)
    if len(w):
        deliver_g[:n_r] = np.clip(demand, 0, None) @ w * GRAMS
        pick_g[:n_r] = np.clip(-demand, 0, None) @ w * GRAMS
    caps = [int(math.floor(d.capacity_kg * GRAMS + 1e-6)) for d in instance.drones]
    cap_max = max(caps)
    reset = np.where(is_station, -cap_max, 0)
    load_cb = routing.RegisterUnaryTransitVector(
        np.rint(pick_g - deliver_g + reset).astype(np.int64).tolist()
    )
    routing.AddDimensionWithVehicleCapacity(load_cb, 2 * cap_max, caps, False, "load")
    load = routing.GetDimensionOrDie("load")
    loads0 = instance.initial_load()
    top = int(np.abs(demand).sum() + loads0.sum() + 1)
    item_dims = []
    for s, item in enumerate(instance.items):
        vec = np.where(is_station, -top, 0).astype(float)
        vec[:n_r] = -demand[:, s]
        cb = routing.RegisterUnaryTransitVector(np.rint(vec).astype(np.int64).tolist())
        routing.AddDimension(cb, 2 * top, top, False, f"item_{item.name}")
        item_dims.append(routing.GetDimensionOrDie(f"item_{item.name}"))
    grams = [int(round(x * GRAMS)) for x in w]

    init_w = loads0 @ w if len(w) else np.zeros(n_h)
    for h, d in enumerate(instance.drones):
        idx = routing.Start(h)
        bat.CumulVar(idx).SetValue(int(math.floor(d.charge * SCALE)))
        g = int(math.ceil(init_w[h] * GRAMS - 1e-6))
        load.CumulVar(idx).SetValue(g)
        for s, dim in enumerate(item_dims):
            dim.CumulVar(idx).SetValue(int(loads0[h, s]))
    for node in range(first_end):
        idx = manager.NodeToIndex(node)
        if is_station[node]:
            solver.Add(bat.CumulVar(idx) + bat.SlackVar(idx) <= SCALE)
        else:
            bat.SlackVar(idx).SetValue(0)
            load.SlackVar(idx).SetValue(0)
            for dim in item_dims:
                dim.SlackVar(idx).SetValue(0)
    # the carried weight is the weight of the carried counts (on arrival at every node)
    if item_dims:
        linked = [manager.NodeToIndex(c) for c in list(range(n_r)) + list(range(first_copy, first_end))]
        for idx in linked + [routing.End(h) for h in range(n_h)]:
            solver.Add(
                load.CumulVar(idx) == solver.Sum([g * dim.CumulVar(idx) for g, dim in zip(grams, item_dims)])
            )
    # requests are mandatory, station copies optional
    for c in range(first_copy, first_end):
        routing.AddDisjunction([manager.NodeToIndex(c)], 0)
    # between station copies only copy 0 -> copy 0 of another station: no self loops, and every station hop
    # (a directed edge between two stations) is flown once at most in the whole plan
    all_copies = [manager.NodeToIndex(c) for c in range(first_copy, first_end)]
    firsts = {manager.NodeToIndex(first_copy + vi * k) for vi in range(n_v)}
    for vi in range(n_v):
        for j in range(k):
            a = manager.NodeToIndex(first_copy + vi * k + j)
            own0 = manager.NodeToIndex(first_copy + vi * k)
            allowed = (firsts - {own0}) if j == 0 else set()
            # (a node's own index stays: Next(a) == a is how OR-Tools marks it unvisited)
            routing.NextVar(a).RemoveValues([b for b in all_copies if b not in allowed and b != a])

    search = pywrapcp.DefaultRoutingSearchParameters()
    search.first_solution_strategy = getattr(routing_enums_pb2.FirstSolutionStrategy, first_solution)
    search.local_search_metaheuristic = getattr(routing_enums_pb2.LocalSearchMetaheuristic, metaheuristic)
    remaining = max(0.5, time_limit_s - (time.perf_counter() - t0))
    search.time_limit.FromMilliseconds(int(remaining * 1000))
    history: list[tuple[float, float]] = []

    def on_solution() -> None:
        span = max(cost_dim.CumulVar(routing.End(h)).Value() for h in range(n_h))
        if not history or span < history[-1][1]:  # the makespan improved (not just the total)
            history.append((time.perf_counter() - t0, span))

    routing.AddAtSolutionCallback(on_solution)
    initial = None
    if initial_routes is not None:
        seqs = []
        used = {v: 1 for v in stations}  # copy 0 is kept for station hops
        hop0: set[int] = set()
        fits = True
        for d in instance.drones:
            route = [where[name] for name in initial_routes[d.name]]
            seq = []
            for m in range(1, len(route)):
                v = route[m]
                if v in used:
                    hop = route[m - 1] in used or (m + 1 < len(route) and route[m + 1] in used)
                    if hop:
                        fits = fits and v not in hop0
                        hop0.add(v)
                        seq.append(first_copy + stations.index(v) * k)
                    else:
                        seq.append(first_copy + stations.index(v) * k + used[v])
                        used[v] += 1
                else:
                    seq.append(v)
            seqs.append([manager.NodeToIndex(x) for x in seq])
        if fits:
            initial = routing.ReadAssignmentFromRoutes(seqs, True)
    if initial is not None:
        solution = routing.SolveFromAssignmentWithParameters(initial, search)
        if solution is None:
            solution = routing.SolveWithParameters(search)
    else:
        solution = routing.SolveWithParameters(search)
    seconds = time.perf_counter() - t0
    if solution is None:
        return OrtoolsResult(None, None, None, None, seconds, len(history), "OR-Tools found no solution")
    names = instance.node_names
    routes: dict[str, tuple[str, ...]] = {}
    for h, d in enumerate(instance.drones):
        idx = routing.Start(h)
        seq = []
        while not routing.IsEnd(idx):
            seq.append(phys[manager.IndexToNode(idx)])
            idx = solution.Value(routing.NextVar(idx))
        if seq[-1] not in stations:
            seq.append(nearest[seq[-1]])
        routes[d.name] = tuple(names[v] for v in seq)
    flown: set[tuple[str, str]] = set()
    for route in routes.values():
        for a, b in zip(route[:-1], route[1:]):
            if (a, b) in flown:
                return OrtoolsResult(
                    None,
                    None,
                    history[0][0] if history else None,
                    None,
                    seconds,
                    len(history),
                    f"OR-Tools flew the station hop {a} -> {b} twice",
                )
            flown.add((a, b))
    makespan = max(sum(cost[where[a], where[b]] for a, b in zip(r[:-1], r[1:])) for r in routes.values())
    return OrtoolsResult(
        routes,
        float(makespan),
        history[0][0] if history else None,
        history[-1][0] if history else None,
        seconds,
        len(history),
    )
