"""``solve(instance, solver=...)``: pre-checks, a backend, route extraction and independent validation."""

from __future__ import annotations

import dataclasses
import time
from types import MappingProxyType

from swarm.errors import SwarmInputError
from swarm.planning.instance import Instance, Plan, precheck, route_lengths
from swarm.planning.validate import PlanValidationError, validate_plan

SOLVERS = ("auto", "highs", "drake-bnb", "heuristic")

#: ``auto`` uses the MILP (HiGHS, warm-started by the heuristic) up to this many requests, else the heuristic
AUTO_MILP_MAX_REQUESTS = 12
#: ``auto`` also leaves the MILP to the heuristic when the model has more than this many edge binaries
#: (drones x nodes^2): building the program alone then takes longer than the time limit (100 drones and 5
#: requests are 1.1 million binaries); the benchmark's MILP instances stay below 1 500.
AUTO_MILP_MAX_EDGE_BINARIES = 20_000
#: ``auto`` polishes a heuristic plan with HiGHS when the model has at most this many nodes
POLISH_MAX_NODES = 40


class PlanningError(RuntimeError):
    """A backend produced a plan the independent validator rejects (a bug, never a result)."""


def _plan(
    instance: Instance, status: str, routes, solver: str, t0: float, *, bound=None, nodes=None, reason=None
):
    makespan = max(route_lengths(instance, routes).values()) if routes else None
    gap = None
    if status == "optimal":
        gap = 0.0 if bound is None else max(0.0, (makespan - bound) / max(makespan, 1e-9))
    elif makespan is not None and bound is not None:
        gap = max(0.0, (makespan - bound) / max(makespan, 1e-9))
    plan = Plan(
        status=status,
        makespan=makespan,
        routes=MappingProxyType({k: tuple(v) for k, v in (routes or {}).items()}),
        solver=solver,
        gap=gap,
        solve_seconds=time.perf_counter() - t0,
        dual_bound=bound,
        nodes=nodes,
        reason=reason,
    )
    try:
        validate_plan(instance, plan)
    except PlanValidationError as exc:
        raise PlanningError(f"{solver} returned an invalid plan: {exc}") from exc
    return plan


def solve(
    instance: Instance,
    solver: str = "auto",
    time_limit_s: float = 60.0,
    mip_rel_gap: float = 1e-6,
    *,
    warm_start: bool = True,
    seed: int = 0,
) -> Plan:
    """Plan routes for ``instance``.

    Args:
        instance: The instance.
        solver: ``highs`` (the MILP with HiGHS), ``drake-bnb`` (the MILP with Drake's branch-and-bound over
            CLP; small instances), ``heuristic`` (construction + local search) or ``auto`` (HiGHS up to
            :data:`AUTO_MILP_MAX_REQUESTS` requests and :data:`AUTO_MILP_MAX_EDGE_BINARIES` edge binaries,
            else the heuristic polished by HiGHS when the model is small enough and time remains).
        time_limit_s: Wall-clock budget.
        mip_rel_gap: Relative optimality gap at which HiGHS stops.
        warm_start: Seed HiGHS with the heuristic's plan.
        seed: Seed of the heuristic's perturbations and of HiGHS.

    Returns:
        A validated :class:`Plan`. ``status`` is ``infeasible`` with a ``reason`` when a pre-check or the MILP
        proves there is no plan, ``unknown`` when none was found in time.

    Raises:
        SwarmInputError: Unknown solver or bad limits.
        PlanningError: A backend's plan failed the independent validator.
    """
    if solver not in SOLVERS:
        raise SwarmInputError("solver", f"unknown solver {solver!r}", f"use one of {', '.join(SOLVERS)}")
    if not time_limit_s > 0:
        raise SwarmInputError(
            "time_limit_s", f"{time_limit_s!r} is not positive", "give a positive number of seconds"
        )
    if not 0 <= mip_rel_gap < 1:
        raise SwarmInputError("mip_rel_gap", f"{mip_rel_gap!r} is out of range", "use a value in [0, 1)")
    t0 = time.perf_counter()
    if solver == "auto":
        small = len(instance.requests) <= AUTO_MILP_MAX_REQUESTS
        small = small and len(instance.drones) * instance.n_nodes**2 <= AUTO_MILP_MAX_EDGE_BINARIES
        solver = "highs" if small else "heuristic+polish"
    reason = precheck(instance)
    if reason is not None:
        return _plan(instance, "infeasible", None, solver, t0, reason=f"pre-check: {reason}")
    if solver == "drake-bnb":
        return _solve_milp(instance, "drake-bnb", t0, time_limit_s, mip_rel_gap, None, seed)
    if solver == "highs":
        heur = _heuristic(instance, min(2.0, 0.1 * time_limit_s), seed) if warm_start else None
        return _solve_milp(instance, "highs", t0, time_limit_s, mip_rel_gap, heur, seed)
    from swarm.planning.heuristic import lower_bound

    polish = solver == "heuristic+polish" and instance.n_nodes <= POLISH_MAX_NODES
    budget = 0.5 * time_limit_s if polish else 0.95 * time_limit_s
    heur = _heuristic(instance, budget, seed, rounds=20)
    if heur is None:
        if solver == "heuristic+polish":
            return _solve_milp(instance, "highs", t0, time_limit_s, mip_rel_gap, None, seed)
        return _plan(
            instance,
            "unknown",
            None,
            "heuristic",
            t0,
            reason="the heuristic found no plan; try --solver highs",
        )
    if polish:
        remaining = time_limit_s - (time.perf_counter() - t0)
        if remaining > 1.0:
            plan = _solve_milp(instance, "highs", t0, time_limit_s, mip_rel_gap, heur, seed)
            return Plan(**{**_fields(plan), "solver": "heuristic+highs"})
    bound = lower_bound(instance)
    return _plan(instance, "feasible", heur.routes, "heuristic", t0, bound=bound)


