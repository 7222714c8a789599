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
(1 = full). Optional, for the time objective (seconds instead of metres): a top-level ``"timing"`` object
(``cruise_speed_m_s``, ``climb_rate_m_s``, ``cruise_altitude_m``, ``service_s``, ``station_stop_s``), a drone's
``battery_energy_j`` and ``airborne``, a station's ``charge_power_w``; see :class:`Timing` and
:func:`route_seconds`. Without ``"timing"`` the objective is the paper's: the longest route in metres. A request's item counts are deliveries when positive and pickups when negative. Every station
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
    """A quadrotor: start position, payload capacity, range on a full battery, initial charge and load.

    ``battery_energy_j`` (usable energy of a full battery) and ``airborne`` (no take-off climb on its first
    leg) matter for the time objective only.
    """

    name: str
    start: tuple[float, ...]
    capacity_kg: float
    max_range_m: float
    charge: float = 1.0
    load: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    battery_energy_j: float | None = None
    airborne: bool = False


@dataclass(frozen=True)
class Station:
    """A ground vehicle: recharges drones fully and supplies or takes any item (``charge_power_w`` into a
    landed drone's battery, for the time objective)."""

    name: str
    position: tuple[float, ...]
    charge_power_w: float | None = None


@dataclass(frozen=True)
class Timing:
    """Parameters of the time objective (see :func:`route_seconds`).

    Attributes:
        cruise_speed_m_s: Horizontal speed along a leg.
        climb_rate_m_s: Vertical speed of take-off and landing.
        cruise_altitude_m: Height of the cruise layer above the ground (climbed after leaving a start or a
            station, descended before a station).
        service_s: Time spent at each request (hover, hand-over).
        station_stop_s: Time spent at each station stop besides charging (loading).
        path_factor: Flown path length over the straight line (>= 1; e.g. detours around buildings), applied
            to the cruise time only (battery and metres stay straight-line, as in the paper).
    """

    cruise_speed_m_s: float
    climb_rate_m_s: float = 1.0
    cruise_altitude_m: float = 0.0
    service_s: float = 0.0
    station_stop_s: float = 0.0
    path_factor: float = 1.0

    @property
    def vertical_s(self) -> float:
        """One climb to (or descent from) the cruise layer."""
        return self.cruise_altitude_m / self.climb_rate_m_s

    @classmethod
    def from_dict(cls, data: Any, where: str = "timing") -> Timing:
        keys = {"cruise_speed_m_s", "climb_rate_m_s", "cruise_altitude_m", "service_s", "station_stop_s"}
        keys.add("path_factor")
        data = _check_keys(data, where, keys, {"cruise_speed_m_s"})
        return cls(
            cruise_speed_m_s=_number(
                data["cruise_speed_m_s"], f"{where}.cruise_speed_m_s", lo=0, lo_open=True
            ),
            climb_rate_m_s=_number(
                data.get("climb_rate_m_s", 1.0), f"{where}.climb_rate_m_s", lo=0, lo_open=True
            ),
            cruise_altitude_m=_number(data.get("cruise_altitude_m", 0.0), f"{where}.cruise_altitude_m", lo=0),
            service_s=_number(data.get("service_s", 0.0), f"{where}.service_s", lo=0),
            station_stop_s=_number(data.get("station_stop_s", 0.0), f"{where}.station_stop_s", lo=0),
            path_factor=_number(data.get("path_factor", 1.0), f"{where}.path_factor", lo=1.0),
        )

    def to_dict(self) -> dict[str, float]:
        return {
            "cruise_speed_m_s": self.cruise_speed_m_s,
            "climb_rate_m_s": self.climb_rate_m_s,
            "cruise_altitude_m": self.cruise_altitude_m,
            "service_s": self.service_s,
            "station_stop_s": self.station_stop_s,
            "path_factor": self.path_factor,
        }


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
    timing: Timing | None = None

    @property
    def objective(self) -> str:
        """``"time"`` (seconds, :func:`route_seconds`) when the instance carries :attr:`timing`, else
        ``"distance"`` (metres, the paper's)."""
        return "distance" if self.timing is None else "time"

    # --- plain data (the scripted swarm) -----------------------------------------------------------------
    @classmethod
    def from_fleet(
        cls,
        *,
        drones: Any,
        stations: Any,
        requests: Any,
        item_weights_kg: Mapping[str, float],
        timing: Timing | Mapping[str, float] | None = None,
        name: str = "fleet",
    ) -> Instance:
        """Build an instance from plain data, without a JSON round trip (checked like :meth:`from_dict`).

        Args:
            drones: One mapping per drone: ``name``, ``position_m`` (x, y[, z]; only x, y are used),
                ``capacity_kg``, ``max_range_m``, and optionally ``soc`` (charge fraction, clipped to
                [0, 1]), ``cargo`` (item -> count; counts <= 0 dropped), ``battery_energy_j``, ``airborne``.
            stations: One mapping per station: ``name``, ``position_m``, optionally ``charge_power_w``.
            requests: One mapping per open request: ``name``, ``position_m``, ``items`` (item -> count,
                deliveries positive, pickups negative).
            item_weights_kg: Weight per unit of every item kind.
            timing: :class:`Timing` (or its mapping) for the time objective; ``None`` keeps metres.
            name: Instance name.
        """

        def xy(value: Any, where: str) -> list[float]:
            try:
                return [float(value[0]), float(value[1])]
            except (TypeError, IndexError, ValueError) as exc:
                raise SwarmInputError(
                    where, f"expected (x, y[, z]) in metres, got {value!r}", "give x, y"
                ) from exc

        def get(obj: Any, key: str, where: str) -> Any:
            if not isinstance(obj, Mapping) or key not in obj:
                raise SwarmInputError(f"{where}.{key}", "missing", "add it")
            return obj[key]

        def plain(value: Any) -> Any:
            """NumPy scalars -> Python numbers (whole numbers -> int), anything else unchanged."""
            if isinstance(value, np.generic):
                value = value.item()
            if isinstance(value, float) and value.is_integer():
                return int(value)
            return value

        def num(value: Any) -> Any:
            return value.item() if isinstance(value, np.generic) else value

        data: dict[str, Any] = {
            "name": name,
            "items": {k: {"weight": num(v)} for k, v in item_weights_kg.items()},
            "drones": [],
            "stations": [],
            "requests": [],
        }
        for i, d in enumerate(drones):
            w = f"drones[{i}]"
            entry = {
                "name": get(d, "name", w),
                "start": xy(get(d, "position_m", w), f"{w}.position_m"),
                "capacity": num(get(d, "capacity_kg", w)),
                "max_range": num(get(d, "max_range_m", w)),
                "charge": min(max(float(d.get("soc", 1.0)), 0.0), 1.0),
                "load": {k: int(v) for k, v in dict(d.get("cargo", {})).items() if v > 0},
            }
            if d.get("battery_energy_j") is not None:
                entry["battery_energy_j"] = num(d["battery_energy_j"])
            if d.get("airborne"):
                entry["airborne"] = True
            data["drones"].append(entry)
        for i, st in enumerate(stations):
            w = f"stations[{i}]"
            entry = {"name": get(st, "name", w), "position": xy(get(st, "position_m", w), f"{w}.position_m")}
            if st.get("charge_power_w") is not None:
                entry["charge_power_w"] = num(st["charge_power_w"])
            data["stations"].append(entry)
        for i, r in enumerate(requests):
            w = f"requests[{i}]"
            data["requests"].append(
                {
                    "name": get(r, "name", w),
                    "position": xy(get(r, "position_m", w), f"{w}.position_m"),
                    "items": {k: plain(v) for k, v in dict(r.get("items", {})).items()},
                }
            )
        if timing is not None:
            data["timing"] = timing.to_dict() if isinstance(timing, Timing) else dict(timing)
        return cls.from_dict(data)

    # --- JSON -------------------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Any) -> Instance:
        """Build and validate an instance; bad input raises :class:`SwarmInputError` naming the field."""
        data = _check_keys(
            data, "instance", {"name", "items", "drones", "stations", "requests", "timing"}, {"drones"}
        )
        timing = Timing.from_dict(data["timing"]) if data.get("timing") is not None else None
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
                {"name", "start", "capacity", "max_range", "charge", "load", "battery_energy_j", "airborne"},
                {"name", "start", "capacity", "max_range"},
            )
            energy = d.get("battery_energy_j")
            airborne = d.get("airborne", False)
            if not isinstance(airborne, bool):
                raise SwarmInputError(
                    f"{w}.airborne", f"expected true or false, got {airborne!r}", "write a boolean"
                )
            drones.append(
                Drone(
                    name=_name(d["name"], f"{w}.name"),
                    start=_position(d["start"], f"{w}.start"),
                    capacity_kg=_number(d["capacity"], f"{w}.capacity", lo=0),
                    max_range_m=_number(d["max_range"], f"{w}.max_range", lo=0, lo_open=True),
                    charge=_number(d.get("charge", 1.0), f"{w}.charge", lo=0, hi=1),
                    load=_counts(d.get("load", {}), f"{w}.load", items, nonneg=True),
                    battery_energy_j=None
                    if energy is None
                    else _number(energy, f"{w}.battery_energy_j", lo=0, lo_open=True),
                    airborne=airborne,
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
            s = _check_keys(s, w, {"name", "position", "charge_power_w"}, {"name", "position"})
            power = s.get("charge_power_w")
            stations.append(
                Station(
                    _name(s["name"], f"{w}.name"),
                    _position(s["position"], f"{w}.position"),
                    None if power is None else _number(power, f"{w}.charge_power_w", lo=0, lo_open=True),
                )
            )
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
        inst = cls(name, tuple(items.values()), tuple(drones), tuple(stations), tuple(requests), timing)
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
        out = {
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
                    **({} if d.battery_energy_j is None else {"battery_energy_j": d.battery_energy_j}),
                    **({"airborne": True} if d.airborne else {}),
                }
                for d in self.drones
            ],
            "stations": [
                {
                    "name": s.name,
                    "position": list(s.position),
                    **({} if s.charge_power_w is None else {"charge_power_w": s.charge_power_w}),
                }
                for s in self.stations
            ],
            "requests": [
                {"name": r.name, "position": list(r.position), "items": dict(r.items)} for r in self.requests
            ],
        }
        if self.timing is not None:
            out["timing"] = self.timing.to_dict()
        return out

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

    def leg_seconds(self, h: int) -> np.ndarray:
        """``sec[i, j]``: seconds drone h spends on leg (i, j) without charging (time objective; needs
        :attr:`timing`): ``|ij| / cruise speed``, a climb when i is a station (or h's start, unless airborne),
        a descent when j is a station, the service time at a request j and the stop time at a station j."""
        tm = self.timing
        if tm is None:
            raise ValueError("the instance has no timing (the distance objective): use distances()")
        sec = self.distances() * (tm.path_factor / tm.cruise_speed_m_s)
        n_r = len(self.requests)
        first = n_r + len(self.drones)
        sec[first:, :] += tm.vertical_s
        if not self.drones[h].airborne:
            sec[self.start_node(h), :] += tm.vertical_s
        sec[:, first:] += tm.vertical_s + tm.station_stop_s
        sec[:, :n_r] += tm.service_s
        return sec

    def charge_seconds_per_fraction(self, h: int) -> float:
        """Seconds to charge drone h by one full battery at the slowest station (0 without the data)."""
        energy = self.drones[h].battery_energy_j
        powers = [s.charge_power_w for s in self.stations if s.charge_power_w]
        if not energy or not powers or len(powers) < len(self.stations):
            return 0.0
        return energy / min(powers)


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
        objective: ``distance`` (the paper's: ``gap`` and ``dual_bound`` in metres) or ``time`` (they are in
            seconds, the makespan optimised is ``makespan_s``).
        makespan_s: Longest :func:`route_seconds` (time objective only).
        first_plan_seconds: Wall time until the backend's first plan, when known.
        best_plan_seconds: Wall time until the returned plan was found, when known.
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
    objective: str = "distance"
    makespan_s: float | None = None
    first_plan_seconds: float | None = None
    best_plan_seconds: float | None = None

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
        if self.objective != "distance":
            out["objective"] = self.objective
            out["makespan_s"] = None if self.makespan_s is None else round(float(self.makespan_s), 6)
        if self.first_plan_seconds is not None:
            out["first_plan_seconds"] = round(float(self.first_plan_seconds), 4)
        if self.best_plan_seconds is not None:
            out["best_plan_seconds"] = round(float(self.best_plan_seconds), 4)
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
            objective=str(data.get("objective", "distance")),
            makespan_s=data.get("makespan_s"),
            first_plan_seconds=data.get("first_plan_seconds"),
            best_plan_seconds=data.get("best_plan_seconds"),
        )


