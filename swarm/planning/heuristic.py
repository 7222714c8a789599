"""Construction plus local search for instances no MILP proves (and warm starts for the MILP).

A drone's plan is a sequence of requests, optionally with explicit station tokens; :class:`Decoder` turns it
into a route by flying it in order and inserting a station wherever the battery or the load requires one:
before flying to the next request it checks that the drone could still reach its nearest station afterwards
(so a station can always be inserted later) and that the segment's load fits (the least load taken at the
segment's station, or the initial load on the start segment). When the next request is out of reach it goes
to a station first, hopping on along the shortest chain of station-to-station legs within range if needed
(each such edge at most once in the whole plan). After the last request the drone flies to the nearest
reachable station. The heuristic can still fail (return ``None``), e.g. when a request is reachable only on
the start segment with items picked up elsewhere; the MILP then decides.

The local search moves requests between and within routes (relocate, swap, 2-opt) and inserts or removes
explicit station visits, accepting a move when the makespan (then the total length) decreases. A seeded
perturbation restarts it a few times. Deterministic for a given seed and round budget.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from swarm.planning.instance import Instance, nodes_seconds

EPS = 1e-9
INF = float("inf")


@dataclass
class _State:
    cur: int
    battery: float
    start_segment: bool
    vec: list[float]  # start segment: carried counts; station segment: cumulative counts since the station
    need: list[float]  # station segment: least load to take (prefix max of vec, >= 0)
    min_wcum: float
    length: float
    nodes: list[int]
    hops: tuple[tuple[int, int], ...] = ()  # station-to-station legs flown (each may be flown once per plan)


class Decoder:
    """Flies request sequences for the drones of an instance (see the module docstring)."""

    def __init__(self, instance: Instance) -> None:
        self.inst = instance
        self.D = instance.distances().tolist()
        self.n_r = len(instance.requests)
        self.stations = list(instance.station_nodes())
        self.station_set = set(self.stations)
        self.w = instance.weights().tolist()
        self.n_s = len(self.w)
        self.demand = instance.demand().tolist()
        self.loads = instance.initial_load().tolist()
        self.forbidden: frozenset[tuple[int, int]] = frozenset()
        self.hop_paths = [self._hop_paths(d.max_range_m) for d in instance.drones]
        self.has_items = [any(c != 0 for c in row) for row in self.demand]
        self.back = [min(self.D[i][v] for v in self.stations) for i in range(instance.n_nodes)]
        self.timed = instance.timing is not None
        self._dist = instance.distances()
        self._sec = [instance.leg_seconds(h) for h in range(len(instance.drones))] if self.timed else []

    def cost(self, h: int, nodes: list[int], length: float) -> float:
        """The objective's value of a route: its length (metres) or, with the time objective, its seconds."""
        if not self.timed:
            return length
        return nodes_seconds(self.inst, h, nodes, self._sec[h], self._dist)

    def _hop_paths(self, max_range_m: float) -> dict[tuple[int, int], tuple[float, list[int]]]:
        """Shortest station-to-station chains flown on full batteries (Floyd-Warshall over the stations)."""
        st = self.stations
        k = len(st)
        dist = [
            [
                0.0 if a == b else (self.D[st[a]][st[b]] if self.D[st[a]][st[b]] <= max_range_m else INF)
                for b in range(k)
            ]
            for a in range(k)
        ]
        nxt = [[b for b in range(k)] for _ in range(k)]
        for m in range(k):
            for a in range(k):
                for b in range(k):
                    if dist[a][m] + dist[m][b] < dist[a][b] - 1e-12:
                        dist[a][b] = dist[a][m] + dist[m][b]
                        nxt[a][b] = nxt[a][m]
        out = {}
        for a in range(k):
            for b in range(k):
                if a != b and dist[a][b] < INF:
                    path, c = [a], a
                    while c != b:
                        c = nxt[c][b]
                        path.append(c)
                    out[(st[a], st[b])] = (dist[a][b], [st[i] for i in path])
        return out

    def start(self, h: int) -> _State:
        d = self.inst.drones[h]
        s = self.inst.start_node(h)
        load = [float(c) for c in self.loads[h]]
        return _State(s, d.charge, True, load, [0.0] * self.n_s, 0.0, 0.0, [s])

    def _weight(self, vec: list[float]) -> float:
        return sum(a * b for a, b in zip(self.w, vec))

    def _to_request(self, st: _State, h: int, r: int) -> _State | None:
        d = self.inst.drones[h]
        leg = self.D[st.cur][r]
        b = st.battery - leg / d.max_range_m
        if b < self.back[r] / d.max_range_m - EPS:
            return None
        dem = self.demand[r]
        if not self.has_items[r]:
            return _State(
                r, b, st.start_segment, st.vec, st.need, st.min_wcum, st.length + leg, st.nodes + [r]
            )
        if st.start_segment:
            vec = [c - q for c, q in zip(st.vec, dem)]
            if min(vec) < -EPS or self._weight(vec) > d.capacity_kg + EPS:
                return None
            need, mw = st.need, st.min_wcum
        else:
            vec = [c + q for c, q in zip(st.vec, dem)]
            need = [a if a >= c else c for a, c in zip(st.need, vec)]
            wv = self._weight(vec)
            mw = st.min_wcum if st.min_wcum <= wv else wv
            if self._weight(need) - mw > d.capacity_kg + EPS:
                return None
        return _State(r, b, st.start_segment, vec, need, mw, st.length + leg, st.nodes + [r], st.hops)

    def _to_station(self, st: _State, h: int, v: int) -> _State | None:
        d = self.inst.drones[h]
        leg = self.D[st.cur][v]
        if st.battery - leg / d.max_range_m < -EPS:
            return None
        zero = [0.0] * self.n_s
        hops = st.hops + ((st.cur, v),) if st.cur in self.station_set else st.hops
        return _State(v, 1.0, False, zero, zero, 0.0, st.length + leg, st.nodes + [v], hops)

    def extend(self, st: _State, h: int, node: int) -> _State | None:
        """Fly to ``node`` (a request, inserting a station first when needed, or an explicit station)."""
        if node in self.station_set:
            if st.cur in self.station_set:
                return st  # already at a station; no station-to-station hops
            return self._to_station(st, h, node)
        direct = self._to_request(st, h, node)
        if direct is not None:
            return direct
        # via a station, possibly hopping on between stations (each hop edge once per plan)
        d = self.inst.drones[h]
        firsts = [st.cur] if st.cur in self.station_set else self.stations
        options = []
        for v in firsts:
            to_v = self.D[st.cur][v]
            if st.battery - to_v / d.max_range_m < -EPS:
                continue
            for u in self.stations:
                if u == v:
                    options.append((to_v + self.D[u][node], v, [v]))
                elif (v, u) in self.hop_paths[h]:
                    hop, path = self.hop_paths[h][(v, u)]
                    options.append((to_v + hop + self.D[u][node], v, path))
        options.sort(key=lambda o: o[0])
        used = set(st.hops) | self.forbidden
        for _, v, path in options:
            edges = list(zip(path[:-1], path[1:]))
            if any(e in used for e in edges) or len(set(edges)) < len(edges):
                continue
            via = st if v == st.cur else self._to_station(st, h, v)
            for w in path[1:]:
                if via is None:
                    break
                via = self._to_station(via, h, w)
            if via is None:
                continue
            nxt = self._to_request(via, h, node)
            if nxt is not None:
                return nxt
        return None

    def finish(self, st: _State, h: int) -> _State | None:
        """Fly to the nearest reachable station (or stay, when the route already moved and sits at one)."""
        if st.cur in self.station_set and len(st.nodes) > 1:
            return st
        best = None
        for v in self.stations:
            end = self._to_station(st, h, v)
            if end is not None and (best is None or end.length < best.length):
                best = end
        return best

    def route(
        self, h: int, seq: list[int], forbidden: frozenset[tuple[int, int]] = frozenset()
    ) -> tuple[list[int], float, tuple[tuple[int, int], ...]] | None:
        """Route (node indices), length and station hops of drone h flying ``seq`` without using the
        ``forbidden`` station-to-station edges (other routes' hops); ``None`` if infeasible."""
        self.forbidden = forbidden
        st = self.start(h)
        for node in seq:
            st = self.extend(st, h, node)
            if st is None:
                return None
        st = self.finish(st, h)
        if st is None:
            return None
        return st.nodes, self.cost(h, st.nodes, st.length), st.hops


