"""One test per restriction of the paper's MILP: dropping it changes the answer (the relaxed optimum is
below the true optimum, or an infeasible instance turns feasible) and the relaxed model's plan is invalid.

The instances are in ``tests/data/planning/types/`` (see the README there: found by a seeded search or made
by hand). The paper's model is used as written (``extra_cuts`` left out, they are ours).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from test_planning import TINY, brute_force

from swarm.planning import Instance, Plan, PlanValidationError, validate_plan
from swarm.planning.backends import solve_highs
from swarm.planning.milp import STRENGTHENINGS, RouteExtractionError, build_model, routes_from_solution

TYPES = Path(__file__).parent / "data" / "planning" / "types"
GROUPS = [
    "self_loops",
    "no_flights_into_starts",
    "battery_first_leg",
    "battery_after_station",
    "no_departure_from_other_starts",
    *[f"type{k}" for k in range(14) if k != 6],
]
PAPER = set(STRENGTHENINGS)


def _is_invalid(inst: Instance, model, result) -> bool:
    """The relaxed model's answer (its routes, its makespan) is not a valid plan."""
    try:
        routes = routes_from_solution(model, result.values)
    except RouteExtractionError:
        return True
    plan = Plan("feasible", result.objective, routes, "relaxed")
    try:
        validate_plan(inst, plan)
    except PlanValidationError:
        return True
    return False


@pytest.mark.parametrize("group", GROUPS, ids=GROUPS)
def test_dropping_a_restriction_changes_the_answer(group):
    inst = Instance.from_json(TYPES / f"{group}.json")
    full = solve_highs(build_model(inst, skip=PAPER))
    model = build_model(inst, skip=PAPER | {group})
    relaxed = solve_highs(model)
    assert relaxed.status == "optimal"
    truth = brute_force(inst)
    if truth is None:
        assert full.status == "infeasible"
    else:
        assert full.status == "optimal" and full.objective == pytest.approx(truth, rel=1e-6, abs=1e-6)
        assert relaxed.objective < full.objective - 1e-3
    assert _is_invalid(inst, model, relaxed)


def test_type6_is_implied_by_types_4_and_11_and_excludes_teleports():
    """Type 6 (arrive iff leave, per drone) follows from type 4 (one arrival and one departure per request)
    and type 11 (a drone leaving a request it never entered would need t < 0), so dropping it alone keeps
    the optimum; with the leg counters (type 11) and battery balance (type 9) gone, it is what stops one
    drone from leaving a request another drone entered."""
    inst = Instance.from_json(TYPES / "type6.json")
    full = solve_highs(build_model(inst, skip=PAPER)).objective
    assert full == pytest.approx(brute_force(inst))
    assert solve_highs(build_model(inst, skip=PAPER | {"type6"})).objective == pytest.approx(full)
    without_counters = solve_highs(build_model(inst, skip=PAPER | {"type9", "type11"})).objective
    assert without_counters == pytest.approx(full)
    model = build_model(inst, skip=PAPER | {"type6", "type9", "type11"})
    teleport = solve_highs(model)
    assert teleport.objective < full - 1e-3
    assert _is_invalid(inst, model, teleport)


CUT_CASES = (
    [TYPES / f"{g}.json" for g in GROUPS]
    + list(range(len(TINY)))
    + [TYPES.parent / "additional_limits_lp.json"]
)


@pytest.mark.parametrize("cuts", ["additional_limits", "extra_cuts"])
def test_cuts_keep_the_optimum_and_tighten_the_relaxation(cuts):
    """The paper's initial cuts and ours are valid: same optimum; the LP bound never drops and rises somewhere."""
    rises = 0
    for case in CUT_CASES:
        inst = Instance.from_json(case) if isinstance(case, Path) else TINY[case]
        base = PAPER - {cuts}
        without = build_model(inst, skip=base | {cuts})
        with_cuts = build_model(inst, skip=base)
        a, b = solve_highs(without), solve_highs(with_cuts)
        assert a.status == b.status
        if a.status == "optimal":
            assert b.objective == pytest.approx(a.objective, rel=1e-6, abs=1e-6)
        la, lb = solve_highs(without, relax=True), solve_highs(with_cuts, relax=True)
        if la.status == "optimal" and lb.status == "optimal":
            assert lb.objective >= la.objective - 1e-6
            rises += lb.objective > la.objective + 1e-6
    assert rises >= 1
