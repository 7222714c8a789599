"""Pickup-and-delivery instances and plans: JSON <-> frozen dataclasses, validation, pre-checks.

Instance JSON (the exact interface outside tools rely on; keys beginning with ``_`` are ignored)::

    {"name": "example",
     "items": {"medkit": {"weight": 0.5}, "water": {"weight": 1.0}},
     "drones": [{"name": "q1", "start": [0, 0], "capacity": 2.0, "max_range": 1600.0,
                 "charge": 0.9, "load": {"medkit": 1}}],
     "stations": [{"name": "truck1", "position": [100, 50]}],
     "requests": [{"name": "r1", "position": [40, 80], "items": {"medkit": 1}},
                  {"name": "r2", "position": [90, 10], "items": {"water": -1}}]}

Weights and capacity are in kg, positions and ``max_range`` in metres, ``charge`` is the battery fraction
(1 = full). A request's item counts are deliveries when positive and pickups when negative. Every station
(a ground vehicle: charger and supply truck) recharges a drone fully and loads or unloads any item.

Nodes are ordered as in the paper: requests, then drone starts (a start node carries its drone's name),
then stations.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from swarm.errors import SwarmInputError

PLAN_STATUSES = ("optimal", "feasible", "infeasible", "unknown")
MAX_COUNT = 1_000_000  # items of one kind at one node


@dataclass(frozen=True)
class Item:
    """An item kind; ``weight_kg`` > 0 per unit."""

    name: str
    weight_kg: float


@dataclass(frozen=True)
class Drone:
    """A quadrotor: start position, payload capacity, range on a full battery, initial charge and load."""

    name: str
    start: tuple[float, ...]
    capacity_kg: float
    max_range_m: float
    charge: float = 1.0
    load: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))


@dataclass(frozen=True)
class Station:
    """A ground vehicle: recharges drones fully and supplies or takes any item."""

    name: str
    position: tuple[float, ...]


@dataclass(frozen=True)
class Request:
    """A site to visit once; ``items`` maps item -> count (positive: delivery, negative: pickup)."""

    name: str
    position: tuple[float, ...]
    items: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))


def _check_keys(obj: Any, where: str, allowed: set[str], required: set[str]) -> dict[str, Any]:
    if not isinstance(obj, Mapping):
        raise SwarmInputError(where, f"expected an object, got {type(obj).__name__}", "write a JSON object")
    data = {k: v for k, v in obj.items() if not (isinstance(k, str) and k.startswith("_"))}
    for key in data:
        if key not in allowed:
            raise SwarmInputError(
                f"{where}.{key}", "unknown key", f"use one of {sorted(allowed)} (or prefix it with '_')"
            )
    for key in sorted(required):
        if key not in data:
            raise SwarmInputError(f"{where}.{key}", "missing", "add it")
    return data


def _number(
    value: Any, where: str, *, lo: float | None = None, lo_open: bool = False, hi: float | None = None
):
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SwarmInputError(where, f"expected a finite number, got {value!r}", "write a number")
    value = float(value)
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise SwarmInputError(
            where, f"{value:g} is out of range", f"use a value {'>' if lo_open else '>='} {lo:g}"
        )
    if hi is not None and value > hi:
        raise SwarmInputError(where, f"{value:g} is out of range", f"use a value <= {hi:g}")
    return value


def _name(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise SwarmInputError(where, f"expected a non-empty name, got {value!r}", "write a string")
    return value


def _position(value: Any, where: str) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) not in (2, 3):
        raise SwarmInputError(
            where, f"expected [x, y] or [x, y, z] in metres, got {value!r}", "write 2 or 3 numbers"
        )
    return tuple(_number(v, f"{where}[{i}]") for i, v in enumerate(value))


def _counts(value: Any, where: str, items: Mapping[str, Item], *, nonneg: bool) -> Mapping[str, int]:
    if not isinstance(value, Mapping):
        raise SwarmInputError(where, "expected an object item -> count", 'write e.g. {"medkit": 1}')
    out: dict[str, int] = {}
    for key, count in value.items():
        if isinstance(key, str) and key.startswith("_"):
            continue
        if key not in items:
            raise SwarmInputError(
                f"{where}.{key}", "unknown item", f"declare it under 'items' (known: {sorted(items)})"
            )
        whole = isinstance(count, int) or (
            isinstance(count, float) and math.isfinite(count) and count.is_integer()
        )
        if isinstance(count, bool) or not whole:
            raise SwarmInputError(
                f"{where}.{key}", f"expected a whole number, got {count!r}", "write an integer"
            )
        if abs(count) > MAX_COUNT:
            raise SwarmInputError(
                f"{where}.{key}", f"count {count:g} is out of range", f"use at most {MAX_COUNT}"
            )
        if nonneg and count < 0:
            raise SwarmInputError(f"{where}.{key}", f"negative count {count}", "a drone's load is >= 0")
        if int(count) != 0:
            out[key] = int(count)
    return MappingProxyType(out)


@dataclass(frozen=True)
class Instance:
    """A pickup-and-delivery instance (see the module docstring for the JSON form)."""

    name: str
    items: tuple[Item, ...]
    drones: tuple[Drone, ...]
    stations: tuple[Station, ...]
    requests: tuple[Request, ...]

    # --- JSON -------------------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Any) -> Instance:
        """Build and validate an instance; bad input raises :class:`SwarmInputError` naming the field."""
        data = _check_keys(data, "instance", {"name", "items", "drones", "stations", "requests"}, {"drones"})
        name = _name(data.get("name", "instance"), "instance.name")
        raw_items = data.get("items", {})
        if not isinstance(raw_items, Mapping):
            raise SwarmInputError(
                "items", "expected an object name -> {weight}", 'write {"medkit": {"weight": 0.5}}'
            )
        items: dict[str, Item] = {}
        for key, spec in raw_items.items():
            if isinstance(key, str) and key.startswith("_"):
                continue
            spec = _check_keys(spec, f"items.{key}", {"weight"}, {"weight"})
            items[key] = Item(
                _name(key, "items"), _number(spec["weight"], f"items.{key}.weight", lo=0, lo_open=True)
            )
        drones = []
        raw = data["drones"]
        if not isinstance(raw, list) or not raw:
            raise SwarmInputError("drones", "expected a non-empty list", "add at least one drone")
        for i, d in enumerate(raw):
            w = f"drones[{i}]"
            d = _check_keys(
                d,
                w,
                {"name", "start", "capacity", "max_range", "charge", "load"},
                {"name", "start", "capacity", "max_range"},
            )
            drones.append(
                Drone(
                    name=_name(d["name"], f"{w}.name"),
                    start=_position(d["start"], f"{w}.start"),
                    capacity_kg=_number(d["capacity"], f"{w}.capacity", lo=0),
                    max_range_m=_number(d["max_range"], f"{w}.max_range", lo=0, lo_open=True),
                    charge=_number(d.get("charge", 1.0), f"{w}.charge", lo=0, hi=1),
                    load=_counts(d.get("load", {}), f"{w}.load", items, nonneg=True),
                )
            )
        stations = []
        raw = data.get("stations", [])
        if not isinstance(raw, list) or not raw:
            raise SwarmInputError(
                "stations", "expected a non-empty list", "add at least one station (routes end there)"
            )
        for i, s in enumerate(raw):
            w = f"stations[{i}]"
            s = _check_keys(s, w, {"name", "position"}, {"name", "position"})
            stations.append(Station(_name(s["name"], f"{w}.name"), _position(s["position"], f"{w}.position")))
        requests = []
        raw = data.get("requests", [])
        if not isinstance(raw, list):
            raise SwarmInputError("requests", "expected a list", "write a list of requests")
        for i, r in enumerate(raw):
            w = f"requests[{i}]"
            r = _check_keys(r, w, {"name", "position", "items"}, {"name", "position"})
            requests.append(
                Request(
                    _name(r["name"], f"{w}.name"),
                    _position(r["position"], f"{w}.position"),
                    _counts(r.get("items", {}), f"{w}.items", items, nonneg=False),
                )
            )
        inst = cls(name, tuple(items.values()), tuple(drones), tuple(stations), tuple(requests))
        seen: dict[str, str] = {}
        for kind, objs in (("requests", requests), ("drones", drones), ("stations", stations)):
            for i, obj in enumerate(objs):
                if obj.name in seen:
                    raise SwarmInputError(
                        f"{kind}[{i}].name",
                        f"{obj.name!r} is already used by {seen[obj.name]}",
                        "give every node a unique name",
                    )
                seen[obj.name] = f"{kind}[{i}]"
        dims = {len(p) for p in inst.positions}
        if len(dims) != 1:
            raise SwarmInputError(
                "positions", "mixes 2-D and 3-D coordinates", "use the same dimension everywhere"
            )
        return inst

    @classmethod
    def from_json(cls, source: str | Path) -> Instance:
        """Load an instance from a JSON file path or a JSON text."""
        if isinstance(source, Path) or (isinstance(source, str) and not source.lstrip().startswith("{")):
            path = Path(source)
            try:
                text = path.read_text(encoding="utf-8")
            except OSError as exc:
                raise SwarmInputError(
                    str(path), f"cannot read the instance ({exc.strerror})", "check the path"
                ) from exc
        else:
            text, path = source, None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SwarmInputError(
                str(path) if path else "instance",
                f"invalid JSON at line {exc.lineno} column {exc.colno}",
                "fix the JSON",
            ) from exc
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (round-trips through :meth:`from_dict`)."""
        return {
            "name": self.name,
            "items": {it.name: {"weight": it.weight_kg} for it in self.items},
            "drones": [
                {
                    "name": d.name,
                    "start": list(d.start),
                    "capacity": d.capacity_kg,
                    "max_range": d.max_range_m,
                    "charge": d.charge,
                    "load": dict(d.load),
                }
                for d in self.drones
            ],
            "stations": [{"name": s.name, "position": list(s.position)} for s in self.stations],
            "requests": [
                {"name": r.name, "position": list(r.position), "items": dict(r.items)} for r in self.requests
            ],
        }

    # --- node bookkeeping (paper order: requests, drone starts, stations) --------------------------------
    @property
    def node_names(self) -> tuple[str, ...]:
        return (
            tuple(r.name for r in self.requests)
            + tuple(d.name for d in self.drones)
            + tuple(s.name for s in self.stations)
        )

    @property
    def positions(self) -> tuple[tuple[float, ...], ...]:
        return (
            tuple(r.position for r in self.requests)
            + tuple(d.start for d in self.drones)
            + tuple(s.position for s in self.stations)
        )

    @property
    def n_nodes(self) -> int:
        return len(self.requests) + len(self.drones) + len(self.stations)

    def request_nodes(self) -> range:
        return range(0, len(self.requests))

    def start_node(self, h: int) -> int:
        return len(self.requests) + h

    def station_nodes(self) -> range:
        first = len(self.requests) + len(self.drones)
        return range(first, first + len(self.stations))

    def distances(self) -> np.ndarray:
        """Euclidean distance matrix (metres) between all nodes, in node order."""
        p = np.asarray(self.positions, dtype=float)
        return np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(axis=2))

    def demand(self) -> np.ndarray:
        """``demand[r, s]``: count of item s at request r (deliveries > 0, pickups < 0)."""
        names = [it.name for it in self.items]
        out = np.zeros((len(self.requests), len(names)), dtype=int)
        for i, r in enumerate(self.requests):
            for key, count in r.items.items():
                out[i, names.index(key)] = count
        return out

    def initial_load(self) -> np.ndarray:
        """``load[h, s]``: count of item s drone h carries at its start."""
        names = [it.name for it in self.items]
        out = np.zeros((len(self.drones), len(names)), dtype=int)
        for h, d in enumerate(self.drones):
            for key, count in d.load.items():
                out[h, names.index(key)] = count
        return out

    def weights(self) -> np.ndarray:
        return np.array([it.weight_kg for it in self.items], dtype=float)


