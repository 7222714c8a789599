"""Independent plan validator: simulates every route (visits, edges, battery, loads, capacity).

It shares no code with the MILP: it reads the instance's names, positions and numbers and flies the routes.
Semantics: a route starts at its drone's start node with the initial charge and load, and ends at a station;
each leg costs ``|leg| / max_range`` of battery and the charge must never drop below zero; at a station the
battery is refilled and items can be loaded or unloaded freely; at a request the carried count of each item
changes by minus the request's count and must stay >= 0; the carried weight on every leg is at most the
drone's capacity; every request is visited exactly once in the whole plan; no directed edge is flown twice;
the makespan is the longest route length.
"""

from __future__ import annotations

import math

from swarm.planning.instance import Instance, Plan, route_seconds

TOL = 1e-6


class PlanValidationError(ValueError):
    """A plan breaks the instance's rules; the message names the drone, the leg and the rule."""


def _dist(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return math.sqrt(sum((u - v) ** 2 for u, v in zip(a, b)))


def validate_plan(instance: Instance, plan: Plan) -> None:
    """Raise :class:`PlanValidationError` if ``plan`` is not a valid plan of ``instance``.

    Plans without routes (status ``infeasible`` or ``unknown``) are accepted as they are.
    """
    if not plan.has_plan:
        if plan.routes:
            raise PlanValidationError(f"a plan with status {plan.status!r} must not carry routes")
        return
    requests = {r.name: r for r in instance.requests}
    stations = {s.name: s for s in instance.stations}
    drones = {d.name: d for d in instance.drones}
    weight = {it.name: it.weight_kg for it in instance.items}
    if set(plan.routes) != set(drones):
        missing = sorted(set(drones) - set(plan.routes))
        extra = sorted(set(plan.routes) - set(drones))
        raise PlanValidationError(
            f"routes must be given for exactly the drones (missing {missing}, unknown {extra})"
        )
    visited: dict[str, str] = {}
    edges: dict[tuple[str, str], str] = {}
    longest = 0.0
    for name, route in plan.routes.items():
        d = drones[name]
        route = list(route)
        if not route or route[0] != name:
            raise PlanValidationError(f"route of {name} must begin with its start node {name!r}")
        if len(route) < 2:
            raise PlanValidationError(
                f"drone {name} does not move (every drone flies at least one leg to a station)"
            )
        if route[-1] not in stations:
            raise PlanValidationError(f"route of {name} ends at {route[-1]!r}, not at a station")
        position = {
            **{r: requests[r].position for r in requests},
            **{s: stations[s].position for s in stations},
        }
        position[name] = d.start
        for k, node in enumerate(route[1:], start=1):
            if node not in requests and node not in stations:
                kind = "a drone start" if node in drones else "an unknown node"
                raise PlanValidationError(f"route of {name} step {k} flies to {node!r}, {kind}")
        battery = d.charge
        carried = {it: float(c) for it, c in d.load.items()}
        length = 0.0
        segment_start = 0  # index in route where the current segment's load was fixed
        # demands of the current segment (to size the least load taken at its station)
        k = 0
        while k < len(route) - 1:
            # one segment: from route[k] (start or station) to the next station
            end = k + 1
            while route[end] not in stations:
                end += 1
            seg_requests = [route[m] for m in range(k + 1, end)]
            if k > 0:  # at a station: take the least load that serves the segment
                running: dict[str, float] = {}
                need: dict[str, float] = {}
                for r in seg_requests:
                    for it, c in requests[r].items.items():
                        running[it] = running.get(it, 0.0) + c
                        need[it] = max(need.get(it, 0.0), running[it])
                carried = {it: c for it, c in need.items() if c > 0}
                battery = 1.0
            segment_start = k
            for m in range(k, end):
                a, b = route[m], route[m + 1]
                if a == b:
                    raise PlanValidationError(f"route of {name} leg {m + 1} is a self loop at {a!r}")
                if (a, b) in edges:
                    raise PlanValidationError(
                        f"edge {a} -> {b} is flown twice (by {edges[(a, b)]} and {name}); no edge may be used twice"
                    )
                edges[(a, b)] = name
                kg = sum(weight[it] * c for it, c in carried.items())
                if kg > d.capacity_kg + TOL:
                    raise PlanValidationError(
                        f"route of {name} leg {m + 1} ({a} -> {b}) carries {kg:g} kg, over the capacity "
                        f"{d.capacity_kg:g} kg"
                    )
                leg = _dist(position[a], position[b])
                length += leg
                battery -= leg / d.max_range_m
                if battery < -TOL:
                    raise PlanValidationError(
                        f"route of {name} leg {m + 1} ({a} -> {b}): battery runs out ({battery:.4f} left)"
                    )
                if b in requests:
                    if b in visited:
                        raise PlanValidationError(
                            f"request {b} is visited twice (by {visited[b]} and {name})"
                        )
                    visited[b] = name
                    for it, c in requests[b].items.items():
                        carried[it] = carried.get(it, 0.0) - c
                        if carried[it] < -TOL:
                            raise PlanValidationError(
                                f"route of {name} reaches {b} without the {c} {it} it needs "
                                f"(segment from {route[segment_start]})"
                            )
            k = end
        longest = max(longest, length)
    unvisited = [r for r in requests if r not in visited]
    if unvisited:
        raise PlanValidationError(f"requests never visited: {unvisited}")
    if plan.makespan is None or abs(plan.makespan - longest) > 1e-6 * max(1.0, longest) + 1e-6:
        raise PlanValidationError(
            f"plan makespan {plan.makespan} differs from its longest route {longest:.6f} m"
        )
    if plan.makespan_s is not None:
        if instance.timing is None:
            raise PlanValidationError("the plan gives makespan_s but the instance has no timing")
        seconds = max(route_seconds(instance, plan.routes).values())
        if abs(plan.makespan_s - seconds) > 1e-6 * max(1.0, seconds) + 1e-6:
            raise PlanValidationError(
                f"plan makespan_s {plan.makespan_s} differs from its longest route {seconds:.6f} s"
            )
