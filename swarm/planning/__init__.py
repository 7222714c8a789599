"""Pickup-and-delivery planning: the paper's MILP (section 3.3), a heuristic and an independent validator.

Public API (stable; the env calls it):

* :class:`Instance` - ``Instance.from_json(path_or_text)``, ``Instance.from_dict(obj)``, ``instance.to_dict()``;
  bad input raises :class:`swarm.errors.SwarmInputError` naming the field.
* ``Instance.from_fleet(drones=..., stations=..., requests=..., item_weights_kg=..., timing=None)`` - from
  plain data (the scripted swarm); with a :class:`Timing` the objective is seconds (:func:`route_seconds`).
* :func:`solve` - ``solve(instance, solver="auto", time_limit_s=60.0, mip_rel_gap=1e-6) -> Plan``; solvers
  ``highs``, ``drake-bnb``, ``heuristic``, ``ortools``, ``auto``; ``formulation="strong"`` or ``"paper"``.
  Every returned plan has passed :func:`validate_plan`.
* :func:`plan_makespan_s` - ``plan_makespan_s(plan, instance)``: the plan's makespan in seconds.
* :class:`Plan` - ``status`` (``optimal``/``feasible``/``infeasible``/``unknown``), ``makespan`` (m),
  ``routes`` (drone name -> node names, starting with the drone's name), ``solver``, ``gap``,
  ``solve_seconds``, ``dual_bound``, ``nodes``, ``reason``; ``plan.to_dict()`` is the Plan JSON.
* :func:`validate_plan` - ``validate_plan(instance, plan)`` raises :class:`PlanValidationError` on a fault.
* :func:`replan` - ``replan(instance, fleet_state) -> Instance`` with :class:`FleetState` (or its dict form)
  giving each drone's position, charge and load, the served request names and new requests.
* :func:`precheck` - the reason an instance is obviously infeasible, or ``None``.

Heavy modules (Drake, HiGHS) are imported lazily.
"""

from __future__ import annotations

from swarm.planning.instance import Instance, Plan, Timing, plan_makespan_s, precheck, route_seconds
from swarm.planning.replan import DroneState, FleetState, replan
from swarm.planning.solve import SOLVERS, PlanningError, solve
from swarm.planning.validate import PlanValidationError, validate_plan

__all__ = [
    "SOLVERS",
    "DroneState",
    "FleetState",
    "Instance",
    "Plan",
    "PlanValidationError",
    "PlanningError",
    "Timing",
    "plan_makespan_s",
    "precheck",
    "replan",
    "route_seconds",
    "solve",
    "validate_plan",
]
