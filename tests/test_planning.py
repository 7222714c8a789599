"""Tests of the pickup-and-delivery planner (paper section 3.3): model, backends, validator, CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm.errors import SwarmInputError
from swarm.planning import (
    FleetState,
    Instance,
    Plan,
    PlanValidationError,
    precheck,
    replan,
    solve,
    validate_plan,
)
from swarm.planning.backends import export, solve_highs
from swarm.planning.generate import random_instance
from swarm.planning.heuristic import lower_bound, solve_heuristic
from swarm.planning.milp import Layout, build_model, leg_bound, routes_from_solution, solution_from_routes

DATA = Path(__file__).parent / "data" / "planning"
EXAMPLE = Path(__file__).parents[1] / "swarm" / "planning" / "examples" / "example.json"


def make(requests, drones, stations, items=None) -> Instance:
    """Small instance builder: requests (name, pos, items), drones (name, start, cap, range, charge, load)."""
    return Instance.from_dict(
        {
            "name": "t",
            "items": items or {"medkit": {"weight": 0.5}, "water": {"weight": 1.0}},
            "drones": [
                {"name": n, "start": list(p), "capacity": c, "max_range": r, "charge": ch, "load": ld}
                for n, p, c, r, ch, ld in drones
            ],
            "stations": [{"name": n, "position": list(p)} for n, p in stations],
            "requests": [{"name": n, "position": list(p), "items": it} for n, p, it in requests],
        }
    )


# ---------------------------------------------------------------------------------------------------------
# brute force (written here, independent of the package): same semantics, exhaustive over walks
# ---------------------------------------------------------------------------------------------------------
def brute_force(inst: Instance) -> float | None:
    """Optimal makespan by enumerating every plan (tiny instances only); ``None`` if infeasible."""
    names = [r.name for r in inst.requests] + [d.name for d in inst.drones] + [s.name for s in inst.stations]
    pos = (
        [r.position for r in inst.requests]
        + [d.start for d in inst.drones]
        + [s.position for s in inst.stations]
    )
    n_r, n_h = len(inst.requests), len(inst.drones)
    stations = list(range(n_r + n_h, len(names)))
    dist = [[math.dist(a, b) for b in pos] for a in pos]
    weight = {it.name: it.weight_kg for it in inst.items}
    demand = [dict(r.items) for r in inst.requests]
    max_legs = 2 * n_r + len(stations) * (len(stations) - 1) + 1
    best = [math.inf]

    def seg_ok(drone, fixed_load, seg):
        """Loads feasible on a segment: fixed start load or the least load after a station."""
        load = dict(fixed_load) if fixed_load is not None else {}
        if fixed_load is None:  # least load: prefix max of cumulative demand
            run: dict[str, int] = {}
            for r in seg:
                for it, c in demand[r].items():
                    run[it] = run.get(it, 0) + c
                    load[it] = max(load.get(it, 0), run[it])
        if sum(weight[it] * c for it, c in load.items()) > drone.capacity_kg + 1e-9:
            return False
        for r in seg:
            for it, c in demand[r].items():
                load[it] = load.get(it, 0) - c
                if load[it] < 0:
                    return False
            if sum(weight[it] * c for it, c in load.items()) > drone.capacity_kg + 1e-9:
                return False
        return True

    def walk(h, node, battery, seg, fixed, length, legs, visited, used, done_max):
        drone = inst.drones[h]
        if max(done_max, length) >= best[0] - 1e-9:
            return
        if node in stations and legs > 0:  # may stop here
            if h + 1 < n_h:
                start = n_r + h + 1
                nxt = inst.drones[h + 1]
                walk(
                    h + 1, start, nxt.charge, [], dict(nxt.load), 0.0, 0, visited, used, max(done_max, length)
                )
            elif len(visited) == n_r:
                best[0] = max(done_max, length)
        if legs >= max_legs:
            return
        for j in list(range(n_r)) + stations:
            if j == node or (node, j) in used or (j < n_r and j in visited):
                continue
            b = battery - dist[node][j] / drone.max_range_m
            if b < -1e-9:
                continue
            used.add((node, j))
            if j < n_r:
                if seg_ok(drone, fixed, seg + [j]):
                    visited.add(j)
                    walk(h, j, b, seg + [j], fixed, length + dist[node][j], legs + 1, visited, used, done_max)
                    visited.discard(j)
            elif seg_ok(drone, fixed, seg):
                walk(h, j, 1.0, [], None, length + dist[node][j], legs + 1, visited, used, done_max)
            used.discard((node, j))

    first = inst.drones[0]
    walk(0, n_r, first.charge, [], dict(first.load), 0.0, 0, set(), set(), 0.0)
    return None if math.isinf(best[0]) else best[0]


def tiny_instances():
    out = []
    for seed in range(8):
        rng = np.random.default_rng(100 + seed)
        n_r = 2 + seed % 2
        n_h = 1 + (seed // 2) % 2
        n_v = 1 + (seed // 4) % 2
        out.append(
            random_instance(
                rng,
                n_r,
                n_h,
                n_v,
                side_m=100.0,
                max_range_m=float(rng.choice([150, 250, 400])),
                capacity_kg=1.0 if seed % 3 else 2.0,
            )
        )
    # battery-tight: the drone must hop between stations (only the MILP and the brute force can)
    out.append(
        make(
            [("far", (310, 0), {"medkit": 1})],
            [("q1", (0, 0), 2.0, 155.0, 1.0, {})],
            [("v1", (0, 1)), ("v2", (150, 0)), ("v3", (300, 0))],
        )
    )
    return out


TINY = tiny_instances()


@pytest.mark.parametrize("inst", TINY, ids=[f"tiny{i}" for i in range(len(TINY))])
def test_highs_matches_brute_force(inst):
    expected = brute_force(inst)
    plan = solve(inst, "highs", time_limit_s=30)
    if expected is None:
        assert plan.status == "infeasible"
    else:
        assert plan.status == "optimal"
        assert plan.makespan == pytest.approx(expected, rel=1e-6, abs=1e-6)


def test_brute_force_needs_station_hops():
    """The battery-tight tiny instance is solvable only by hopping v2 -> v3; the heuristic hops too."""
    inst = TINY[-1]
    assert brute_force(inst) == pytest.approx(150 + 150 + 10 + 10)
    plan = solve(inst, "highs")
    assert plan.routes["q1"] == ("q1", "v2", "v3", "far", "v3")
    assert solve_heuristic(inst).routes == plan.routes


@pytest.mark.parametrize("k", [0, 1, 4], ids=["tiny0", "tiny1", "tiny4"])
def test_drake_bnb_matches_highs(k):
    inst = TINY[k]
    a = solve(inst, "highs")
    b = solve(inst, "drake-bnb")
    assert b.status == a.status == "optimal"
    assert b.makespan == pytest.approx(a.makespan, rel=1e-6)


def test_item_counts_integral_without_integer_columns():
    """q integrality never binds (argument in swarm.planning.milp): continuous q gives the same optimum,
    on instances where loads matter (capacity 1 kg, mixed deliveries and pickups)."""
    for seed in range(3):
        rng = np.random.default_rng(7 + seed)
        inst = random_instance(rng, 4, 2, 2, side_m=100.0, max_range_m=300.0, capacity_kg=1.0)
        model = build_model(inst)
        a = solve_highs(model, integer_q=True)
        b = solve_highs(model, integer_q=False)
        assert a.status == b.status == "optimal"
        assert b.objective == pytest.approx(a.objective, rel=1e-7)


# ---------------------------------------------------------------------------------------------------------
# model layout and export
# ---------------------------------------------------------------------------------------------------------
def test_variable_index_reproduces_paper_example():
    """One request, one drone, one item, one station: x11, x21, x31, x12, ... x33, then q, z, t, T."""
    inst = make(
        [("r", (1, 0), {"medkit": 1})],
        [("q", (0, 0), 1.0, 100.0, 1.0, {"medkit": 1})],
        [("v", (2, 0))],
        {"medkit": {"weight": 0.5}},
    )
    model = build_model(inst)
    lay = model.layout
    assert lay == Layout(3, 1, 1)
    order = []
    for block in "xqzt":
        for j in range(3):  # column-major: i fastest
            for i in range(3):
                order.append(f"{block}{i + 1}{j + 1}")
    order.append("T")
    assert len(order) == lay.num_vars == model.prog.num_vars() == 37
    for pos, label in enumerate(order):
        if label == "T":
            assert lay.variable_index("T") == pos
        else:
            block, i, j = label[0], int(label[1]) - 1, int(label[2]) - 1
            assert lay.variable_index(block, i, j, 0) == pos
            # the Drake decision variable at that position is the one the model uses
            assert model.prog.FindDecisionVariableIndex(model.variables[pos]) == pos
            assert model.variables[pos].get_name().startswith(block)
    assert [o for o in order[:9]] == ["x11", "x21", "x31", "x12", "x22", "x32", "x13", "x23", "x33"]


def test_export_covers_every_constraint():
    inst = Instance.from_json(EXAMPLE)
    model = build_model(inst)
    ex = export(model)
    rows = sum(b.evaluator().num_constraints() for b in model.prog.GetLinearConstraints())
    assert ex.num_rows == rows == model.num_constraint_rows - len(ex.col_cost) + model.layout.block_start("q")
    lay = model.layout
    assert ex.integer[: lay.block_start("q")].all()  # x binary
    assert ex.integer[lay.block_start("q") : lay.block_start("z")].all()  # q integer columns
    assert not ex.integer[lay.block_start("z") :].any()
    assert ex.col_cost[lay.variable_index("T")] == 1.0 and ex.col_cost.sum() == 1.0
    model.prog.AddQuadraticCost(np.eye(1), np.zeros(1), model.variables[-1:])
    with pytest.raises(AssertionError, match="linear costs"):
        export(model)


def test_leg_bound_holds_with_several_stations():
    """The paper's 2|R|+|V| is too small from 3 stations on: here the only route has 12 legs (t = 11 on its
    first leg) with |R| = 3, |V| = 4, so the paper's bound (10) makes the instance infeasible; ours holds."""
    c, s = 90 * math.cos(2 * math.pi / 3), 90 * math.sin(2 * math.pi / 3)
    inst = make(
        [("rb", (135, 0), {}), ("rc", (1.5 * c, 1.5 * s), {}), ("rd", (1.5 * c, -1.5 * s), {})],
        [("q1", (-1, 0), 1.0, 100.0, 0.5, {})],
        [("A", (0, 0)), ("B", (90, 0)), ("C", (c, s)), ("D", (c, -s))],
    )
    plan = solve(inst, "highs")
    assert plan.status == "optimal"
    legs = len(plan.routes["q1"]) - 1
    assert legs == 12 and legs - 1 <= leg_bound(inst) == 2 * 3 + 4 * 3
    paper = build_model(inst, big_m=2 * 3 + 4)
    assert solve_highs(paper).status == "infeasible"
    assert brute_force(inst) == pytest.approx(plan.makespan)


