"""Subset dynamic program: the exact optimum of a relaxation of the paper's problem, for up to ~12 requests.

The relaxation drops one rule only: "no directed edge is flown twice" between and within routes (type 2). All
other rules are the validator's: battery per leg ``|e| / R`` with a full charge at every station, the start
segment flown on the initial charge with the initial load, every later segment starting at a station with the
least load serving it, capacity on every leg, each request served once, every route ending at a station.

A route is a chain of *segments*: start (or station) -> requests -> station. For drone h and request set T,
``seg[v][T][u]`` is the shortest feasible segment from station v through exactly T to station u (a
Held-Karp program over (T, last request) with Pareto labels for the load state), and likewise from the start.
``g[S][u]``, the shortest route ending at station u having served exactly S, is a shortest path over subsets
(segments compose, station-to-station hops within range close each layer). A min-max partition of the
requests over the drones gives the bound.

So :func:`solve_subset_dp` returns a valid lower bound on the makespan (the relaxation's optimum) and the routes
attaining it; when those routes fly no edge twice they are a plan of the full problem, hence optimal. The MILP
uses both (``dp_bound`` cut and warm start, :mod:`swarm.planning.milp`). Distances only (metres).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from swarm.planning.instance import Instance

EPS = 1e-9
INF = float("inf")
#: above this many requests the program is not attempted (2^n subsets, 3^n subset pairs) ...
MAX_REQUESTS = 13
#: ... nor above this much work, 3^requests x stations^2 x drones (10 requests, 3 drones, 2 stations: 0.7 M,
#: about 2 s here; 12 requests, 4 drones, 3 stations would be 19 M)
MAX_WORK = 6_000_000


@dataclass(frozen=True)
class SubsetDpResult:
    """Bound (metres), the routes attaining it (node names) and whether they fly no edge twice."""

    bound: float | None  # None: the relaxation is infeasible (so is the instance)
    routes: dict[str, tuple[str, ...]] | None
    valid: bool
    seconds: float


def _bits(mask: int) -> list[int]:
    out, i = [], 0
    while mask:
        if mask & 1:
            out.append(i)
        mask >>= 1
        i += 1
    return out


class _Segments:
    """Shortest feasible segments from one origin (a station or a drone start) for one drone."""

    def __init__(self, inst: Instance, dist, h: int, origin: int, at_start: bool) -> None:
        d = inst.drones[h]
        self.n = n = len(inst.requests)
        self.stations = list(inst.station_nodes())
        budget = (d.charge if at_start else 1.0) * d.max_range_m
        w = inst.weights()
        demand = inst.demand().astype(float)
        back = [min(dist[r, v] for v in self.stations) for r in range(n)]
        cap = d.capacity_kg
        load0 = inst.initial_load()[h].astype(float)
        n_s = len(w)
        # labels[(mask, last)] -> list of (length, need tuple, min_wcum, parent_key, parent_label_index)
        labels: dict[tuple[int, int], list[tuple]] = {}
        order = []
        for r in range(n):
            leg = dist[origin, r]
            if leg + back[r] > budget + EPS:
                continue
            cum = demand[r]
            if at_start:
                carried = load0 - cum
                if (carried < -EPS).any() or float(carried @ w) > cap + EPS or float(load0 @ w) > cap + EPS:
                    continue
                lab = (leg, (), 0.0, None, -1)
            else:
                need = np.maximum(cum, 0.0)
                mw = min(0.0, float(cum @ w)) if n_s else 0.0
                if n_s and float(need @ w) - mw > cap + EPS:
                    continue
                lab = (leg, tuple(need), mw, None, -1)
            labels[(1 << r, r)] = [lab]
        # expand in order of mask size
        by_size: dict[int, list[tuple[int, int]]] = {}
        for key in labels:
            by_size.setdefault(1, []).append(key)
        cum_of = {}

        def cum_mask(mask: int) -> np.ndarray:
            if mask not in cum_of:
                cum_of[mask] = demand[_bits(mask)].sum(axis=0) if mask else np.zeros(n_s)
            return cum_of[mask]

        for size in range(1, n + 1):
            keys = by_size.get(size, [])
            order.extend(keys)
            for key in keys:
                mask, last = key
                for li, lab in enumerate(labels[key]):
                    length, need, mw = lab[0], lab[1], lab[2]
                    for r in range(n):
                        if mask >> r & 1:
                            continue
                        nl = length + dist[last, r]
                        if nl + back[r] > budget + EPS:
                            continue
                        nm = mask | 1 << r
                        cum = cum_mask(nm)
                        if at_start:
                            carried = load0 - cum
                            if (carried < -EPS).any() or (n_s and float(carried @ w) > cap + EPS):
                                continue
                            new = (nl, (), 0.0, key, li)
                        else:
                            nd = np.maximum(np.asarray(need), cum)
                            nmw = min(mw, float(cum @ w)) if n_s else 0.0
                            if n_s and float(nd @ w) - nmw > cap + EPS:
                                continue
                            new = (nl, tuple(nd), nmw, key, li)
                        nk = (nm, r)
                        lst = labels.get(nk)
                        if lst is None:
                            labels[nk] = [new]
                            by_size.setdefault(size + 1, []).append(nk)
                        elif not any(_dominates(o, new) for o in lst):
                            lst[:] = [o for o in lst if not _dominates(new, o)] + [new]
        self.labels = labels
        # closing to each station u: best[mask][u] = (length, key, label index)
        self.best: dict[int, dict[int, tuple[float, tuple[int, int] | None, int]]] = {}
        for u in self.stations:
            leg = dist[origin, u]
            if origin != u and leg <= budget + EPS:
                self.best.setdefault(0, {})[u] = (leg, None, -1)
        for key, lst in labels.items():
            mask, last = key
            for li, lab in enumerate(lst):
                for u in self.stations:
                    total = lab[0] + dist[last, u]
                    if total > budget + EPS:
                        continue
                    cur = self.best.setdefault(mask, {}).get(u)
                    if cur is None or total < cur[0] - 1e-12:
                        self.best[mask][u] = (total, key, li)

    def path(self, key: tuple[int, int] | None, li: int) -> list[int]:
        out = []
        while key is not None:
            out.append(key[1])
            lab = self.labels[key][li]
            key, li = lab[3], lab[4]
        return out[::-1]


def _dominates(a: tuple, b: tuple) -> bool:
    """Label a is at least as short and its load state at least as good (need <=, min cumulative weight >=)."""
    return a[0] <= b[0] + 1e-12 and a[2] >= b[2] - 1e-12 and all(x <= y + 1e-12 for x, y in zip(a[1], b[1]))


def _drone_table(inst: Instance, dist, h: int, seg_cache: dict) -> tuple[np.ndarray, dict]:
    """c[S]: shortest route of drone h serving exactly S (INF if none), with back-pointers."""
    n = len(inst.requests)
    d = inst.drones[h]
    stations = list(inst.station_nodes())
    full = (1 << n) - 1
    start = _Segments(inst, dist, h, inst.start_node(h), True)
    key = (d.max_range_m, d.capacity_kg)
    if key not in seg_cache:
        seg_cache[key] = {v: _Segments(inst, dist, h, v, False) for v in stations}
    segs = seg_cache[key]
    g = np.full((1 << n, len(stations)), INF)
    ptr: dict[tuple[int, int], tuple] = {}
    sidx = {v: k for k, v in enumerate(stations)}
    for mask, ends in start.best.items():
        for u, (length, lk, li) in ends.items():
            if length < g[mask, sidx[u]]:
                g[mask, sidx[u]] = length
                ptr[(mask, sidx[u])] = ("start", lk, li)
    hop = [
        [dist[a, b] if a != b and dist[a, b] <= d.max_range_m + EPS else INF for b in stations]
        for a in stations
    ]
    masks = sorted(range(1 << n), key=lambda m: bin(m).count("1"))
    for mask in masks:
        row = g[mask]
        if not np.isfinite(row).any():
            continue
        # hop closure (Bellman-Ford over the few stations)
        changed = True
        while changed:
            changed = False
            for a in range(len(stations)):
                if not np.isfinite(row[a]):
                    continue
                for b in range(len(stations)):
                    if row[a] + hop[a][b] < row[b] - 1e-12:
                        row[b] = row[a] + hop[a][b]
                        ptr[(mask, b)] = ("hop", a)
                        changed = True
        comp = full ^ mask
        sub = comp
        while sub:
            nm = mask | sub
            for a, v in enumerate(stations):
                if not np.isfinite(row[a]):
                    continue
                ends = segs[v].best.get(sub)
                if not ends:
                    continue
                for u, (length, lk, li) in ends.items():
                    b = sidx[u]
                    total = row[a] + length
                    if total < g[nm, b] - 1e-12:
                        g[nm, b] = total
                        ptr[(nm, b)] = ("seg", mask, a, lk, li)
            sub = (sub - 1) & comp
    c = g.min(axis=1)
    return c, {"g": g, "ptr": ptr, "start": start, "segs": segs, "stations": stations}


def _route(inst: Instance, h: int, mask: int, table: dict) -> list[int]:
    g, ptr, stations = table["g"], table["ptr"], table["stations"]
    b = int(np.argmin(g[mask]))
    out: list[int] = []
    while True:
        p = ptr[(mask, b)]
        if p[0] == "start":
            out = [inst.start_node(h)] + table["start"].path(p[1], p[2]) + [stations[b]] + out
            return out
        if p[0] == "hop":
            out = [stations[b]] + out
            b = p[1]
            continue
        _, prev, a, lk, li = p
        seg = table["segs"][stations[a]].path(lk, li)
        out = seg + [stations[b]] + out
        mask, b = prev, a


def solve_subset_dp(instance: Instance, *, time_limit_s: float = 60.0) -> SubsetDpResult | None:
    """Solve the relaxation exactly (see the module docstring); ``None`` past :data:`MAX_REQUESTS` or
    :data:`MAX_WORK`, or when it runs over ``time_limit_s``."""
    t0 = time.perf_counter()
    n = len(instance.requests)
    if n > MAX_REQUESTS or 3**n * len(instance.stations) ** 2 * len(instance.drones) > MAX_WORK:
        return None
    dist = instance.distances()
    seg_cache: dict = {}
    tables, costs = [], []
    for h in range(len(instance.drones)):
        c, tab = _drone_table(instance, dist, h, seg_cache)
        costs.append(c)
        tables.append(tab)
        if time.perf_counter() - t0 > time_limit_s:
            return None
    full = (1 << n) - 1
    # min-max partition: F[k][S] over the first k drones
    f = costs[0].copy()
    choice = [np.arange(1 << n)]
    for h in range(1, len(costs)):
        nf = np.full(1 << n, INF)
        ch = np.zeros(1 << n, dtype=np.int64)
        c = costs[h]
        for mask in range(1 << n):
            sub = mask
            best, arg = INF, 0
            while True:
                val = max(f[mask ^ sub], c[sub])
                if val < best:
                    best, arg = val, sub
                if sub == 0:
                    break
                sub = (sub - 1) & mask
            nf[mask], ch[mask] = best, arg
        f = nf
        choice.append(ch)
        if time.perf_counter() - t0 > time_limit_s:
            return None
    bound = float(f[full])
    if not np.isfinite(bound):
        return SubsetDpResult(None, None, False, time.perf_counter() - t0)
    masks = [0] * len(costs)
    rest = full
    for h in range(len(costs) - 1, 0, -1):
        masks[h] = int(choice[h][rest])
        rest ^= masks[h]
    masks[0] = rest
    names = instance.node_names
    routes = {
        d.name: tuple(names[v] for v in _route(instance, h, masks[h], tables[h]))
        for h, d in enumerate(instance.drones)
    }
    flown = [(a, b) for r in routes.values() for a, b in zip(r[:-1], r[1:])]
    valid = len(flown) == len(set(flown))
    return SubsetDpResult(bound, routes, valid, time.perf_counter() - t0)
