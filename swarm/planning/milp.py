"""The paper's pickup-and-delivery MILP (section 3.3) in ``pydrake.solvers.MathematicalProgram``.

Nomenclature: R requests, H drones (one start node each), V stations, S items; nodes N are ordered requests,
drone starts, stations; E = N x N directed edges (i, j) with length |e| (Euclidean, metres).

Variables, in the paper's order (see :meth:`Layout.variable_index`):

* ``x[e, h]`` binary: drone h flies edge e;
* ``q[e, s]`` integer >= 0: count of item s carried along e (one drone at most flies e, type 2);
* ``z[e, h]`` >= 0: battery of drone h after flying e (normalised, 1 = full);
* ``t[e, h]`` >= 0: legs remaining in h's route after flying e;
* ``T``: the makespan (longest route length, metres), the objective.

Drake's MathematicalProgram has binary and continuous variables but no general integers, so the q block is
declared continuous in Drake and :attr:`PdpModel.integer_indices` records it; the HiGHS backend marks those
columns integer. Integrality of q is in fact never binding (so the all-Drake branch-and-bound, which branches
on binaries only, reaches the same optimum): fix a binary x that admits some real q. A route splits at its
start and station visits into segments whose q values are tied together only by type 3 at the requests in
between. The start segment's q is fixed by type 1 to integers minus integer request counts. In a segment
leaving a station the load of item s on its k-th leg is ``L_s - c_{s,k}`` (c: cumulative integer counts), so
every real solution has ``L_s >= D_s = max(0, max_k c_{s,k})``, an integer; choosing ``L_s = D_s`` keeps every
leg non-negative and, the weights being positive, lowers every leg's weight, so capacity still holds. The
same x is thus feasible with integer q and the objective depends on x only. ``tests/test_planning.py`` checks
it on instances where q matters (integer vs continuous q give the same optimum).

Typos of the paper mended here: type 6 reads ``= 0``; types 9 and 11 sum over the edges leaving v; type 9
divides the leg length by max_range; the first-leg and station battery bounds are multiplied by x (as written
they would force ``z <= c - |e|/R`` on unused far edges too, which contradicts z >= 0); the type 10 bound is
replaced by one valid for any number of stations (:func:`leg_bound`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from swarm.planning.instance import Instance

BLOCKS = ("x", "q", "z", "t", "T", "w")

#: every restriction group, in the order they are added; the names are what ``skip`` accepts
RESTRICTIONS = (
    "bounds",
    "self_loops",
    "no_flights_into_starts",
    "battery_first_leg",
    "battery_after_station",
    "no_departure_from_other_starts",
    "type0",
    "type1",
    "type2",
    "type3",
    "type4",
    "type5",
    "type6",
    "type7",
    "type8",
    "type9",
    "type10",
    "type11",
    "type12",
    "type13",
    "additional_limits",
    "extra_cuts",
    "battery_reach",
    "symmetry",
    "dp_bound",
)

#: our strengthenings (not in the paper); ``build_model(instance, skip=STRENGTHENINGS)`` is the paper's model
#: as written (types 0-13, the preamble and the paper's additional limits). Each keeps the optimum:
#:
#: * ``extra_cuts``: edge-range and per-edge makespan cuts, T >= a combinatorial bound (:func:`add_extra_cuts`);
#: * ``battery_reach``: the battery on arriving at a request still reaches a station (:func:`add_battery_reach`);
#: * ``symmetry``: identical drones (same start, charge, load, capacity, range) ordered by route length;
#: * ``dp_bound``: T >= the optimum of the subset-DP relaxation (:mod:`swarm.planning.subset_dp`).
STRENGTHENINGS = ("extra_cuts", "battery_reach", "symmetry", "dp_bound")


@dataclass(frozen=True)
class Layout:
    """Sizes of the variable blocks; maps (block, i, j, k) to a position in the decision vector."""

    n_nodes: int
    n_drones: int
    n_items: int
    timed: bool = False  # time objective: one charge variable w[h] per drone after T

    @property
    def edges(self) -> int:
        return self.n_nodes * self.n_nodes

    @property
    def block_sizes(self) -> dict[str, int]:
        e = self.edges
        return {
            "x": e * self.n_drones,
            "q": e * self.n_items,
            "z": e * self.n_drones,
            "t": e * self.n_drones,
            "T": 1,
            "w": self.n_drones if self.timed else 0,
        }

    @property
    def num_vars(self) -> int:
        return sum(self.block_sizes.values())

    def block_start(self, block: str) -> int:
        start = 0
        for name in BLOCKS:
            if name == block:
                return start
            start += self.block_sizes[name]
        raise KeyError(f"unknown block {block!r}; use one of {BLOCKS}")

    def variable_index(self, block: str, i: int = 0, j: int = 0, k: int = 0) -> int:
        """Position of a variable in the decision vector (all indices 0-based).

        Args:
            block: ``"x"``, ``"q"``, ``"z"``, ``"t"`` or ``"T"``.
            i: Tail node of the edge (requests, then drone starts, then stations).
            j: Head node of the edge.
            k: Drone (blocks x, z, t) or item (block q).

        The blocks follow each other in the order x, q, z, t, T; each holds one N x N sub-block per drone
        (or item), and a sub-block lists the matrix ``[i, j]`` in column-major order, so
        ``index = block_start + k*N*N + j*N + i``. For one request, one drone, one item and one station
        the x block is x11, x21, x31, x12, x22, x32, x13, x23, x33 (1-based, as in the paper).
        """
        n = self.n_nodes
        if block == "T":
            return self.block_start("T")
        if block == "w":
            if not (self.timed and 0 <= k < self.n_drones):
                raise IndexError(f"(w, {k}) is outside the charge block")
            return self.block_start("w") + k
        count = self.n_items if block == "q" else self.n_drones
        if not (0 <= i < n and 0 <= j < n and 0 <= k < count):
            raise IndexError(f"({block}, {i}, {j}, {k}) is outside the {n}-node, {count}-wide block")
        return self.block_start(block) + k * n * n + j * n + i


def leg_bound(instance: Instance) -> int:
    """Upper bound on ``t`` for type 10: the most legs minus one any route can have.

    Every leg enters a request or a station (nobody flies into a start). A request is entered once in the whole
    plan (type 4). A station is entered from a request (at most |R| such legs in all, each request being left
    once), from its own drone's start (one leg) or from another station; type 2 lets each of the
    |V|(|V|-1) station-to-station edges be flown once in the whole plan and self-loops are excluded. So a route
    has at most ``L = |R| + |R| + 1 + |V|(|V|-1)`` legs. Type 11 makes t decrease by one per departure along
    the walk and type 10 with t >= 0 forces the last leg to t = 0, so the largest t (on the first leg) is
    ``L - 1``. The bound therefore never cuts off a route the other restrictions allow. The paper's
    ``2|R| + |V|`` equals this for |V| <= 2 and is too small from |V| = 3 on.
    """
    n_r, n_v = len(instance.requests), len(instance.stations)
    return 2 * n_r + n_v * (n_v - 1)


@dataclass
class PdpModel:
    """The MathematicalProgram with bookkeeping: its variables, constraint bindings per restriction group."""

    instance: Instance
    layout: Layout
    prog: object
    variables: np.ndarray
    dist: np.ndarray
    leg_bound: int
    skipped: frozenset[str]
    constraints: dict[str, list] = field(default_factory=dict)
    integer_indices: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    #: leg cost of the objective per drone: metres (the paper's), or seconds with the time objective
    cost: tuple[np.ndarray, ...] = ()
    #: seconds per battery fraction charged, per drone (time objective)
    charge_rate: tuple[float, ...] = ()
    #: lower bound on T in its unit per metre of a distance bound (1, or 1 / cruise speed)
    per_metre: float = 1.0
    dp: object = None
    dp_time_limit_s: float = 30.0

    def variable_index(self, block: str, i: int = 0, j: int = 0, k: int = 0) -> int:
        """See :meth:`Layout.variable_index`."""
        return self.layout.variable_index(block, i, j, k)

    # -- helpers used by the restriction functions -------------------------------------------------------
    def _add_rows(
        self, group: str, rows: list[dict[int, float]], lb: Iterable[float], ub: Iterable[float]
    ) -> None:
        """Add ``lb <= A v <= ub`` for the given sparse rows (dicts index -> coefficient) under ``group``."""
        lb = np.asarray(list(lb), dtype=float)
        ub = np.asarray(list(ub), dtype=float)
        if not rows:
            self.constraints.setdefault(group, [])
            return
        cols = sorted({c for row in rows for c in row})
        where = {c: n for n, c in enumerate(cols)}
        r_idx, c_idx, vals = [], [], []
        for r, row in enumerate(rows):
            for c, v in row.items():
                r_idx.append(r)
                c_idx.append(where[c])
                vals.append(v)
        a = sp.csc_matrix((vals, (r_idx, c_idx)), shape=(len(rows), len(cols)))
        a.sum_duplicates()
        binding = self.prog.AddLinearConstraint(a, lb, ub, self.variables[cols])
        self.constraints.setdefault(group, []).append(binding)

    def x(self, i: int, j: int, h: int) -> int:
        return self.layout.variable_index("x", i, j, h)

    def q(self, i: int, j: int, s: int) -> int:
        return self.layout.variable_index("q", i, j, s)

    def z(self, i: int, j: int, h: int) -> int:
        return self.layout.variable_index("z", i, j, h)

    def t(self, i: int, j: int, h: int) -> int:
        return self.layout.variable_index("t", i, j, h)

    @property
    def T(self) -> int:
        return self.layout.variable_index("T")

    def w(self, h: int) -> int:
        return self.layout.variable_index("w", k=h)

    @property
    def num_constraint_rows(self) -> int:
        return sum(b.evaluator().num_constraints() for group in self.constraints.values() for b in group)


INF = float("inf")


# --- restrictions before the numbered types (the paper's preamble) ------------------------------------------
def add_bounds(m: PdpModel) -> None:
    """0 <= x <= 1 (binary), q >= 0, z >= 0, t >= 0, T >= 0."""
    lay = m.layout
    lo = lay.block_start("q")
    m.constraints["bounds"] = [m.prog.AddBoundingBoxConstraint(0.0, INF, m.variables[lo:])]


def add_self_loops(m: PdpModel) -> None:
    """x[(v, v), h] <= 0 for every node v and drone h."""
    n = m.layout.n_nodes
    rows = [{m.x(v, v, h): 1.0} for h in range(m.layout.n_drones) for v in range(n)]
    m._add_rows("self_loops", rows, [-INF] * len(rows), [0.0] * len(rows))


def add_no_flights_into_starts(m: PdpModel) -> None:
    """x[(v', s), h] <= 0 for every start node s, node v' and drone h (nobody flies into a start)."""
    inst, n = m.instance, m.layout.n_nodes
    rows = [
        {m.x(v, inst.start_node(g), h): 1.0}
        for h in range(m.layout.n_drones)
        for g in range(m.layout.n_drones)
        for v in range(n)
    ]
    m._add_rows("no_flights_into_starts", rows, [-INF] * len(rows), [0.0] * len(rows))


def add_battery_first_leg(m: PdpModel) -> None:
    """z[(s_h, v'), h] <= (c_h - |e|/R_h) x[(s_h, v'), h]: the first leg leaves with the initial charge."""
    inst, n = m.instance, m.layout.n_nodes
    rows = []
    for h, d in enumerate(inst.drones):
        s = inst.start_node(h)
        for v in range(n):
            rows.append({m.z(s, v, h): 1.0, m.x(s, v, h): -(d.charge - m.dist[s, v] / d.max_range_m)})
    m._add_rows("battery_first_leg", rows, [-INF] * len(rows), [0.0] * len(rows))


def add_battery_after_station(m: PdpModel) -> None:
    """z[(v, v'), h] <= (1 - |e|/R_h) x[(v, v'), h] for stations v: a drone leaves a station full."""
    inst, n = m.instance, m.layout.n_nodes
    rows = []
    for h, d in enumerate(inst.drones):
        for v in inst.station_nodes():
            for w in range(n):
                rows.append({m.z(v, w, h): 1.0, m.x(v, w, h): -(1.0 - m.dist[v, w] / d.max_range_m)})
    m._add_rows("battery_after_station", rows, [-INF] * len(rows), [0.0] * len(rows))


def add_no_departure_from_other_starts(m: PdpModel) -> None:
    """x[(s_h, v'), h'] <= 0 for h' != h: no drone leaves another drone's start."""
    inst, n = m.instance, m.layout.n_nodes
    rows = [
        {m.x(inst.start_node(h), v, g): 1.0}
        for h in range(len(inst.drones))
        for g in range(len(inst.drones))
        if g != h
        for v in range(n)
    ]
    m._add_rows("no_departure_from_other_starts", rows, [-INF] * len(rows), [0.0] * len(rows))


# --- the numbered types ---------------------------------------------------------------------------------------
def add_type0(m: PdpModel) -> None:
    """Type 0: sum_{v'} x[(s_h, v'), h] <= 1, each drone leaves its start in one direction at most."""
    inst, n = m.instance, m.layout.n_nodes
    rows = [{m.x(inst.start_node(h), v, h): 1.0 for v in range(n)} for h in range(len(inst.drones))]
    m._add_rows("type0", rows, [-INF] * len(rows), [1.0] * len(rows))


def add_type1(m: PdpModel) -> None:
    """Type 1: q[(s_h, v'), s] = load_h(s) x[(s_h, v'), h], a drone leaves its start with its initial load."""
    inst, n = m.instance, m.layout.n_nodes
    load = inst.initial_load()
    rows = []
    for h in range(len(inst.drones)):
        st = inst.start_node(h)
        for s in range(len(inst.items)):
            for v in range(n):
                row = {m.q(st, v, s): 1.0}
                if load[h, s]:
                    row[m.x(st, v, h)] = -float(load[h, s])
                rows.append(row)
    m._add_rows("type1", rows, [0.0] * len(rows), [0.0] * len(rows))


def add_type2(m: PdpModel) -> None:
    """Type 2: sum_h x[e, h] <= 1, no edge is flown twice in the whole plan."""
    n, nh = m.layout.n_nodes, m.layout.n_drones
    rows = [{m.x(i, j, h): 1.0 for h in range(nh)} for j in range(n) for i in range(n)]
    m._add_rows("type2", rows, [-INF] * len(rows), [1.0] * len(rows))


def add_type3(m: PdpModel) -> None:
    """Type 3: sum_in q[., s] - sum_out q[., s] = count of item s at request r (deliveries positive)."""
    inst, n = m.instance, m.layout.n_nodes
    demand = inst.demand()
    rows, rhs = [], []
    for r in inst.request_nodes():
        for s in range(len(inst.items)):
            row: dict[int, float] = {}
            for v in range(n):
                if v == r:
                    continue
                row[m.q(v, r, s)] = 1.0
                row[m.q(r, v, s)] = -1.0
            rows.append(row)
            rhs.append(float(demand[r, s]))
    m._add_rows("type3", rows, rhs, rhs)


def add_type4(m: PdpModel) -> None:
    """Type 4: sum_h sum_in x = sum_h sum_out x = 1 at every request (visited once in the whole plan)."""
    inst, n, nh = m.instance, m.layout.n_nodes, m.layout.n_drones
    rows = []
    for r in inst.request_nodes():
        rows.append({m.x(v, r, h): 1.0 for h in range(nh) for v in range(n)})
        rows.append({m.x(r, v, h): 1.0 for h in range(nh) for v in range(n)})
    m._add_rows("type4", rows, [1.0] * len(rows), [1.0] * len(rows))


def add_type5(m: PdpModel) -> None:
    """Type 5: sum_s q[e, s] weight(s) - sum_h x[e, h] capacity(h) <= 0 on every edge."""
    inst, n = m.instance, m.layout.n_nodes
    w = inst.weights()
    rows = []
    for j in range(n):
        for i in range(n):
            row = {m.q(i, j, s): float(w[s]) for s in range(len(w))}
            for h, d in enumerate(inst.drones):
                row[m.x(i, j, h)] = -d.capacity_kg
            rows.append(row)
    m._add_rows("type5", rows, [-INF] * len(rows), [0.0] * len(rows))


def add_type6(m: PdpModel) -> None:
    """Type 6: sum_in x[., h] - sum_out x[., h] = 0 at every request, per drone (arrive iff leave)."""
    inst, n = m.instance, m.layout.n_nodes
    rows = []
    for r in inst.request_nodes():
        for h in range(len(inst.drones)):
            row: dict[int, float] = {}
            for v in range(n):
                if v != r:
                    row[m.x(v, r, h)] = 1.0
                    row[m.x(r, v, h)] = -1.0
            rows.append(row)
    m._add_rows("type6", rows, [0.0] * len(rows), [0.0] * len(rows))


def add_type7(m: PdpModel) -> None:
    """Type 7: sum_out x[., h] - sum_in x[., h] <= 0 at every station (arrive at least as often as leave)."""
    inst, n = m.instance, m.layout.n_nodes
    rows = []
    for h in range(len(inst.drones)):
        for v in inst.station_nodes():
            row: dict[int, float] = {}
            for w in range(n):
                if w != v:
                    row[m.x(v, w, h)] = 1.0
                    row[m.x(w, v, h)] = -1.0
            rows.append(row)
    m._add_rows("type7", rows, [-INF] * len(rows), [0.0] * len(rows))


def add_type8(m: PdpModel) -> None:
    """Type 8: z[e, h] <= x[e, h] * maxcharge(h) (maxcharge = 1, the battery being normalised)."""
    n = m.layout.n_nodes
    rows = [
        {m.z(i, j, h): 1.0, m.x(i, j, h): -1.0}
        for h in range(m.layout.n_drones)
        for j in range(n)
        for i in range(n)
    ]
    m._add_rows("type8", rows, [-INF] * len(rows), [0.0] * len(rows))


def add_type9(m: PdpModel) -> None:
    """Type 9: sum_in z[., h] - sum_out z[., h] = sum_out x[., h] |e| / R_h at every request."""
    inst, n = m.instance, m.layout.n_nodes
    rows = []
    for h, d in enumerate(inst.drones):
        for r in inst.request_nodes():
            row: dict[int, float] = {}
            for v in range(n):
                if v == r:
                    continue
                row[m.z(v, r, h)] = 1.0
                row[m.z(r, v, h)] = -1.0
                row[m.x(r, v, h)] = -m.dist[r, v] / d.max_range_m
            rows.append(row)
    m._add_rows("type9", rows, [0.0] * len(rows), [0.0] * len(rows))


def add_type10(m: PdpModel) -> None:
    """Type 10: t[e, h] <= x[e, h] M with M = :func:`leg_bound` (t lives on flown edges only)."""
    n, big_m = m.layout.n_nodes, float(m.leg_bound)
    rows = [
        {m.t(i, j, h): 1.0, m.x(i, j, h): -big_m}
        for h in range(m.layout.n_drones)
        for j in range(n)
        for i in range(n)
    ]
    m._add_rows("type10", rows, [-INF] * len(rows), [0.0] * len(rows))


def add_type11(m: PdpModel) -> None:
    """Type 11: sum_in t[., h] - sum_out t[., h] = sum_out x[., h] at every request and station.

    Summed over a set of edges not reaching the start this is 0 = number of its legs, so every flown edge
    is connected to the drone's start: no subtours.
    """
    inst, n = m.instance, m.layout.n_nodes
    rows = []
    for h in range(len(inst.drones)):
        for v in list(inst.request_nodes()) + list(inst.station_nodes()):
            row: dict[int, float] = {}
            for w in range(n):
                if w == v:
                    continue
                row[m.t(w, v, h)] = 1.0
                row[m.t(v, w, h)] = -1.0
                row[m.x(v, w, h)] = -1.0
            rows.append(row)
    m._add_rows("type11", rows, [0.0] * len(rows), [0.0] * len(rows))


def add_type12(m: PdpModel) -> None:
    """Type 12: sum_e x[e, h] |e| - T <= 0 for every drone (T is the makespan).

    With the time objective |e| is the leg's seconds (:meth:`Instance.leg_seconds`) and the drone's charging
    time ``rate_h w_h`` joins the sum, with ``w_h >= sum_e x[e, h] |e| / R_h - c_h`` the charge it takes in
    total (battery fractions; :func:`swarm.planning.instance.route_seconds` charges exactly that when every
    station charges at the same power, the slowest station's power is used otherwise).
    """
    n = m.layout.n_nodes
    rows, charge_rows = [], []
    for h in range(m.layout.n_drones):
        cost = m.cost[h]
        row = {m.x(i, j, h): float(cost[i, j]) for j in range(n) for i in range(n) if cost[i, j] > 0}
        row[m.T] = -1.0
        if m.layout.timed and m.charge_rate[h] > 0:
            row[m.w(h)] = m.charge_rate[h]
            d = m.instance.drones[h]
            crow = {m.x(i, j, h): float(m.dist[i, j] / d.max_range_m) for j in range(n) for i in range(n)}
            crow[m.w(h)] = -1.0
            charge_rows.append((crow, d.charge))
        rows.append(row)
    m._add_rows("type12", rows, [-INF] * len(rows), [0.0] * len(rows))
    if charge_rows:
        m._add_rows(
            "type12", [r for r, _ in charge_rows], [-INF] * len(charge_rows), [c for _, c in charge_rows]
        )


def add_type13(m: PdpModel) -> None:
    """Type 13: sum_{v'} x[(s_h, v'), h] >= 1, every drone moves (a zero-length move to a station counts)."""
    inst, n = m.instance, m.layout.n_nodes
    rows = [{m.x(inst.start_node(h), v, h): 1.0 for v in range(n)} for h in range(len(inst.drones))]
    m._add_rows("type13", rows, [1.0] * len(rows), [INF] * len(rows))


def add_additional_limits(m: PdpModel) -> None:
    """The paper's initial cuts on legs leaving a drone's start, as x[(s_h, v'), h] <= 0.

    * charge: the drone's initial charge does not reach v' (and, v' being a request, a station after it:
      every route ends at a station and the straight line is shortest);
    * delivery: v' delivers an item the drone's initial load does not hold (enough of);
    * pickup: after serving v' the drone's load would weigh more than its capacity.

    They hold for every integer solution, so they never change the optimum; they tighten the relaxation.
    """
    inst = m.instance
    load = inst.initial_load()
    demand = inst.demand()
    w = inst.weights()
    stations = list(inst.station_nodes())
    rows = []
    for h, d in enumerate(inst.drones):
        s = inst.start_node(h)
        budget = d.charge * d.max_range_m
        for v in stations:
            if m.dist[s, v] > budget + 1e-9:
                rows.append({m.x(s, v, h): 1.0})
        for r in inst.request_nodes():
            back = min(m.dist[r, v] for v in stations)
            after = load[h] - demand[r]
            if (
                m.dist[s, r] + back > budget + 1e-9
                or (after < 0).any()
                or (len(w) and float(after @ w) > d.capacity_kg + 1e-9)
            ):
                rows.append({m.x(s, r, h): 1.0})
    m._add_rows("additional_limits", rows, [-INF] * len(rows), [0.0] * len(rows))


def add_extra_cuts(m: PdpModel) -> None:
    """Valid inequalities beyond the paper (they never change the optimum; they tighten the relaxation).

    With ``back(j)`` the distance from j to its nearest station (0 for a station) and the triangle inequality:

    * edge range: drone h reaches node i with at most ``budget(i)`` metres of range left (R at a station,
      c R at its start, ``max(c R - |s_h i|, R - min_v |v i|)`` at a request), so it can fly (i, j) only if
      ``budget(i) >= |i j| + back(j)``; otherwise ``x[(i, j), h] <= 0``;
    * makespan per edge: a route flying (i, j) is at least ``|s_h i| + |i j| + back(j)`` long, so
      ``T >= (|s_h i| + |i j| + back(j)) x[(i, j), h]``;
    * T is at least the combinatorial bound :func:`swarm.planning.heuristic.lower_bound`.
    """
    from swarm.planning.heuristic import lower_bound

    inst, n, dist = m.instance, m.layout.n_nodes, m.dist
    stations = list(inst.station_nodes())
    station_set = set(stations)
    n_r = len(inst.requests)
    back = [0.0 if i in station_set else min(dist[i, v] for v in stations) for i in range(n)]
    makespan_rows, zero_rows = [], []
    for h, d in enumerate(inst.drones):
        s = inst.start_node(h)
        big_r = d.max_range_m
        for i in range(n):
            if i in station_set:
                budget = big_r
            elif i == s:
                budget = d.charge * big_r
            elif i < n_r:
                budget = max(d.charge * big_r - dist[s, i], big_r - min(dist[v, i] for v in stations))
            else:
                continue  # another drone's start: never left by h
            for j in range(n):
                if i == j:
                    continue
                if budget < dist[i, j] + back[j] - 1e-9:
                    zero_rows.append({m.x(i, j, h): 1.0})
                else:
                    length = float(dist[s, i] + dist[i, j] + back[j]) * m.per_metre
                    makespan_rows.append({m.x(i, j, h): length, m.T: -1.0})
    rows = zero_rows + makespan_rows
    lo = [-INF] * len(rows)
    hi = [0.0] * len(rows)
    rows.append({m.T: 1.0})
    lo.append(lower_bound(inst) * m.per_metre)
    hi.append(INF)
    m._add_rows("extra_cuts", rows, lo, hi)


def add_battery_reach(m: PdpModel) -> None:
    """z[(i, r), h] >= (back(r) / R_h) x[(i, r), h] for requests r: arriving at a request, the battery still
    reaches the nearest station (it is recharged nowhere else and straight lines are shortest), and
    z[(i, j), h] <= (budget(i) - |ij|) / R_h x[(i, j), h] with budget(i) the range h can have left at i (R at a
    station, c R at its start)."""
    inst, n, dist = m.instance, m.layout.n_nodes, m.dist
    stations = list(inst.station_nodes())
    rows, lo, hi = [], [], []
    for h, d in enumerate(inst.drones):
        s = inst.start_node(h)
        for r in inst.request_nodes():
            back = min(dist[r, v] for v in stations) / d.max_range_m
            for i in range(n):
                if i != r and back > 0:
                    rows.append({m.z(i, r, h): 1.0, m.x(i, r, h): -back})
                    lo.append(0.0)
                    hi.append(INF)
        for j in range(n):
            if j != s:
                rows.append(
                    {m.z(s, j, h): 1.0, m.x(s, j, h): -max(0.0, d.charge - dist[s, j] / d.max_range_m)}
                )
                lo.append(-INF)
                hi.append(0.0)
    m._add_rows("battery_reach", rows, lo, hi)


def identical_drone_pairs(instance: Instance) -> list[tuple[int, int]]:
    """Consecutive pairs (h, g), h < g, of interchangeable drones (same start, charge, load, capacity, range
    and, for the time objective, energy and airborne state)."""
    groups: dict[tuple, list[int]] = {}
    for h, d in enumerate(instance.drones):
        key = (d.start, d.charge, tuple(sorted(d.load.items())), d.capacity_kg, d.max_range_m)
        key += (d.battery_energy_j, d.airborne)
        groups.setdefault(key, []).append(h)
    return [(g[k], g[k + 1]) for g in groups.values() for k in range(len(g) - 1)]


def add_symmetry(m: PdpModel) -> None:
    """Symmetry breaking: for interchangeable drones h < g (:func:`identical_drone_pairs`), route cost of h >=
    route cost of g. Swapping two such drones' routes maps plans onto plans of equal makespan, so some optimum
    satisfies the ordering."""
    n = m.layout.n_nodes
    rows = []
    for h, g in identical_drone_pairs(m.instance):
        row = {m.x(i, j, h): float(m.cost[h][i, j]) for j in range(n) for i in range(n) if m.cost[h][i, j]}
        for j in range(n):
            for i in range(n):
                if m.cost[g][i, j]:
                    row[m.x(i, j, g)] = -float(m.cost[g][i, j])
        rows.append(row)
    m._add_rows("symmetry", rows, [0.0] * len(rows), [INF] * len(rows))


def add_dp_bound(m: PdpModel) -> None:
    """T >= the optimum of the subset-DP relaxation (distance objective; with the time objective its metres
    over the cruise speed), when the instance is small enough for it (:data:`subset_dp.MAX_REQUESTS`)."""
    from swarm.planning.subset_dp import solve_subset_dp

    if m.dp is None:
        m.dp = solve_subset_dp(m.instance, time_limit_s=m.dp_time_limit_s)
    if m.dp is None or m.dp.bound is None:
        m._add_rows("dp_bound", [], [], [])
        return
    m._add_rows("dp_bound", [{m.T: 1.0}], [m.dp.bound * m.per_metre], [INF])


ADDERS: Mapping[str, Callable[[PdpModel], None]] = {
    "bounds": add_bounds,
    "self_loops": add_self_loops,
    "no_flights_into_starts": add_no_flights_into_starts,
    "battery_first_leg": add_battery_first_leg,
    "battery_after_station": add_battery_after_station,
    "no_departure_from_other_starts": add_no_departure_from_other_starts,
    "type0": add_type0,
    "type1": add_type1,
    "type2": add_type2,
    "type3": add_type3,
    "type4": add_type4,
    "type5": add_type5,
    "type6": add_type6,
    "type7": add_type7,
    "type8": add_type8,
    "type9": add_type9,
    "type10": add_type10,
    "type11": add_type11,
    "type12": add_type12,
    "type13": add_type13,
    "additional_limits": add_additional_limits,
    "extra_cuts": add_extra_cuts,
    "battery_reach": add_battery_reach,
    "symmetry": add_symmetry,
    "dp_bound": add_dp_bound,
}


def build_model(
    instance: Instance, *, skip: Iterable[str] = (), big_m: int | None = None, dp_time_limit_s: float = 30.0
) -> PdpModel:
    """Build the MILP of ``instance``.

    Args:
        instance: The instance.
        skip: Restriction groups (names in :data:`RESTRICTIONS`) to leave out, for tests.
        big_m: Override the type 10 bound (default :func:`leg_bound`), for tests.
        dp_time_limit_s: Budget of the subset DP behind ``dp_bound`` (it is left out when over budget).

    Returns:
        The :class:`PdpModel`; ``model.prog`` minimises T.
    """
    from pydrake.solvers import MathematicalProgram

    skip = frozenset(skip)
    unknown = skip - set(RESTRICTIONS)
    if unknown:
        raise ValueError(f"unknown restriction group(s) {sorted(unknown)}; use {RESTRICTIONS}")
    timed = instance.timing is not None
    lay = Layout(instance.n_nodes, len(instance.drones), len(instance.items), timed)
    prog = MathematicalProgram()
    e = lay.edges
    parts = [prog.NewBinaryVariables(e * lay.n_drones, "x")]
    if lay.n_items:
        parts.append(prog.NewContinuousVariables(e * lay.n_items, "q"))
    parts += [
        prog.NewContinuousVariables(e * lay.n_drones, "z"),
        prog.NewContinuousVariables(e * lay.n_drones, "t"),
        prog.NewContinuousVariables(1, "T"),
    ]
    if timed:
        parts.append(prog.NewContinuousVariables(lay.n_drones, "w"))
    variables = np.concatenate(parts)
    qs = lay.block_start("q")
    model = PdpModel(
        instance=instance,
        layout=lay,
        prog=prog,
        variables=variables,
        dist=instance.distances(),
        leg_bound=leg_bound(instance) if big_m is None else int(big_m),
        skipped=skip,
        integer_indices=np.arange(qs, qs + lay.block_sizes["q"]),
    )
    model.dp_time_limit_s = float(dp_time_limit_s)
    dist = model.dist
    if timed:
        model.cost = tuple(instance.leg_seconds(h) for h in range(lay.n_drones))
        model.charge_rate = tuple(instance.charge_seconds_per_fraction(h) for h in range(lay.n_drones))
        model.per_metre = instance.timing.path_factor / instance.timing.cruise_speed_m_s
    else:
        model.cost = tuple(dist for _ in range(lay.n_drones))
    for name in RESTRICTIONS:
        if name not in skip:
            ADDERS[name](model)
    prog.AddLinearCost(np.ones(1), 0.0, variables[model.T : model.T + 1])
    return model


# --- between routes and variable values -------------------------------------------------------------------
class RouteExtractionError(ValueError):
    """The flown edges of a drone do not form one walk from its start (a solution of a relaxed model)."""


def routes_from_solution(model: PdpModel, values: np.ndarray) -> dict[str, tuple[str, ...]]:
    """Turn x values into routes (node names), one Eulerian walk per drone from its start.

    Raises:
        RouteExtractionError: A drone's edges are not one walk starting at its start.
    """
    inst, n = model.instance, model.layout.n_nodes
    names = inst.node_names
    routes: dict[str, tuple[str, ...]] = {}
    for h, d in enumerate(inst.drones):
        lo = model.layout.variable_index("x", 0, 0, h)
        xh = np.asarray(values[lo : lo + n * n]).reshape(n, n, order="F") > 0.5  # [i, j]
        out_edges: dict[int, list[int]] = {}
        for i, j in zip(*np.nonzero(xh)):
            out_edges.setdefault(int(i), []).append(int(j))
        for lst in out_edges.values():
            lst.sort(reverse=True)
        start = inst.start_node(h)
        total = int(xh.sum())
        # Hierholzer's algorithm for a directed Eulerian trail from the start
        stack, walk = [start], []
        pending = {k: list(v) for k, v in out_edges.items()}
        while stack:
            top = stack[-1]
            if pending.get(top):
                stack.append(pending[top].pop())
            else:
                walk.append(stack.pop())
        walk.reverse()
        flown = sorted(zip(walk[:-1], walk[1:]))
        if len(walk) - 1 != total or flown != sorted((int(i), int(j)) for i, j in zip(*np.nonzero(xh))):
            raise RouteExtractionError(
                f"drone {d.name}: its {total} flown edges do not form one walk from its start"
            )
        routes[d.name] = tuple(names[v] for v in walk)
    return routes


def segment_loads(instance: Instance, route: list[int], h: int) -> list[np.ndarray]:
    """Item counts carried on each leg of a route (node indices): the initial load on the start segment,
    and after each station the least load that serves the segment up to the next station."""
    n_r = len(instance.requests)
    stations = set(instance.station_nodes())
    demand = instance.demand()
    n_s = len(instance.items)
    loads: list[np.ndarray] = []
    k = 0
    legs = len(route) - 1
    current = instance.initial_load()[h].astype(float)
    while k < legs:
        # segment: legs k .. until arriving at a station
        seg_end = k
        while route[seg_end + 1] not in stations:
            seg_end += 1
        reqs = [route[m] for m in range(k + 1, seg_end + 1) if route[m] < n_r]
        cum = np.cumsum([demand[r] for r in reqs], axis=0) if reqs else np.zeros((0, n_s))
        if k > 0:  # leaving a station: least load
            current = np.maximum(0, cum.max(axis=0)) if len(cum) else np.zeros(n_s)
        carried = current.copy()
        loads.append(carried.copy())
        for m in range(k + 1, seg_end + 1):
            node = route[m]
            if node < n_r:
                carried = carried - demand[node]
            loads.append(carried.copy())
        k = seg_end + 1
    return loads


def solution_from_routes(model: PdpModel, routes: Mapping[str, tuple[str, ...]]) -> np.ndarray:
    """A full variable vector (x, q, z, t, T) realising the given routes (used as a MILP warm start)."""
    inst = model.instance
    index = {name: i for i, name in enumerate(inst.node_names)}
    stations = set(inst.station_nodes())
    vals = np.zeros(model.layout.num_vars)
    makespan = 0.0
    for h, d in enumerate(inst.drones):
        route = [index[v] for v in routes[d.name]]
        legs = len(route) - 1
        loads = segment_loads(inst, route, h)
        battery = d.charge
        length = 0.0
        consumed = 0.0
        for k in range(legs):
            i, j = route[k], route[k + 1]
            if i in stations:
                battery = 1.0
            battery -= model.dist[i, j] / d.max_range_m
            consumed += model.dist[i, j] / d.max_range_m
            length += model.cost[h][i, j]
            vals[model.x(i, j, h)] = 1.0
            vals[model.z(i, j, h)] = max(battery, 0.0)
            vals[model.t(i, j, h)] = legs - 1 - k
            for s in range(model.layout.n_items):
                vals[model.q(i, j, s)] = loads[k][s]
        if model.layout.timed:
            w = max(0.0, consumed - d.charge)
            vals[model.w(h)] = w
            length += model.charge_rate[h] * w
        makespan = max(makespan, length)
    vals[model.T] = makespan
    return vals