def test_warm_start_from_heuristic_satisfies_the_program():
    """A validator-accepted heuristic plan maps to a point satisfying every constraint (parity of semantics)."""
    rng = np.random.default_rng(3)
    inst = random_instance(rng, 6, 2, 2, max_range_m=1500.0)
    heur = solve_heuristic(inst, time_limit_s=5)
    model = build_model(inst)
    vals = solution_from_routes(model, heur.routes)
    for group, bindings in model.constraints.items():
        for b in bindings:
            idx = model.prog.FindDecisionVariableIndices(b.variables())
            y = b.evaluator().Eval(vals[idx])
            assert (y >= b.evaluator().lower_bound() - 1e-7).all(), group
            assert (y <= b.evaluator().upper_bound() + 1e-7).all(), group
    assert routes_from_solution(model, vals) == {k: tuple(v) for k, v in heur.routes.items()}


# ---------------------------------------------------------------------------------------------------------
# validator: planted faults
# ---------------------------------------------------------------------------------------------------------
FAULT_INST = make(
    [("r1", (0, 40), {"medkit": 1}), ("r2", (40, 0), {"water": -1})],
    [("q1", (0, 0), 1.2, 200.0, 1.0, {"medkit": 1}), ("q2", (10, 0), 1.2, 200.0, 1.0, {})],
    [("v1", (40, 40)), ("v2", (0, 5))],
)


