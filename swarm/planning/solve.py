"""``solve(instance, solver=...)``: pre-checks, a backend, route extraction and independent validation."""

from __future__ import annotations

import dataclasses
import time
from types import MappingProxyType

from swarm.errors import SwarmInputError
from swarm.planning.instance import Instance, Plan, precheck, route_lengths, route_seconds
from swarm.planning.validate import PlanValidationError, validate_plan

SOLVERS = ("auto", "highs", "drake-bnb", "heuristic", "ortools")
FORMULATIONS = ("strong", "paper")

#: ``auto`` proves with the MILP (HiGHS, strengthened, warm-started) up to this many requests ...
AUTO_MILP_MAX_REQUESTS = 12
#: ... and this many edge binaries (drones x nodes^2): building the program alone takes longer than the time
#: limit past it (100 drones and 5 requests are 1.1 million binaries)
AUTO_MILP_MAX_EDGE_BINARIES = 20_000
#: ``auto`` polishes a heuristic plan with HiGHS when the model has at most this many nodes
POLISH_MAX_NODES = 40
#: past the MILP, ``auto`` takes OR-Tools for up to this many requests and the heuristic beyond: measured on
#: seeded cities (benchmarks/planning.py, same time limit): OR-Tools ahead at 25 and 50 requests (by 0.3 % and
#: 12 %), the heuristic ahead from 100 requests on (by 23 % at 100, see the README for 300 and 1000)
AUTO_ORTOOLS_MAX_REQUESTS = 75


class PlanningError(RuntimeError):
    """A backend produced a plan the independent validator rejects (a bug, never a result)."""


def _plan(
    instance: Instance,
    status: str,
    routes,
    solver: str,
    t0: float,
    *,
    bound=None,
    nodes=None,
    reason=None,
    first=None,
    best=None,
):
    makespan = max(route_lengths(instance, routes).values()) if routes else None
    seconds = max(route_seconds(instance, routes).values()) if routes and instance.timing else None
    value = seconds if instance.timing else makespan
    gap = None
    if status == "optimal":
        gap = 0.0 if bound is None else max(0.0, (value - bound) / max(value, 1e-9))
    elif value is not None and bound is not None:
        gap = max(0.0, (value - bound) / max(value, 1e-9))
    elapsed = time.perf_counter() - t0
    plan = Plan(
        status=status,
        makespan=makespan,
        routes=MappingProxyType({k: tuple(v) for k, v in (routes or {}).items()}),
        solver=solver,
        gap=gap,
        solve_seconds=elapsed,
        dual_bound=bound,
        nodes=nodes,
        reason=reason,
        objective=instance.objective,
        makespan_s=seconds,
        first_plan_seconds=(first if first is not None else elapsed) if routes else None,
        best_plan_seconds=(best if best is not None else elapsed) if routes else None,
    )
    try:
        validate_plan(instance, plan)
    except PlanValidationError as exc:
        raise PlanningError(f"{solver} returned an invalid plan: {exc}") from exc
    return plan


def _simple_bound(instance: Instance) -> float:
    from swarm.planning.heuristic import lower_bound

    tm = instance.timing
    scale = tm.path_factor / tm.cruise_speed_m_s if tm else 1.0
    return lower_bound(instance) * scale


def auto_choice(instance: Instance) -> str:
    """The backend ``auto`` runs (from the measurements in ``benchmarks/planning.py``)."""
    small = len(instance.requests) <= AUTO_MILP_MAX_REQUESTS
    small = small and len(instance.drones) * instance.n_nodes**2 <= AUTO_MILP_MAX_EDGE_BINARIES
    if small:
        return "highs"
    if len(instance.requests) <= AUTO_MILP_MAX_REQUESTS:  # a huge fleet for a few requests
        return "heuristic+polish"
    if len(instance.requests) <= AUTO_ORTOOLS_MAX_REQUESTS:
        return "ortools"
    return "heuristic+polish"