def route_lengths(instance: Instance, routes: Mapping[str, tuple[str, ...]]) -> dict[str, float]:
    """Length in metres of each route (sum of Euclidean leg lengths)."""
    index = {n: i for i, n in enumerate(instance.node_names)}
    dist = instance.distances()
    return {
        name: float(sum(dist[index[a], index[b]] for a, b in zip(route[:-1], route[1:])))
        for name, route in routes.items()
    }


def route_seconds(instance: Instance, routes: Mapping[str, tuple[str, ...]]) -> dict[str, float]:
    """Seconds each route takes under the time objective (the instance needs :attr:`Instance.timing`).

    Flight, climbs, service and stops per :meth:`Instance.leg_seconds`, plus charging as the scripted pilot
    does it: at a station stop with legs after it, the drone charges only when its battery is below what the
    legs up to the next station need, and then up to that need; the charge taken over the station's
    ``charge_power_w`` times the drone's ``battery_energy_j`` is the time. Over a route this charges
    ``max(0, consumed - initial charge)`` in total (battery fractions). Without energy or power data,
    charging takes no time.
    """
    index = {n: i for i, n in enumerate(instance.node_names)}
    dist = instance.distances()
    return {
        d.name: nodes_seconds(instance, h, [index[v] for v in routes[d.name]], instance.leg_seconds(h), dist)
        for h, d in enumerate(instance.drones)
        if d.name in routes
    }