def _plan(routes):
    from swarm.planning.instance import route_lengths

    return Plan("feasible", max(route_lengths(FAULT_INST, routes).values()), routes, "test")


def test_validator_accepts_a_good_plan():
    validate_plan(FAULT_INST, _plan({"q1": ("q1", "r1", "v1"), "q2": ("q2", "r2", "v1")}))


@pytest.mark.parametrize(
    ("routes", "message"),
    [
        ({"q1": ("q1", "r1", "r2", "v1"), "q2": ("q2", "v2")}, "battery runs out"),
        ({"q1": ("q1", "r2", "v1"), "q2": ("q2", "v2", "r1", "v1")}, "over the capacity"),
        ({"q1": ("q1", "v2", "r2", "v1"), "q2": ("q2", "r1", "v1")}, "without the 1 medkit"),
        ({"q1": ("q1", "v2", "v1", "r1", "v1"), "q2": ("q2", "v2", "v1", "r2", "v1")}, "flown twice"),
        ({"q1": ("q1", "r1", "v1"), "q2": ("q2", "v2")}, "never visited"),
        ({"q1": ("q1", "r1", "v1", "r1", "v1"), "q2": ("q2", "r2", "v1")}, "visited twice"),
        ({"q1": ("q1", "r1", "r2"), "q2": ("q2", "v2")}, "not at a station"),
        ({"q1": ("q1",), "q2": ("q2", "r1", "v1", "r2", "v1")}, "does not move"),
        ({"q1": ("q1", "q2", "v1"), "q2": ("q2", "r1", "v1", "r2", "v1")}, "a drone start"),
    ],
    ids=[
        "battery",
        "capacity",
        "missing-item",
        "edge-twice",
        "unvisited",
        "visited-twice",
        "end",
        "move",
        "start",
    ],
)
def test_validator_rejects_planted_faults(routes, message):
    inst = FAULT_INST
    if message == "battery runs out":  # shrink the range so the long route runs dry
        data = inst.to_dict()
        data["drones"][0]["max_range"] = 100.0
        inst = Instance.from_dict(data)
    plan = _plan(routes)
    with pytest.raises(PlanValidationError, match=message):
        validate_plan(inst, plan)


