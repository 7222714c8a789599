"""Planning a city (issue 14): MILP strengthenings, the subset DP, the OR-Tools backend, the time objective,
``Instance.from_fleet`` and the city generator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_planning import TINY, _cli, brute_force, make

from swarm.errors import SwarmInputError
from swarm.planning import Instance, Plan, solve, validate_plan
from swarm.planning.backends import solve_highs
from swarm.planning.generate import city_instance
from swarm.planning.instance import Timing, plan_makespan_s, route_lengths, route_seconds
from swarm.planning.milp import STRENGTHENINGS, build_model, identical_drone_pairs
from swarm.planning.subset_dp import solve_subset_dp

BRUTE = [brute_force(inst) for inst in TINY]

#: two interchangeable drones (same start, charge, load, capacity, range) and a third: symmetry applies
TWINS = make(
    [("a", (40, 0), {"medkit": 1}), ("b", (0, 45), {"water": -1}), ("c", (-30, -20), {})],
    [
        ("q1", (0, 0), 2.0, 300.0, 0.8, {}),
        ("q2", (0, 0), 2.0, 300.0, 0.8, {}),
        ("q3", (10, 10), 2.0, 300.0, 1.0, {"medkit": 1}),
    ],
    [("v1", (5, 0)), ("v2", (-20, 20))],
)


@pytest.mark.parametrize("group", STRENGTHENINGS)
def test_each_strengthening_keeps_the_brute_force_optimum(group):
    """The paper's model plus one strengthening reaches the brute-force optimum on the small-instance suite."""
    paper = set(STRENGTHENINGS)
    cases = list(zip(TINY, BRUTE)) + [(TWINS, brute_force(TWINS))]
    for inst, truth in cases:
        model = build_model(inst, skip=paper - {group})
        assert model.constraints.get(group) is not None
        res = solve_highs(model)
        if truth is None:
            assert res.status == "infeasible"
        else:
            assert res.status == "optimal"
            assert res.objective == pytest.approx(truth, rel=1e-6, abs=1e-6)


def test_symmetry_rows_only_for_interchangeable_drones():
    assert identical_drone_pairs(TWINS) == [(0, 1)]
    assert all(identical_drone_pairs(inst) == [] for inst in TINY[:-1] if len(inst.drones) > 1)
    model = build_model(TWINS, skip=set(STRENGTHENINGS) - {"symmetry"})
    assert sum(b.evaluator().num_constraints() for b in model.constraints["symmetry"]) == 1


def test_strengthenings_tighten_the_root_relaxation():
    """All strengthenings together never lower the LP bound and raise it on most of the suite."""
    rises = 0
    for inst in TINY:
        weak = solve_highs(build_model(inst, skip=STRENGTHENINGS), relax=True)
        strong = solve_highs(build_model(inst), relax=True)
        assert strong.objective >= weak.objective - 1e-6
        rises += strong.objective > weak.objective + 1e-3
    assert rises >= len(TINY) // 2


def test_subset_dp_equals_brute_force():
    """The DP drops only 'no edge twice', so its bound is a lower bound; here it is the optimum itself."""
    for inst, truth in zip(TINY, BRUTE):
        res = solve_subset_dp(inst)
        assert res.bound == pytest.approx(truth, rel=1e-9)
        assert res.valid
        plan = Plan("feasible", max(route_lengths(inst, res.routes).values()), res.routes, "dp")
        validate_plan(inst, plan)
        assert plan.makespan == pytest.approx(truth, rel=1e-9)


def test_subset_dp_reports_infeasible_relaxation():
    from test_planning import MILP_INFEASIBLE

    assert solve_subset_dp(MILP_INFEASIBLE).bound is None


def test_paper_formulation_stays_available():
    inst = TINY[1]
    paper = solve(inst, "highs", formulation="paper")
    strong = solve(inst, "highs")
    assert paper.status == strong.status == "optimal"
    assert paper.makespan == pytest.approx(strong.makespan, rel=1e-6)
    with pytest.raises(SwarmInputError, match="formulation"):
        solve(inst, "highs", formulation="cplex")


# ---------------------------------------------------------------------------------------------------------
# OR-Tools
# ---------------------------------------------------------------------------------------------------------
def test_ortools_plans_are_valid_and_reach_the_milp_optimum():
    """On the small suite OR-Tools (1 s each) returns validated plans equal to the proven MILP optimum,
    including TINY[0] (a pickup reused for a later delivery) and TINY[8] (station hops)."""
    for inst, truth in zip(TINY, BRUTE):
        plan = solve(inst, "ortools", time_limit_s=1.0)
        assert plan.solver == "ortools" and plan.status == "feasible"
        validate_plan(inst, plan)
        assert plan.makespan == pytest.approx(truth, rel=1e-6)


