"""The scripted ground station's rules that the 100-drone city (``swarm/scenarios/city_100.toml``) relies on.

The full mission (100 drones, 60 requests, about 160 s simulated) takes about 15 min of wall time on this
machine, so it is a benchmark (``benchmarks/city.py``: served, collisions, crashes and flips per seed), and this
module holds the rules that made it clean, each on the situation the mission met:

* a replan caught a drone within the roadmap's 2 m margin of a building (cutting a corner, stopped to give
  way): from inside a grown footprint no roadmap node is visible and its path was the straight line to the next
  site, through the city (two drones flew into buildings at cruise);
* a drone giving way climbed over a higher-priority drone that was descending to its layer: the two crossed
  (a collision at 6 s at a station); one cleared to lift off was not seen below 0.5 m;
* landing spots beyond the world's edge (clipped onto each other) and drones drifting out of bounds there.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from swarm.agents.navigation import visible
from swarm.citygen import city_scenario_path
from swarm.env.broadcast import FleetBroadcast
from swarm.env.safety import COLLISION_RADIUS_M
from swarm.pilots import ScriptedSwarm
from swarm.pilots.scripted import GIVE_WAY_FLOOR_M, GIVE_WAY_OVER_M, GIVE_WAY_UNDER_M, WORLD_EDGE_M
from swarm.scenario import Scenario, with_num_drones

SCENARIOS = Path(__file__).parent / "scenarios"


@pytest.fixture(scope="module")
def city() -> ScriptedSwarm:
    return ScriptedSwarm(Scenario.load(city_scenario_path("city_100")))


def _near_buildings(pilot: ScriptedSwarm) -> np.ndarray:
    """Points 0.5-1.9 m off every face and corner of every building (inside the roadmap's 2 m margin)."""
    pts = []
    for fp in pilot.roadmap.footprints:
        hx, hy = fp.half_size
        for off in (0.5, 1.2, 1.9):
            for u in (-0.9, 0.0, 0.9):
                pts += [(u * hx, hy + off), (u * hx, -hy - off), (hx + off, u * hy), (-hx - off, u * hy)]
            pts += [(hx + off, hy + off), (-hx - off, -hy - off)]
        c, s = math.cos(fp.yaw_rad), math.sin(fp.yaw_rad)
        pts_w = [(fp.center[0] + c * a - s * b, fp.center[1] + s * a + c * b) for a, b in pts[-38:]]
        pts[-38:] = pts_w
    sx, sy = pilot.scenario.world.size_m
    return np.array([p for p in pts if 0 < p[0] < sx and 0 < p[1] < sy])


def test_a_route_from_inside_a_buildings_margin_goes_around_the_city(city):
    starts = _near_buildings(city)[::25]  # 36 of them, round every block
    goals = [np.array(r.position_m) for r in city.scenario.requests[:2]]
    fps = city.roadmap.footprints
    straight_through = 0
    for start in starts:
        for goal in goals:
            # the roadmap's own fallback from inside a grown footprint: the straight line (what flew into buildings)
            if not visible(start, goal, fps, COLLISION_RADIUS_M):
                straight_through += city.roadmap.path(start, goal).shape[0] == 2
            wps = city.route_waypoints(0, np.array([start[0], start[1], 1.5]), [goal])
            poly = [start] + [w[:2] for w, _ in wps]
            for a, b in zip(poly[:-1], poly[1:]):
                assert visible(a, b, fps, COLLISION_RADIUS_M + 0.2), (start, goal, a, b)
            assert np.allclose(wps[-1][0][:2], goal) and wps[-1][1] == 1
    assert straight_through > 20  # the situation is real: those routes would have crossed buildings


def test_every_drone_has_its_own_landing_spot_inside_the_world_and_off_the_buildings(city):
    sx, sy = city.scenario.world.size_m
    for station in city.scenario.stations:
        spots = np.array([city._pad_spot(i, station, charging=False)[:2] for i in range(city.n)])
        gaps = np.linalg.norm(spots[:, None] - spots[None], axis=2) + np.eye(city.n) * 1e9
        assert gaps.min() > 1.4  # rotor spans are 0.6 m
        assert spots.min() >= WORLD_EDGE_M and spots[:, 0].max() <= sx - WORLD_EDGE_M
        assert spots[:, 1].max() <= sy - WORLD_EDGE_M
        for p in spots:
            assert not any(fp.contains(p, city.roadmap.margin_m) for fp in city.roadmap.footprints)


def _broadcast(sc: Scenario, position_m, velocity_m_s) -> FleetBroadcast:
    n = len(position_m)
    return FleetBroadcast(
        time_s=10.0, agents=tuple(f"drone_{i}" for i in range(n)), active=np.ones(n, bool),
        position_m=np.array(position_m, float), yaw_rad=np.zeros(n), velocity_m_s=np.array(velocity_m_s, float),
        soc=np.ones(n), cargo=tuple({} for _ in range(n)), capacity_kg=np.ones(n), alive=np.ones(n, bool),
        at_station=("",) * n, max_range_m=np.full(n, 1e4), requests=(),
    )  # fmt: skip


@pytest.fixture()
def pair() -> ScriptedSwarm:
    sc = with_num_drones(Scenario.load(SCENARIOS / "one_delivery.toml"), 2)
    sc = dataclasses.replace(sc, buildings=())
    return ScriptedSwarm(sc)


def test_a_drone_giving_way_passes_under_one_descending_to_its_layer(pair):
    """drone_0 (priority) returns from 3.1 m to its 1.8 m layer 1.5 m away; drone_1 at 1.8 m, headed across
    drone_0's spot, stops and goes under drone_0's lowest (it used to climb through it)."""
    pair.bc = _broadcast(pair.scenario, [[10.0, 10.0, 3.1], [11.5, 10.0, 1.8]], [[0, 0, -0.7], [0, 0, 0]])
    pair._target_z[0] = 1.8
    out = pair._separate(1, np.array([6.0, 10.0, 1.8]))
    np.testing.assert_allclose(out[:2], [11.5, 10.0])  # stopped
    assert GIVE_WAY_FLOOR_M <= out[2] <= 1.8 - GIVE_WAY_UNDER_M + 1e-9


def test_a_drone_giving_way_with_no_room_under_steps_aside_at_its_height(pair):
    """drone_0 comes down to land 1.5 m from drone_1: no room under it, so drone_1 holds 1.8 m and moves away."""
    pair.bc = _broadcast(pair.scenario, [[10.0, 10.0, 3.1], [11.5, 10.0, 1.8]], [[0, 0, -0.7], [0, 0, 0]])
    pair._target_z[0] = 0.12
    out = pair._separate(1, np.array([6.0, 10.0, 1.8]))
    assert out[2] == pytest.approx(1.8)
    assert np.hypot(*(out[:2] - [10.0, 10.0])) > 1.5 + 1.0  # away from drone_0


def test_a_drone_cleared_to_lift_off_is_seen_from_the_ground(pair):
    """drone_0, cleared to climb out to 1.5 m, is still on the ground under drone_1's path: drone_1 stops and
    goes over its climb-out height (a drone below 0.5 m used to be ignored)."""
    pair.bc = _broadcast(pair.scenario, [[10.0, 10.0, 0.1], [11.0, 10.0, 1.8]], [[0, 0, 0], [0, 0, 0]])
    pair._vertical[0], pair._climb_z[0] = 1, 1.5
    out = pair._separate(1, np.array([6.0, 10.0, 1.8]))
    np.testing.assert_allclose(out[:2], [11.0, 10.0])
    assert out[2] >= 1.5 + GIVE_WAY_OVER_M - 1e-9


def test_a_step_aside_next_to_a_corner_does_not_cut_it(city):
    """At a block's corner the step aside goes where its straight way keeps clear of the building (or nowhere)."""
    fp = city.roadmap.footprints[0]  # block_0_0: 16-40 m square
    corner = np.array([fp.center[0] + fp.half_size[0], fp.center[1] + fp.half_size[1]])
    p = corner + 1.2  # 1.2 m off the corner, diagonally (inside the 2 m roadmap margin)
    moved = 0
    for away in ([-1.0, 0.0], [0.0, -1.0], [-1.0, -1.0], [1.0, 1.0]):
        q = city._aside(p, np.array(away))
        assert visible(p, q, city.roadmap.footprints, 1.0 - 1e-6), (away, q)
        moved += not np.allclose(q, p)
    assert moved >= 2  # away from the block it does step aside