def test_validator_rejects_wrong_makespan():
    good = _plan({"q1": ("q1", "r1", "v1"), "q2": ("q2", "r2", "v1")})
    with pytest.raises(PlanValidationError, match="makespan"):
        validate_plan(FAULT_INST, Plan("optimal", good.makespan - 1.0, good.routes, "test"))


# ---------------------------------------------------------------------------------------------------------
# pre-checks and infeasibility
# ---------------------------------------------------------------------------------------------------------
BASE_DRONE = ("q1", (0, 0), 2.0, 300.0, 1.0, {})


@pytest.mark.parametrize(
    ("inst", "message"),
    [
        (make([("r", (1000, 0), {})], [BASE_DRONE], [("v", (0, 10))]), "out of range"),
        (
            make([("r", (10, 0), {"anvil": 1})], [BASE_DRONE], [("v", (0, 10))], {"anvil": {"weight": 5.0}}),
            "no drone or station can supply it",
        ),
        (make([("r", (10, 0), {"water": 3})], [BASE_DRONE], [("v", (0, 10))]), "over every drone's capacity"),
        (make([], [("q1", (0, 0), 2.0, 300.0, 0.1, {})], [("v", (0, 100))]), "cannot reach any station"),
        (make([], [("q1", (0, 0), 2.0, 300.0, 1.0, {"water": 3})], [("v", (0, 1))]), "starts carrying"),
    ],
    ids=["range", "item", "heavy-request", "start-charge", "start-load"],
)
def test_prechecks_give_a_reason(inst, message):
    assert message in precheck(inst)
    plan = solve(inst, "highs")
    assert plan.status == "infeasible" and message in plan.reason and not plan.routes