def _fields(plan: Plan) -> dict:
    return {k: getattr(plan, k) for k in plan.__dataclass_fields__}


def _heuristic(instance: Instance, time_limit_s: float, seed: int, rounds: int = 5):
    from swarm.planning.heuristic import solve_heuristic

    return solve_heuristic(instance, time_limit_s=time_limit_s, rounds=rounds, seed=seed)


def _solve_milp(instance, backend, t0, time_limit_s, mip_rel_gap, heur, seed) -> Plan:
    from swarm.planning.backends import solve_drake_bnb, solve_highs
    from swarm.planning.milp import build_model, routes_from_solution, solution_from_routes

    model = build_model(instance)
    if backend == "highs":
        warm = solution_from_routes(model, heur.routes) if heur is not None else None
        remaining = max(0.05, time_limit_s - (time.perf_counter() - t0))
        raw = solve_highs(model, time_limit_s=remaining, mip_rel_gap=mip_rel_gap, warm_start=warm, seed=seed)
    else:
        raw = solve_drake_bnb(model)
    from swarm.planning.heuristic import lower_bound

    if raw.dual_bound is None or raw.dual_bound < lower_bound(instance):
        raw = dataclasses.replace(raw, dual_bound=lower_bound(instance))
    if raw.status == "infeasible":
        if heur is not None:
            raise PlanningError("HiGHS reports the MILP infeasible although the heuristic found a valid plan")
        return _plan(
            instance,
            "infeasible",
            None,
            backend,
            t0,
            nodes=raw.nodes,
            reason=f"the MILP is infeasible ({backend})",
        )
    if raw.values is None:
        if heur is not None:
            return _plan(
                instance, "feasible", heur.routes, backend, t0, bound=raw.dual_bound, nodes=raw.nodes
            )
        return _plan(
            instance, "unknown", None, backend, t0, nodes=raw.nodes, reason="no plan found in the time limit"
        )
    routes = routes_from_solution(model, raw.values)
    status = raw.status
    bound = raw.dual_bound
    if status == "optimal" and bound is not None:
        bound = min(bound, max(route_lengths(instance, routes).values()))
    return _plan(instance, status, routes, backend, t0, bound=bound, nodes=raw.nodes)
