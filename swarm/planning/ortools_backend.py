"""Google OR-Tools' routing solver as a planning backend (``solve(..., solver="ortools")``).

The instance maps onto a vehicle routing problem with reload stops:

* vehicles are the drones, each from its start node to its own dummy end node; the leg into the end costs the
  distance to the nearest station when it leaves a request or a start (extraction appends that station), and
  nothing when it leaves a station copy, so every route ends at a station;
* requests are mandatory nodes; each station is split into ``copies`` optional nodes (zero penalty), one per
  possible visit; two copies of one station never follow each other (that would be a self loop);
* battery: a dimension holding the remaining charge (``SCALE`` = full, per-drone transits ``-|e|/R``), started
  at the drone's charge; at a station copy its slack refills it, with ``cumul + slack <= SCALE``;
* loads, conservatively (every plan it accepts is valid): ``load`` is the carried weight (per-drone capacity),
  ``stock`` the weight of deliveries still on board, with ``load >= stock`` at every node; on the start
  segment one dimension per item keeps the drone's own counts non-negative (deliveries there come from the
  initial load); a station copy's slack resets all of them. A pickup is never reused for a later delivery,
  which the paper allows; the plan is then at most as good as the paper's optimum, never invalid;
* objective: the makespan (global span of the cost dimension, metres or seconds) first, the total second.

OR-Tools cannot state the paper's "no directed edge twice" across routes; station-to-station hops flown twice
are checked after the search (the solution is dropped then). The returned routes go through the independent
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
    return int(min(80, max(2, math.ceil((0.6 * n_r + n_h) / n_v) + 1)))


def solve_ortools(
    instance: Instance,
    *,
    time_limit_s: float = 60.0,
    cost_matrix: np.ndarray | None = None,
    copies: int | None = None,
    seed: int = 0,
    metaheuristic: str = "GUIDED_LOCAL_SEARCH",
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
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    del seed
    t0 = time.perf_counter()
    dist = instance.distances()
    cost = dist if cost_matrix is None else np.asarray(cost_matrix, dtype=float)
    n_r, n_h, n_v = len(instance.requests), len(instance.drones), len(instance.stations)
    k = default_copies(instance) if copies is None else int(copies)
    stations = list(instance.station_nodes())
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
    for d in instance.drones:
        use = np.ceil(dist_full / d.max_range_m * SCALE)
        bat_cbs.append(routing.RegisterTransitMatrix((-use).astype(np.int64).tolist()))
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
    load_cb = routing.RegisterUnaryTransitVector(np.rint(pick_g - deliver_g + reset).astype(np.int64).tolist())
    routing.AddDimensionWithVehicleCapacity(load_cb, 2 * cap_max, caps, False, "load")
    load = routing.GetDimensionOrDie("load")
    stock_cb = routing.RegisterUnaryTransitVector(np.rint(-deliver_g + reset).astype(np.int64).tolist())
    routing.AddDimensionWithVehicleCapacity(stock_cb, 2 * cap_max, caps, False, "stock")
    stock = routing.GetDimensionOrDie("stock")
    loads0 = instance.initial_load()
    item_dims = []
    need_items = bool(loads0.any()) and bool((demand > 0).any())
    if need_items:
        top = int(np.clip(demand, 0, None).sum() + loads0.sum() + 1)
        for s, item in enumerate(instance.items):
            vec = np.zeros(n_or)
            vec[:n_r] = -np.clip(demand[:, s], 0, None)
            cb = routing.RegisterUnaryTransitVector(np.rint(vec).astype(np.int64).tolist())
            routing.AddDimension(cb, top, top, False, f"item_{item.name}")
            item_dims.append(routing.GetDimensionOrDie(f"item_{item.name}"))

    init_w = loads0 @ w if len(w) else np.zeros(n_h)
    for h, d in enumerate(instance.drones):
        idx = routing.Start(h)
        bat.CumulVar(idx).SetValue(int(math.floor(d.charge * SCALE)))
        g = int(math.ceil(init_w[h] * GRAMS - 1e-6))
        load.CumulVar(idx).SetValue(g)
        stock.CumulVar(idx).SetValue(g)
        for s, dim in enumerate(item_dims):
            dim.CumulVar(idx).SetValue(int(loads0[h, s]))
    for node in range(first_end):
        idx = manager.NodeToIndex(node)
        if is_station[node]:
            solver.Add(bat.CumulVar(idx) + bat.SlackVar(idx) <= SCALE)
        else:
            bat.SlackVar(idx).SetValue(0)
            load.SlackVar(idx).SetValue(0)
            stock.SlackVar(idx).SetValue(0)
            for dim in item_dims:
                dim.SlackVar(idx).SetValue(0)
        if node < n_r or is_station[node]:
            solver.Add(load.CumulVar(idx) >= stock.CumulVar(idx))
    for h in range(n_h):
        e = routing.End(h)
        solver.Add(load.CumulVar(e) >= stock.CumulVar(e))
    # requests are mandatory, station copies optional
    for c in range(first_copy, first_end):
        routing.AddDisjunction([manager.NodeToIndex(c)], 0)
    # no self loops between copies of one station
    for vi in range(n_v):
        block = [manager.NodeToIndex(first_copy + vi * k + j) for j in range(k)]
        for a in block:
            routing.NextVar(a).RemoveValues([b for b in block if b != a])

    search = pywrapcp.DefaultRoutingSearchParameters()
    search.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    search.local_search_metaheuristic = getattr(routing_enums_pb2.LocalSearchMetaheuristic, metaheuristic)
    remaining = max(0.5, time_limit_s - (time.perf_counter() - t0))
    search.time_limit.FromMilliseconds(int(remaining * 1000))
    history: list[tuple[float, float]] = []

    def on_solution() -> None:
        history.append((time.perf_counter() - t0, float(routing.CostVar().Value())))

    routing.AddAtSolutionCallback(on_solution)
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
    where = {n: i for i, n in enumerate(names)}
    makespan = max(sum(cost[where[a], where[b]] for a, b in zip(r[:-1], r[1:])) for r in routes.values())
    return OrtoolsResult(
        routes,
        float(makespan),
        history[0][0] if history else None,
        history[-1][0] if history else None,
        seconds,
        len(history),
    )