def solve(
    instance: Instance,
    solver: str = "auto",
    time_limit_s: float = 60.0,
    mip_rel_gap: float = 1e-6,
    *,
    warm_start: bool = True,
    seed: int = 0,
    formulation: str = "strong",
    skip: frozenset[str] | None = None,
) -> Plan:
    """Plan routes for ``instance`` (distance objective, or seconds when it carries ``timing``).

    Args:
        instance: The instance.
        solver: ``highs`` (the MILP with HiGHS), ``drake-bnb`` (the MILP with Drake's branch-and-bound over
            CLP; small instances), ``heuristic`` (construction + local search), ``ortools`` (OR-Tools routing,
            :mod:`swarm.planning.ortools_backend`) or ``auto`` (:func:`auto_choice`: HiGHS up to
            :data:`AUTO_MILP_MAX_REQUESTS` requests and :data:`AUTO_MILP_MAX_EDGE_BINARIES` edge binaries,
            OR-Tools past it up to :data:`AUTO_ORTOOLS_MAX_REQUESTS`, the heuristic (polished by HiGHS when
            small enough) otherwise).
        time_limit_s: Wall-clock budget.
        mip_rel_gap: Relative optimality gap at which HiGHS stops.
        warm_start: Seed HiGHS with a plan (the subset DP's when it has one, else the heuristic's).
        seed: Seed of the heuristic's perturbations and of HiGHS.
        formulation: ``strong`` (the paper's MILP plus :data:`swarm.planning.milp.STRENGTHENINGS`) or
            ``paper`` (types 0-13 as written, with the paper's additional limits).
        skip: Restriction groups to leave out instead (overrides ``formulation``; for benchmarks and tests).

    Returns:
        A validated :class:`Plan`. ``status`` is ``infeasible`` with a ``reason`` when a pre-check or the MILP
        proves there is no plan, ``unknown`` when none was found in time.

    Raises:
        SwarmInputError: Unknown solver or bad limits.
        PlanningError: A backend's plan failed the independent validator.
    """
    from swarm.planning.milp import STRENGTHENINGS

    if solver not in SOLVERS:
        raise SwarmInputError("solver", f"unknown solver {solver!r}", f"use one of {', '.join(SOLVERS)}")
    if formulation not in FORMULATIONS:
        raise SwarmInputError(
            "formulation", f"unknown formulation {formulation!r}", f"use one of {', '.join(FORMULATIONS)}"
        )
    if not time_limit_s > 0:
        raise SwarmInputError(
            "time_limit_s", f"{time_limit_s!r} is not positive", "give a positive number of seconds"
        )
    if not 0 <= mip_rel_gap < 1:
        raise SwarmInputError("mip_rel_gap", f"{mip_rel_gap!r} is out of range", "use a value in [0, 1)")
    if skip is None:
        skip = frozenset(STRENGTHENINGS) if formulation == "paper" else frozenset()
    t0 = time.perf_counter()
    if solver == "auto":
        solver = auto_choice(instance)
    reason = precheck(instance)
    if reason is not None:
        return _plan(instance, "infeasible", None, solver, t0, reason=f"pre-check: {reason}")
    if solver == "drake-bnb":
        return _solve_milp(instance, "drake-bnb", t0, time_limit_s, mip_rel_gap, None, seed, skip)
    if solver == "highs":
        return _solve_milp(instance, "highs", t0, time_limit_s, mip_rel_gap, warm_start, seed, skip)
    if solver == "ortools":
        return _solve_ortools(instance, t0, time_limit_s)
    polish = solver == "heuristic+polish" and instance.n_nodes <= POLISH_MAX_NODES
    budget = 0.5 * time_limit_s if polish else 0.95 * time_limit_s
    heur = _heuristic(instance, budget, seed, rounds=20)
    if heur is None:
        if solver == "heuristic+polish":
            return _solve_milp(instance, "highs", t0, time_limit_s, mip_rel_gap, False, seed, skip)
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
            plan = _solve_milp(instance, "highs", t0, time_limit_s, mip_rel_gap, heur, seed, skip)
            return Plan(**{**_fields(plan), "solver": "heuristic+highs"})
    return _plan(
        instance,
        "feasible",
        heur.routes,
        "heuristic",
        t0,
        bound=_simple_bound(instance),
        first=heur.first_seconds,
        best=heur.best_seconds,
    )