@dataclass(frozen=True)
class HeuristicResult:
    """Routes (node names per drone), makespan (metres, or seconds with the time objective)."""

    routes: dict[str, tuple[str, ...]]
    makespan: float
    total_length_m: float
    seconds: float
    first_seconds: float = 0.0  # construction decoded: the first plan
    best_seconds: float = 0.0  # when the returned plan was found


def _objective(lengths: list[float]) -> tuple[float, float]:
    return (max(lengths), sum(lengths))


def _better(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return a[0] < b[0] - 1e-9 or (abs(a[0] - b[0]) <= 1e-9 and a[1] < b[1] - 1e-9)


def construct(dec: Decoder) -> list[list[int]] | None:
    """Greedy min-max construction: repeatedly append the request whose closed route is shortest."""
    inst = dec.inst
    n_h = len(inst.drones)
    states = [dec.start(h) for h in range(n_h)]
    seqs: list[list[int]] = [[] for _ in range(n_h)]
    todo = set(range(dec.n_r))
    while todo:
        best = None
        for h in range(n_h):
            dec.forbidden = frozenset(e for g in range(n_h) if g != h for e in states[g].hops)
            for r in sorted(todo):
                nxt = dec.extend(states[h], h, r)
                if nxt is None:
                    continue
                score = nxt.length + dec.back[r]
                if best is None or score < best[0] - 1e-12:
                    best = (score, h, r, nxt)
        if best is None:
            return None
        _, h, r, nxt = best
        states[h] = nxt
        seqs[h].append(r)
        todo.discard(r)
    return seqs


#: ``solve_heuristic`` builds by station (:func:`construct_by_station`) past this many (requests x drones):
#: the greedy :func:`construct` costs requests^2 x drones decoder steps (300 x 40 takes minutes)
GREEDY_MAX_WORK = 3000  # (100 requests x 12 drones: 16 s on the loaded benchmark machine)
#: local search moves requests only to this many of the shortest routes on large fleets
MOVE_TARGETS = 10


def construct_by_station(dec: Decoder) -> list[list[int]] | None:
    """Fast construction for city-size instances (linear in the requests per drone).

    Each request belongs to its nearest station, each drone to the nearest station it reaches. Requests, the
    farthest first, go to the drone of their station (else any drone) whose estimated route (round trips of
    ``2 |v r|``, plus a hop to the station) is shortest; each drone's requests are ordered nearest-neighbour
    from its station and flown by the decoder, which inserts station stops as battery and load require. When
    that fails, the drone returns to the request's station after every request.
    """
    inst, D = dec.inst, dec.D
    n_h = len(inst.drones)
    stations = dec.stations
    home = [min(stations, key=lambda v, r=r: D[r][v]) for r in range(dec.n_r)]
    base, est = [], []
    for h, d in enumerate(inst.drones):
        s = inst.start_node(h)
        reach = [v for v in stations if D[s][v] <= d.charge * d.max_range_m + EPS] or stations
        b = min(reach, key=lambda v, s=s: D[s][v])
        base.append(b)
        est.append(D[s][b])
    assign: list[list[int]] = [[] for _ in range(n_h)]
    for r in sorted(range(dec.n_r), key=lambda r: -D[home[r]][r]):
        local = [h for h in range(n_h) if base[h] == home[r]] or list(range(n_h))
        trip = 2.0 * D[home[r]][r]

        def cost(h: int, r: int = r, trip: float = trip) -> float:
            return est[h] + trip + (0.0 if base[h] == home[r] else D[base[h]][home[r]])

        h = min(local, key=cost)
        est[h] = cost(h)
        assign[h].append(r)
    seqs: list[list[int]] = []
    used: set[tuple[int, int]] = set()
    for h in range(n_h):
        todo = list(assign[h])
        here, seq = base[h], []
        while todo:
            nxt = min(todo, key=lambda r, here=here: D[here][r])
            todo.remove(nxt)
            seq.append(nxt)
            here = nxt
        res = dec.route(h, seq, frozenset(used))
        if res is None:
            seq = [x for r in seq for x in (r, home[r])]
            res = dec.route(h, seq, frozenset(used))
            if res is None:
                return None
        used.update(res[2])
        seqs.append(seq)
    return seqs


def construction_routes(instance: Instance) -> dict[str, tuple[str, ...]] | None:
    """The construction alone (greedy when small, by station past :data:`GREEDY_MAX_WORK`) as routes."""
    dec = Decoder(instance)
    seqs = construct(dec) if dec.n_r * len(instance.drones) <= GREEDY_MAX_WORK else None
    if seqs is None:
        seqs = construct_by_station(dec)
    if seqs is None:
        return None
    decoded = decode_all(dec, seqs)
    if decoded is None:
        return None
    names = instance.node_names
    return {d.name: tuple(names[v] for v in decoded[h][0]) for h, d in enumerate(instance.drones)}


def decode_all(dec: Decoder, seqs: list[list[int]]):
    """Decode every drone's sequence in turn, each avoiding the station hops of the routes before it."""
    out = []
    used: set[tuple[int, int]] = set()
    for h, seq in enumerate(seqs):
        res = dec.route(h, seq, frozenset(used))
        if res is None:
            return None
        used.update(res[2])
        out.append(res)
    return out


class _Search:
    def __init__(self, dec: Decoder, seqs: list[list[int]], deadline: float) -> None:
        self.dec = dec
        self.seqs = seqs
        self.deadline = deadline
        decoded = decode_all(dec, seqs)
        if decoded is None:
            raise ValueError("initial sequences infeasible")
        self.improved_at = time.perf_counter()
        self.nodes = [r[0] for r in decoded]
        self.lengths = [r[1] for r in decoded]
        self.hops = [r[2] for r in decoded]

    def value(self) -> tuple[float, float]:
        return _objective(self.lengths)

    def _try(self, changes: dict[int, list[int]]) -> bool:
        lengths = list(self.lengths)
        hops = list(self.hops)
        nodes = list(self.nodes)
        for h, s in changes.items():
            forbidden = frozenset(e for g in range(len(hops)) if g != h for e in hops[g])
            res = self.dec.route(h, s, forbidden)
            if res is None:
                return False
            nodes[h], lengths[h], hops[h] = res
        if _better(_objective(lengths), self.value()):
            if max(lengths) < max(self.lengths) - 1e-9:
                self.improved_at = time.perf_counter()  # the makespan (not just the total) improved
            for h, s in changes.items():
                self.seqs[h] = s
            self.lengths = lengths
            self.hops = hops
            self.nodes = nodes
            return True
        return False

    def improve(self) -> None:
        improved = True
        while improved and time.perf_counter() < self.deadline:
            improved = self._pass()

    def _pass(self) -> bool:
        n_h = len(self.seqs)
        order = sorted(range(n_h), key=lambda h: -self.lengths[h])
        if n_h > MOVE_TARGETS:  # large fleets: improve the longest routes, moving work to the shortest
            order = order[:MOVE_TARGETS]
            targets = sorted(range(n_h), key=lambda h: self.lengths[h])[:MOVE_TARGETS]
        else:
            targets = list(range(n_h))
        stations = self.dec.stations
        for a in order:
            sa = self.seqs[a]
            # relocate a request of route a to any position of any route
            for i in range(len(sa)):
                if time.perf_counter() > self.deadline:
                    return False
                node = sa[i]
                rest = sa[:i] + sa[i + 1 :]
                for b in [a] + [t for t in targets if t != a]:
                    base = rest if b == a else self.seqs[b]
                    for p in range(len(base) + 1):
                        if b == a and p == i:
                            continue
                        new = base[:p] + [node] + base[p:]
                        changes = {a: new} if b == a else {a: rest, b: new}
                        if self._try(changes):
                            return True
            # swap with another route
            for i in range(len(sa)):
                if time.perf_counter() > self.deadline:
                    return False
                for b in targets:
                    if b == a:
                        continue
                    sb = self.seqs[b]
                    for j in range(len(sb)):
                        na, nb = list(sa), list(sb)
                        na[i], nb[j] = sb[j], sa[i]
                        if self._try({a: na, b: nb}):
                            return True
            # 2-opt within the route
            for i in range(len(sa) - 1):
                for j in range(i + 2, len(sa) + 1):
                    new = sa[:i] + sa[i:j][::-1] + sa[j:]
                    if self._try({a: new}):
                        return True
            # station insertion / removal
            for p in range(len(sa) + 1):
                if p < len(sa) and sa[p] in self.dec.station_set:
                    if self._try({a: sa[:p] + sa[p + 1 :]}):
                        return True
                    continue
                for v in stations:
                    if self._try({a: sa[:p] + [v] + sa[p:]}):
                        return True
        return False


def solve_heuristic(
    instance: Instance, *, time_limit_s: float = 30.0, rounds: int = 20, seed: int = 0
) -> HeuristicResult | None:
    """Plan with construction + local search (+ ``rounds`` seeded perturbations). ``None`` if it finds nothing."""
    t0 = time.perf_counter()
    deadline = t0 + time_limit_s
    dec = Decoder(instance)
    seqs = None
    if dec.n_r * len(instance.drones) <= GREEDY_MAX_WORK:
        seqs = construct(dec)
    if seqs is None:
        seqs = construct_by_station(dec)
    if seqs is None:
        return None
    search = _Search(dec, seqs, deadline)
    first = search.improved_at - t0
    search.improve()
    best_at = search.improved_at - t0
    best_seqs = [list(s) for s in search.seqs]
    best_val = search.value()
    best_nodes = list(search.nodes)
    rng = np.random.default_rng(seed)
    n_h = len(seqs)
    for _ in range(rounds):
        if time.perf_counter() > deadline or dec.n_r < 2:
            break
        trial = [list(s) for s in best_seqs]
        k = max(1, min(4, dec.n_r // 4))
        for _ in range(k):
            donors = [h for h in range(n_h) if any(x < dec.n_r for x in trial[h])]
            a = donors[int(rng.integers(len(donors)))]
            reqs = [i for i, x in enumerate(trial[a]) if x < dec.n_r]
            node = trial[a].pop(reqs[int(rng.integers(len(reqs)))])
            b = int(rng.integers(n_h))
            trial[b].insert(int(rng.integers(len(trial[b]) + 1)), node)
        if decode_all(dec, trial) is None:
            continue
        search = _Search(dec, trial, deadline)
        search.improve()
        if _better(search.value(), best_val):
            if search.value()[0] < best_val[0] - 1e-9:
                best_at = search.improved_at - t0
            best_val = search.value()
            best_seqs = [list(s) for s in search.seqs]
            best_nodes = list(search.nodes)
    names = instance.node_names
    routes = {d.name: tuple(names[v] for v in best_nodes[h]) for h, d in enumerate(instance.drones)}
    return HeuristicResult(routes, best_val[0], best_val[1], time.perf_counter() - t0, first, best_at)


def lower_bound(instance: Instance) -> float:
    """A cheap valid lower bound on the makespan (metres).

    Every drone flies from its start to some station, and the drone serving request r flies from its start
    to r and on to a station; straight lines are shortest.
    """
    dist = instance.distances()
    stations = list(instance.station_nodes())
    starts = [instance.start_node(h) for h in range(len(instance.drones))]
    bound = max(min(dist[s, v] for v in stations) for s in starts)
    for r in instance.request_nodes():
        back = min(dist[r, v] for v in stations)
        bound = max(bound, min(dist[s, r] for s in starts) + back)
    return float(bound)
