"""Replanning: the instance the fleet faces now (drones mid-route, requests served or new)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from swarm.errors import SwarmInputError
from swarm.planning.instance import Instance


@dataclass(frozen=True)
class DroneState:
    """Where a drone is now: position (m), battery fraction and the items it carries."""

    position: tuple[float, ...]
    charge: float
    load: Mapping[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class FleetState:
    """Per drone name its :class:`DroneState`; the names of requests already served; new requests (JSON form)."""

    drones: Mapping[str, DroneState]
    served: frozenset[str] = frozenset()
    new_requests: tuple[Mapping[str, Any], ...] = ()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FleetState:
        """``{"drones": {"q1": {"position": [...], "charge": 0.7, "load": {...}}}, "served": [...],
        "new_requests": [...]}``."""
        if not isinstance(data, Mapping) or not isinstance(data.get("drones"), Mapping):
            raise SwarmInputError(
                "fleet_state.drones", "expected an object drone -> state", "give every drone's state"
            )
        drones = {}
        for name, st in data["drones"].items():
            if not isinstance(st, Mapping) or "position" not in st or "charge" not in st:
                raise SwarmInputError(f"fleet_state.drones.{name}", "needs position and charge", "add them")
            drones[name] = DroneState(tuple(st["position"]), st["charge"], dict(st.get("load", {})))
        return cls(drones, frozenset(data.get("served", ())), tuple(data.get("new_requests", ())))


def replan(
    instance: Instance,
    fleet_state: FleetState | Mapping[str, Any],
    new_requests: Iterable[Mapping[str, Any]] = (),
) -> Instance:
    """The instance to solve now.

    Each drone starts where it is with its current charge and load (the start node keeps the drone's name);
    served requests are dropped; ``fleet_state.new_requests`` and ``new_requests`` (JSON form, as in the
    instance file) are appended. Drones missing from ``fleet_state`` keep their old start, charge and load.
    The result is validated like any instance (a bad field raises :class:`SwarmInputError`).
    """
    if not isinstance(fleet_state, FleetState):
        fleet_state = FleetState.from_dict(fleet_state)
    data = instance.to_dict()
    known = {d["name"] for d in data["drones"]}
    for name in fleet_state.drones:
        if name not in known:
            raise SwarmInputError(
                f"fleet_state.drones.{name}", "unknown drone", f"use one of {sorted(known)}"
            )
    names = {r["name"] for r in data["requests"]}
    for name in fleet_state.served:
        if name not in names:
            raise SwarmInputError(
                "fleet_state.served", f"unknown request {name!r}", "list requests of the instance"
            )
    for d in data["drones"]:
        st = fleet_state.drones.get(d["name"])
        if st is not None:
            d["start"] = list(st.position)
            d["charge"] = st.charge
            d["load"] = dict(st.load)
    data["requests"] = [r for r in data["requests"] if r["name"] not in fleet_state.served]
    data["requests"] += [dict(r) for r in fleet_state.new_requests] + [dict(r) for r in new_requests]
    return Instance.from_dict(data)