#: every pre-check passes (r is 20 m from v2, the drone reaches v1), but v2 lies beyond range of v1 and of the
#: start, so no route reaches r: only the MILP proves it
MILP_INFEASIBLE = make(
    [("r", (500, 20), {"medkit": 1})],
    [("q1", (0, 0), 2.0, 100.0, 1.0, {})],
    [("v1", (0, 10)), ("v2", (500, 0))],
)


def test_infeasible_only_through_the_milp(tmp_path):
    assert precheck(MILP_INFEASIBLE) is None
    plan = solve(MILP_INFEASIBLE, "highs")
    assert plan.status == "infeasible" and "MILP" in plan.reason
    assert solve(MILP_INFEASIBLE, "drake-bnb").status == "infeasible"
    path = tmp_path / "inf.json"
    path.write_text(json.dumps(MILP_INFEASIBLE.to_dict()))
    out = tmp_path / "plan.json"
    proc = _cli("plan", str(path), "--out", str(out))
    assert proc.returncode == 3, proc.stderr
    assert json.loads(out.read_text())["status"] == "infeasible"


# ---------------------------------------------------------------------------------------------------------
# instance JSON and the CLI
# ---------------------------------------------------------------------------------------------------------
def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "swarm.cli", *args], capture_output=True, text=True, timeout=120, check=False
    )


def test_instance_round_trip_and_ignored_keys():
    data = json.loads(EXAMPLE.read_text())
    assert "_note" in data
    inst = Instance.from_dict(data)
    assert Instance.from_dict(inst.to_dict()) == inst
    assert inst.node_names == ("r1", "r2", "q1", "truck1")
    assert dict(inst.drones[0].load) == {"medkit": 1}
    assert inst.requests[1].items["water"] == -1


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        (lambda d: d["drones"][0].update(capacity=-1), "drones[0].capacity"),
        (lambda d: d["drones"][0].update(charge=1.5), "drones[0].charge"),
        (lambda d: d["drones"][0].update(speed=3), "drones[0].speed: unknown key"),
        (lambda d: d["requests"][0]["items"].update(sand=1), "requests[0].items.sand: unknown item"),
        (lambda d: d["requests"][1].update(name="q1"), "drones[0].name: 'q1' is already used by requests[1]"),
        (lambda d: d["stations"][0].update(position=[1, 2, 3]), "positions: mixes 2-D and 3-D"),
        (lambda d: d["items"]["medkit"].update(weight=0), "items.medkit.weight"),
        (lambda d: d["drones"][0]["load"].update(medkit=1.5), "drones[0].load.medkit"),
        (lambda d: d.update(stations=[]), "stations: expected a non-empty list"),
    ],
    ids=[
        "capacity",
        "charge",
        "unknown-key",
        "unknown-item",
        "duplicate-name",
        "dims",
        "weight",
        "load",
        "stations",
    ],
)
def test_bad_instances_name_the_field(patch, field):
    data = json.loads(EXAMPLE.read_text())
    patch(data)
    with pytest.raises(SwarmInputError, match=field.replace("[", r"\[").replace("]", r"\]")):
        Instance.from_dict(data)