def _fields(plan: Plan) -> dict:
    return {k: getattr(plan, k) for k in plan.__dataclass_fields__}


def _heuristic(instance: Instance, time_limit_s: float, seed: int, rounds: int = 5):
    from swarm.planning.heuristic import solve_heuristic

    return solve_heuristic(instance, time_limit_s=time_limit_s, rounds=rounds, seed=seed)


def _solve_ortools(instance: Instance, t0: float, time_limit_s: float) -> Plan:
    from swarm.planning.heuristic import construction_routes
    from swarm.planning.ortools_backend import solve_ortools

    seed_routes = construction_routes(instance)
    cost = None
    if instance.timing is not None:
        import numpy as np

        cost = np.mean([instance.leg_seconds(h) for h in range(len(instance.drones))], axis=0)
    before = time.perf_counter() - t0
    res = solve_ortools(
        instance, time_limit_s=max(0.5, time_limit_s - before), cost_matrix=cost, initial_routes=seed_routes
    )
    if res.routes is None:
        return _plan(instance, "unknown", None, "ortools", t0, reason=res.reason)
    first = None if res.first_seconds is None else before + res.first_seconds
    best = None if res.best_seconds is None else before + res.best_seconds
    return _plan(
        instance,
        "feasible",
        res.routes,
        "ortools",
        t0,
        bound=_simple_bound(instance),
        first=first,
        best=best,
    )


def _solve_milp(instance, backend, t0, time_limit_s, mip_rel_gap, warm, seed, skip) -> Plan:
    """The MILP with ``backend``; ``warm``: True (find a warm start), False/None (none) or a heuristic result."""
    from swarm.planning.backends import solve_drake_bnb, solve_highs
    from swarm.planning.milp import build_model, routes_from_solution, solution_from_routes

    model = build_model(instance, skip=skip, dp_time_limit_s=0.5 * time_limit_s)
    first = None
    start_routes = None
    if backend == "highs" and warm is not None and warm is not False:
        dp = model.dp
        if warm is True:
            if dp is not None and dp.valid and instance.timing is None:
                start_routes = dp.routes
            else:
                heur = _heuristic(instance, min(2.0, 0.1 * time_limit_s), seed)
                start_routes = heur.routes if heur is not None else None
        else:
            start_routes = warm.routes
        if start_routes is not None:
            first = time.perf_counter() - t0
    if backend == "highs":
        values = solution_from_routes(model, start_routes) if start_routes is not None else None
        remaining = max(0.05, time_limit_s - (time.perf_counter() - t0))
        raw = solve_highs(
            model, time_limit_s=remaining, mip_rel_gap=mip_rel_gap, warm_start=values, seed=seed
        )
    else:
        raw = solve_drake_bnb(model)
    simple = _simple_bound(instance)
    if raw.dual_bound is None or raw.dual_bound < simple:
        raw = dataclasses.replace(raw, dual_bound=simple)
    if raw.status == "infeasible":
        if start_routes is not None:
            raise PlanningError("HiGHS reports the MILP infeasible although a valid plan was found")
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
        if start_routes is not None:
            return _plan(
                instance,
                "feasible",
                start_routes,
                backend,
                t0,
                bound=raw.dual_bound,
                nodes=raw.nodes,
                first=first,
            )
        return _plan(
            instance, "unknown", None, backend, t0, nodes=raw.nodes, reason="no plan found in the time limit"
        )
    routes = routes_from_solution(model, raw.values)
    status = raw.status
    bound = raw.dual_bound
    if status == "optimal" and bound is not None:
        if instance.timing is None:
            value = max(route_lengths(instance, routes).values())
        else:
            value = max(route_seconds(instance, routes).values())
        bound = min(bound, value)
    same = start_routes is not None and {k: tuple(v) for k, v in start_routes.items()} == routes
    return _plan(
        instance,
        status,
        routes,
        backend,
        t0,
        bound=bound,
        nodes=raw.nodes,
        first=first,
        best=first if same else None,
    )