def nodes_seconds(instance: Instance, h: int, nodes: list[int], sec: np.ndarray, dist: np.ndarray) -> float:
    """:func:`route_seconds` of one route given as node indices (``sec``: :meth:`Instance.leg_seconds`)."""
    d = instance.drones[h]
    first = len(instance.requests) + len(instance.drones)
    total = float(sum(sec[a, b] for a, b in zip(nodes[:-1], nodes[1:])))
    battery = d.charge
    for k in range(len(nodes) - 1):
        a = nodes[k]
        if a >= first and k > 0:
            need, m = 0.0, k
            while m < len(nodes) - 1:
                need += dist[nodes[m], nodes[m + 1]] / d.max_range_m
                m += 1
                if nodes[m] >= first:
                    break
            if battery < need:
                power = instance.stations[a - first].charge_power_w
                if d.battery_energy_j and power:
                    total += (need - battery) * d.battery_energy_j / power
                battery = need
        battery -= dist[a, nodes[k + 1]] / d.max_range_m
    return total


def plan_makespan_s(plan: Plan, instance: Instance) -> float | None:
    """Planned makespan in seconds of ``plan`` (longest :func:`route_seconds`); ``None`` without routes.

    ``instance`` must carry :attr:`Instance.timing` (build it with ``Instance.from_fleet(..., timing=...)``).
    """
    if not plan.routes:
        return None
    return max(route_seconds(instance, plan.routes).values())