# --- pre-checks ---------------------------------------------------------------------------------------
def precheck(instance: Instance) -> str | None:
    """Return a reason when the instance is obviously infeasible, else ``None``.

    Each check is a necessary condition of the formulation (so a reason is a proof of infeasibility):

    * a drone's initial load over its capacity (its first leg breaks type 5);
    * a drone that cannot reach any station on its initial charge (every route ends at a station and nothing
      recharges it before; straight lines are shortest);
    * an item some request needs delivered that no drone can lift one unit of: stations stock every item,
      but only a drone can bring it, so no drone or station can supply it;
    * a request heavier than every drone's capacity: a drone arrives carrying all its deliveries and leaves
      carrying all its pickups;
    * a request no station can serve within range: the drone arriving at r last charged at its start (charge c)
      or at a station (full), and after r it must reach a station, so some drone able to lift it needs
      ``R - min_v |v r| >= min_v |r v|``, or ``c*R - |start r| >= min_v |r v|`` and enough of r's deliveries
      from its initial load plus the other requests' pickups (nothing else is on board before its first
      station); straight lines are shortest.
    """
    dist = instance.distances()
    stations = list(instance.station_nodes())
    weights = instance.weights()
    loads = instance.initial_load()
    tol = 1e-9
    for h, d in enumerate(instance.drones):
        carried = float(loads[h] @ weights) if len(weights) else 0.0
        if carried > d.capacity_kg + tol:
            return f"drone {d.name} starts carrying {carried:g} kg, over its capacity of {d.capacity_kg:g} kg"
        s = instance.start_node(h)
        nearest = min(dist[s, v] for v in stations)
        if d.charge * d.max_range_m < nearest - tol:
            return (
                f"drone {d.name} cannot reach any station on its initial charge "
                f"({d.charge * d.max_range_m:g} m of range, nearest station {nearest:g} m away)"
            )
    demand = instance.demand()
    max_cap = max(d.capacity_kg for d in instance.drones)
    for s_idx, item in enumerate(instance.items):
        if (demand[:, s_idx] > 0).any() and item.weight_kg > max_cap + tol:
            return (
                f"item {item.name} ({item.weight_kg:g} kg) is heavier than every drone's capacity "
                f"({max_cap:g} kg): no drone or station can supply it"
            )
    pickups = np.clip(-demand, 0, None).sum(axis=0)
    for r, req in enumerate(instance.requests):
        deliver = float(np.clip(demand[r], 0, None) @ weights) if len(weights) else 0.0
        pick = float(np.clip(-demand[r], 0, None) @ weights) if len(weights) else 0.0
        need = max(deliver, pick)
        if need > max_cap + tol:
            return (
                f"request {req.name} needs {need:g} kg on board, over every drone's capacity ({max_cap:g} kg)"
            )
        back = min(dist[r, v] for v in stations)
        from_station = min(dist[v, r] for v in stations)
        ok = False
        for h, d in enumerate(instance.drones):
            if d.capacity_kg + tol < need:
                continue
            if d.max_range_m - from_station >= back - tol:  # served on a segment leaving a station
                ok = True
                break
            # else only on the start segment: its items come from the initial load and pickups on the way
            on_hand = loads[h] + pickups - np.clip(-demand[r], 0, None)
            if (
                d.charge * d.max_range_m - dist[instance.start_node(h), r] >= back - tol
                and (on_hand >= np.clip(demand[r], 0, None)).all()
            ):
                ok = True
                break
        if not ok:
            return (
                f"request {req.name} is out of range: no drone able to carry its {need:g} kg can fly there "
                f"and on to a station (nearest station {back:g} m away)"
            )
    return None