def test_cli_example_solves_and_exit_codes(tmp_path):
    proc = _cli("plan", "--example")
    assert proc.returncode == 0
    inst = Instance.from_dict(json.loads(proc.stdout))
    path = tmp_path / "example.json"
    path.write_text(proc.stdout)
    proc = _cli("plan", str(path), "--solver", "highs", "--time-limit", "20")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert set(data) >= {"status", "makespan", "routes", "solver", "gap", "solve_seconds"}
    assert data["status"] == "optimal" and data["solver"] == "highs" and data["routes"]["q1"][0] == "q1"
    validate_plan(inst, Plan.from_dict(data))
    bad = tmp_path / "bad.json"
    bad.write_text('{"drones": [{"name": "q1", "start": [0, 0], "capacity": 1, "max_range": -5}]}')
    out = tmp_path / "never.json"
    proc = _cli("plan", str(bad), "--out", str(out))
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "drones[0].max_range" in proc.stderr
    assert not out.exists()
    proc = _cli("plan", str(tmp_path / "missing.json"))
    assert proc.returncode == 2 and "cannot read" in proc.stderr


# ---------------------------------------------------------------------------------------------------------
# solve(), heuristic, replan
# ---------------------------------------------------------------------------------------------------------
def test_heuristic_plan_is_valid_and_bounded():
    rng = np.random.default_rng(11)
    inst = random_instance(rng, 10, 3, 3)
    plan = solve(inst, "heuristic", time_limit_s=120)
    assert plan.status == "feasible" and plan.solver == "heuristic"
    assert plan.dual_bound == pytest.approx(lower_bound(inst)) and plan.dual_bound <= plan.makespan
    validate_plan(inst, plan)
    again = solve(inst, "heuristic", time_limit_s=120)
    assert again.routes == plan.routes  # deterministic for a seed


def test_solve_is_deterministic_and_auto_picks_highs():
    inst = random_instance(np.random.default_rng(5), 5, 2, 2)
    a = solve(inst)
    b = solve(inst)
    assert a.solver == "highs" and a.status == "optimal"
    assert a.routes == b.routes and a.makespan == b.makespan
    with pytest.raises(SwarmInputError, match="solver"):
        solve(inst, "cplex")


def test_replan_moves_drones_and_swaps_requests():
    inst = Instance.from_json(EXAMPLE)
    state = {
        "drones": {"q1": {"position": [40, 80], "charge": 0.8, "load": {}}},
        "served": ["r1"],
        "new_requests": [{"name": "r3", "position": [10, 10], "items": {"medkit": 1}}],
    }
    new = replan(inst, state)
    assert [r.name for r in new.requests] == ["r2", "r3"]
    assert (
        new.drones[0].start == (40.0, 80.0) and new.drones[0].charge == 0.8 and dict(new.drones[0].load) == {}
    )
    plan = solve(new, "highs")
    assert plan.status == "optimal"
    route = plan.routes["q1"]
    assert route[0] == "q1" and "truck1" in route[1 : route.index("r3")]  # reloads a medkit before r3
    assert replan(inst, FleetState.from_dict(state)) == new
    with pytest.raises(SwarmInputError, match="fleet_state.served"):
        replan(inst, {"drones": {}, "served": ["nope"]})


def test_auto_leaves_huge_fleets_to_the_heuristic():
    from swarm.planning import Instance, solve

    data = {
        "name": "big_fleet",
        "items": {"box": {"weight": 0.3}},
        "drones": [
            {"name": f"d{k}", "start": [float(k % 10), float(k // 10)], "capacity": 1.0, "max_range": 2000.0}
            for k in range(60)
        ],
        "stations": [{"name": "s", "position": [5.0, 5.0]}],
        "requests": [
            {"name": f"r{k}", "position": [20.0 + k, 3.0 * k], "items": {"box": 1}} for k in range(4)
        ],
    }
    inst = Instance.from_dict(data)
    plan = solve(inst, solver="auto", time_limit_s=5.0)
    # the MILP would have 60 x 65^2 = 253 500 edge binaries: auto must not build it
    assert plan.solver == "heuristic" and plan.status == "feasible"
    assert set(plan.routes) == {f"d{k}" for k in range(60)}