def test_ortools_on_a_mid_size_city_is_valid():
    inst = city_instance(np.random.default_rng(3), 40, 6, 3)
    plan = solve(inst, "ortools", time_limit_s=4.0)
    assert plan.has_plan and plan.first_plan_seconds <= plan.solve_seconds
    validate_plan(inst, plan)


# ---------------------------------------------------------------------------------------------------------
# time objective
# ---------------------------------------------------------------------------------------------------------
def _timed(inst: Instance, **timing) -> Instance:
    data = inst.to_dict()
    data["timing"] = {"cruise_speed_m_s": 10.0, **timing}
    return Instance.from_dict(data)


def test_route_seconds_by_hand():
    """One leg in, one out, a climb and descent, service and a stop, and charging at the station."""
    inst = Instance.from_dict(
        {
            "items": {"box": {"weight": 0.5}},
            "drones": [
                {
                    "name": "q",
                    "start": [0, 0],
                    "capacity": 1.0,
                    "max_range": 1000.0,
                    "charge": 0.5,
                    "battery_energy_j": 100_000.0,
                }
            ],
            "stations": [{"name": "v", "position": [300, 400], "charge_power_w": 500.0}],
            "requests": [{"name": "r", "position": [600, 0], "items": {}}],
            "timing": {
                "cruise_speed_m_s": 10.0,
                "climb_rate_m_s": 2.0,
                "cruise_altitude_m": 4.0,
                "service_s": 30.0,
                "station_stop_s": 5.0,
            },
        }
    )
    # q -> v (500 m) charge, v -> r (500 m) -> v (500 m): consumed 1.5 of a charge 0.5 -> charge 1.0 at v
    route = ("q", "v", "r", "v")
    flight = 1500.0 / 10.0
    vertical = 4 * (4.0 / 2.0)  # take-offs at q and v, two landings at v: 2 s each
    stops = 30.0 + 2 * 5.0
    charging = 1.0 * 100_000.0 / 500.0
    assert route_seconds(inst, {"q": route})["q"] == pytest.approx(flight + vertical + stops + charging)
    plan = solve(inst, "highs")
    assert plan.objective == "time" and plan.status == "optimal"
    assert plan.makespan_s == pytest.approx(plan_makespan_s(plan, inst))
    assert plan.routes["q"] == route and plan.makespan_s == pytest.approx(
        flight + vertical + stops + charging
    )


def test_time_objective_changes_the_plan():
    """With 100 s of service per request one drone serving both requests is shortest in metres (the far
    drone's move to the station decides the makespan) but slowest in seconds: the time plan splits them."""
    inst = make(
        [("r1", (10, 0), {}), ("r2", (0, 10), {})],
        [("q1", (-60, 0), 2.0, 500.0, 1.0, {}), ("q2", (0, 0), 2.0, 500.0, 1.0, {})],
        [("v", (0, 0))],
    )
    by_metre = solve(inst, "highs")
    assert by_metre.makespan == pytest.approx(60.0) and len(by_metre.routes["q2"]) == 4
    timed = _timed(inst, service_s=100.0)
    by_time = solve(timed, "highs")
    assert by_time.status == "optimal" and by_time.objective == "time"
    assert len(by_time.routes["q1"]) == len(by_time.routes["q2"]) == 3
    assert by_time.makespan_s == pytest.approx(max(route_seconds(timed, by_time.routes).values()))
    assert by_time.makespan_s < max(route_seconds(timed, by_metre.routes).values()) - 50.0
    for solver in ("heuristic", "ortools"):
        other = solve(timed, solver, time_limit_s=2.0)
        validate_plan(timed, other)
        assert other.makespan_s >= by_time.makespan_s - 1e-6


def test_time_milp_matches_the_evaluator_on_the_suite():
    """MILP objective (seconds, charging included) equals route_seconds of its plan, and is no worse than the
    distance-optimal plan measured in seconds."""
    for inst in TINY[:4]:
        data = inst.to_dict()
        data["timing"] = {"cruise_speed_m_s": 8.0, "cruise_altitude_m": 2.0, "service_s": 5.0}
        for d in data["drones"]:
            d["battery_energy_j"] = 50_000.0
        for s in data["stations"]:
            s["charge_power_w"] = 400.0
        timed = Instance.from_dict(data)
        plan = solve(timed, "highs")
        model = build_model(timed)
        res = solve_highs(model)
        assert plan.status == res.status == "optimal"
        assert res.objective == pytest.approx(plan.makespan_s, rel=1e-6)
        distance_plan = solve(inst, "highs")
        assert plan.makespan_s <= max(route_seconds(timed, distance_plan.routes).values()) + 1e-6