# --- plans -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Plan:
    """A solver's answer.

    Attributes:
        status: ``optimal``, ``feasible`` (a plan, optimality not proven), ``infeasible`` (see ``reason``)
            or ``unknown`` (no plan found).
        makespan: Longest route length in metres (``None`` without a plan).
        routes: Drone name -> node names, beginning with the drone's own name (its start node).
        solver: ``highs``, ``drake-bnb`` or ``heuristic`` (or ``precheck``).
        gap: Relative gap between the makespan and the best dual bound (0 when proven optimal).
        solve_seconds: Wall time of the solve.
        dual_bound: Best proven lower bound on the makespan (metres), when known.
        nodes: Branch-and-bound nodes explored, when known.
        reason: Why the instance is infeasible (or why no plan was found).
    """

    status: str
    makespan: float | None = None
    routes: Mapping[str, tuple[str, ...]] = field(default_factory=lambda: MappingProxyType({}))
    solver: str = ""
    gap: float | None = None
    solve_seconds: float = 0.0
    dual_bound: float | None = None
    nodes: int | None = None
    reason: str | None = None

    def __post_init__(self) -> None:
        if self.status not in PLAN_STATUSES:
            raise ValueError(f"plan status must be one of {PLAN_STATUSES}, not {self.status!r}")

    @property
    def has_plan(self) -> bool:
        return self.status in ("optimal", "feasible")

    def to_dict(self) -> dict[str, Any]:
        """The Plan JSON (``status, makespan, routes, solver, gap, solve_seconds`` plus the extras)."""
        out: dict[str, Any] = {
            "status": self.status,
            "makespan": None if self.makespan is None else round(float(self.makespan), 6),
            "routes": {k: list(v) for k, v in self.routes.items()},
            "solver": self.solver,
            "gap": None if self.gap is None else float(self.gap),
            "solve_seconds": round(float(self.solve_seconds), 4),
            "dual_bound": None if self.dual_bound is None else round(float(self.dual_bound), 6),
            "nodes": self.nodes,
        }
        if self.reason is not None:
            out["reason"] = self.reason
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Plan:
        """Read a Plan JSON object (as written by :meth:`to_dict`)."""
        routes = data.get("routes") or {}
        if not isinstance(routes, Mapping):
            raise SwarmInputError(
                "plan.routes", "expected an object drone -> list of node names", "fix the plan"
            )
        status = data.get("status")
        if status not in PLAN_STATUSES:
            raise SwarmInputError("plan.status", f"{status!r} is not a status", f"use one of {PLAN_STATUSES}")
        return cls(
            status=status,
            makespan=data.get("makespan"),
            routes=MappingProxyType({str(k): tuple(v) for k, v in routes.items()}),
            solver=str(data.get("solver", "")),
            gap=data.get("gap"),
            solve_seconds=float(data.get("solve_seconds", 0.0)),
            dual_bound=data.get("dual_bound"),
            nodes=data.get("nodes"),
            reason=data.get("reason"),
        )


def route_lengths(instance: Instance, routes: Mapping[str, tuple[str, ...]]) -> dict[str, float]:
    """Length in metres of each route (sum of Euclidean leg lengths)."""
    index = {n: i for i, n in enumerate(instance.node_names)}
    dist = instance.distances()
    return {
        name: float(sum(dist[index[a], index[b]] for a, b in zip(route[:-1], route[1:])))
        for name, route in routes.items()
    }