# ---------------------------------------------------------------------------------------------------------
# Instance.from_fleet
# ---------------------------------------------------------------------------------------------------------
FLEET = {
    "drones": [
        {
            "name": "d1",
            "position_m": (1.0, 2.0, 1.8),
            "capacity_kg": 1.0,
            "max_range_m": 900.0,
            "soc": 1.2,
            "cargo": {"medkit": 1, "water": 0},
            "battery_energy_j": 80_000.0,
            "airborne": True,
        },
        {
            "name": "d2",
            "position_m": np.array([5.0, 5.0, 0.0]),
            "capacity_kg": np.float32(1.0),
            "max_range_m": 900.0,
        },
    ],
    "stations": [{"name": "s", "position_m": (0.0, 40.0, 0.0), "charge_power_w": 400.0}],
    "requests": [{"name": "r", "position_m": np.array([30.0, 30.0]), "items": {"medkit": np.int64(1)}}],
    "item_weights_kg": {"medkit": 0.3, "water": 0.5},
}


def test_from_fleet_equals_the_json_route():
    inst = Instance.from_fleet(**FLEET, timing=Timing(2.0, climb_rate_m_s=1.0, cruise_altitude_m=1.8))
    expected = Instance.from_dict(
        {
            "name": "fleet",
            "items": {"medkit": {"weight": 0.3}, "water": {"weight": 0.5}},
            "drones": [
                {
                    "name": "d1",
                    "start": [1.0, 2.0],
                    "capacity": 1.0,
                    "max_range": 900.0,
                    "charge": 1.0,
                    "load": {"medkit": 1},
                    "battery_energy_j": 80_000.0,
                    "airborne": True,
                },
                {"name": "d2", "start": [5.0, 5.0], "capacity": 1.0, "max_range": 900.0},
            ],
            "stations": [{"name": "s", "position": [0.0, 40.0], "charge_power_w": 400.0}],
            "requests": [{"name": "r", "position": [30.0, 30.0], "items": {"medkit": 1}}],
            "timing": {"cruise_speed_m_s": 2.0, "climb_rate_m_s": 1.0, "cruise_altitude_m": 1.8},
        }
    )
    assert inst == expected
    assert Instance.from_dict(inst.to_dict()) == inst
    assert inst.objective == "time" and Instance.from_fleet(**FLEET).objective == "distance"
    plan = solve(inst, "auto", time_limit_s=10.0)
    assert plan.status == "optimal" and plan.makespan_s == pytest.approx(plan_makespan_s(plan, inst))
    assert plan.routes["d1"][1] == "r"  # carries the medkit already: straight to the request


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        (lambda f: f["drones"][0].pop("capacity_kg"), "drones[0].capacity_kg: missing"),
        (lambda f: f["drones"][1].update(position_m=5.0), "drones[1].position_m"),
        (lambda f: f["requests"][0].update(items={"sand": 1}), "requests[0].items.sand: unknown item"),
        (lambda f: f["stations"][0].update(charge_power_w=-1), "stations[0].charge_power_w"),
    ],
    ids=["missing", "position", "item", "power"],
)
def test_from_fleet_names_the_bad_field(patch, field):
    fleet = json.loads(json.dumps(FLEET, default=lambda a: a.tolist()))
    patch(fleet)
    with pytest.raises(SwarmInputError, match=field.replace("[", r"\[").replace("]", r"\]")):
        Instance.from_fleet(**fleet)


# ---------------------------------------------------------------------------------------------------------
# the city
# ---------------------------------------------------------------------------------------------------------
def test_city_instance_is_seeded_servable_and_battery_bound():
    a = city_instance(np.random.default_rng(0))
    assert a == city_instance(np.random.default_rng(0)) and a != city_instance(np.random.default_rng(1))
    assert (len(a.requests), len(a.drones), len(a.stations)) == (300, 40, 6)
    dist = a.distances()
    back = dist[: len(a.requests), list(a.station_nodes())].min(axis=1)
    assert back.max() <= 0.4 * a.drones[0].max_range_m + 1e-9
    plan = solve(a, "heuristic", time_limit_s=4.0)
    validate_plan(a, plan)
    # battery binds: the plan's longest route is longer than a full charge, so the fleet must recharge
    assert plan.makespan > a.drones[0].max_range_m
    assert sum(route_lengths(a, plan.routes).values()) > sum(d.charge * d.max_range_m for d in a.drones) / 2


def test_cli_prints_the_city_example():
    proc = _cli("plan", "--example", "city")
    assert proc.returncode == 0, proc.stderr
    inst = Instance.from_dict(json.loads(proc.stdout))
    assert len(inst.requests) >= 100 and len(inst.drones) >= 10 and len(inst.stations) >= 3
    assert inst == city_instance(np.random.default_rng(0))
    assert math.isclose(inst.drones[0].max_range_m, 2500.0)


def test_auto_picks_by_size():
    """The thresholds of benchmarks/planning.py: the MILP when small, OR-Tools mid-size, the heuristic at scale."""
    from swarm.planning.solve import auto_choice

    assert auto_choice(TINY[0]) == "highs"
    assert auto_choice(city_instance(np.random.default_rng(0), 40, 6, 3)) == "ortools"
    assert auto_choice(city_instance(np.random.default_rng(0))) == "heuristic+polish"
