"""One builder turns a scenario into the world objects every stage uses (built once per env).

:func:`build_world` reads the scenario's airframes (one load per distinct file), groups drones by airframe,
and converts buildings, wind, stations, landmarks and items into arrays and frozen objects;
:func:`make_physics` builds the physics path the env steps (``"drake"``: the Drake ``MultibodyPlant``, the
reference world; ``"fast"``: the compiled batched path of :mod:`swarm.world.fleet_physics`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.agents.control import CascadedPID, ControlGains
from swarm.agents.control_kernel import FastCascadedPID
from swarm.agents.navigation import Footprint
from swarm.errors import SwarmInputError
from swarm.scenario import Scenario
from swarm.world import battery as bt
from swarm.world.airframe import Airframe
from swarm.world.plant import BoxObstacle, WindParams, lowest_point_m

#: Height of the body origin above the ground when a drone rests on its legs (plus the contact sink).
REST_SINK_M = 0.002
PHYSICS_PATHS = ("drake", "fast")


@dataclass(frozen=True)
class WorldModel:
    """Everything the env's stages need to know about the world, as arrays and frozen objects.

    Attributes:
        scenario: The scenario it came from.
        airframes: One airframe per drone.
        groups: Airframe name -> indices of the drones flying it.
        start_poses: (N, 4) x, y, z, yaw (a drone below its resting height rests on its legs).
        buildings: The buildings as Drake boxes.
        footprints: The buildings' footprints (navigation, occlusion).
        wind: Steady wind and gusts.
        landmarks: (M, 2) building corners, then the scenario's landmarks.
        station_xy: (S, 2) station positions; ``station_charge_w`` (S,) their charging power.
        items: Item names (sorted); ``item_weights_kg`` (I,) in the same order.
        max_range_m: (N,) range on a full battery.
        capacity_kg: (N,) payload capacity.
    """

    scenario: Scenario
    airframes: tuple[Airframe, ...]
    groups: dict[str, np.ndarray]
    start_poses: np.ndarray
    buildings: tuple[BoxObstacle, ...]
    footprints: tuple[Footprint, ...]
    wind: WindParams
    landmarks: np.ndarray
    station_xy: np.ndarray
    station_charge_w: np.ndarray
    items: tuple[str, ...]
    item_weights_kg: np.ndarray
    max_range_m: np.ndarray
    capacity_kg: np.ndarray

    @property
    def n(self) -> int:
        return len(self.airframes)

    def item_weight(self, name: str) -> float:
        return float(self.item_weights_kg[self.items.index(name)])

    @property
    def station_names(self) -> list[str]:
        return [s.name for s in self.scenario.stations]

    def speed_for_throttle(self, throttle: np.ndarray) -> np.ndarray:
        """(N, 4) rotor speeds for (N, 4) throttle fractions, through each drone's own throttle map."""
        out = np.zeros_like(throttle, dtype=float)
        for idx in self.groups.values():
            out[idx] = self.airframes[idx[0]].propulsion.speed_for_throttle(throttle[idx])
        return out


def max_range_m(airframe: Airframe, cruise_speed_m_s: float = 4.0, reserve: float = 0.7) -> float:
    """Range on a full battery: hover endurance at the design payload times a cruise speed, with a reserve."""
    return reserve * bt.hover_endurance_s(airframe, airframe.design_payload_kg, dt_s=2.0) * cruise_speed_m_s


def start_poses(scenario: Scenario, airframes) -> np.ndarray:
    """(N, 4) x, y, z, yaw; a drone whose start is below its resting height rests on its legs."""
    out = []
    for d, af in zip(scenario.drones, airframes, strict=True):
        z = max(d.start_m[2], -lowest_point_m(af) + REST_SINK_M)
        out.append((d.start_m[0], d.start_m[1], z, math.radians(d.yaw_deg)))
    return np.array(out, dtype=float).reshape(-1, 4)


def world_landmarks(scenario: Scenario) -> np.ndarray:
    """(M, 2): every building's footprint corners, the scenario's extra landmarks (lamp posts), then the
    markers on the ground: each station's pad and each request's delivery point."""
    pts = [c for b in scenario.buildings for c in b.corners_m()]
    pts += [lm.position_m for lm in scenario.landmarks]
    pts += [marker for marker in ground_markers(scenario)]
    return np.array(pts, dtype=float).reshape(-1, 2)


def ground_markers(scenario: Scenario) -> list[tuple[float, float]]:
    """(x, y) of the visual markers on the ground: station pads, then request delivery points."""
    return [tuple(s.position_m[:2]) for s in scenario.stations] + [
        tuple(r.position_m) for r in scenario.requests
    ]


def footprints(scenario: Scenario) -> tuple[Footprint, ...]:
    return tuple(
        Footprint(b.center_m, (b.size_m[0] / 2, b.size_m[1] / 2), math.radians(b.yaw_deg))
        for b in scenario.buildings
    )


def build_world(scenario: Scenario) -> WorldModel:
    sc = scenario
    loaded: dict[str, Airframe] = {}
    for d in sc.drones:
        if d.airframe not in loaded:
            loaded[d.airframe] = Airframe.load(d.airframe)
    airframes = tuple(loaded[d.airframe] for d in sc.drones)
    groups = {
        name: np.array([i for i, d in enumerate(sc.drones) if d.airframe == name], dtype=int)
        for name in loaded
    }
    ranges = {name: max_range_m(af) for name, af in loaded.items()}
    buildings = tuple(
        BoxObstacle(
            (b.center_m[0], b.center_m[1], b.size_m[2] / 2),
            tuple(b.size_m),
            math.radians(b.yaw_deg),
            b.name,
            tuple(b.color),
        )
        for b in sc.buildings
    )
    w = sc.wind
    control_s = 1.0 / sc.rates.control_hz
    wind = WindParams(
        steady_m_s=tuple(w.mean_m_s),
        gust_std_m_s=(w.gust_std_m_s, w.gust_std_m_s, 0.5 * w.gust_std_m_s),
        gust_time_constant_s=w.gust_time_constant_s,
        sample_period_s=control_s / math.ceil(control_s / 0.01 - 1e-9),  # at most 10 ms, dividing the period
    )
    items = tuple(sorted(sc.items))
    return WorldModel(
        scenario=sc,
        airframes=airframes,
        groups=groups,
        start_poses=start_poses(sc, airframes),
        buildings=buildings,
        footprints=footprints(sc),
        wind=wind,
        landmarks=world_landmarks(sc),
        station_xy=np.array([s.position_m[:2] for s in sc.stations], dtype=float).reshape(-1, 2),
        station_charge_w=np.array([s.charge_power_w for s in sc.stations], dtype=float),
        items=items,
        item_weights_kg=np.array([sc.items[k].weight_kg for k in items], dtype=float),
        max_range_m=np.array([d.max_range_m or ranges[d.airframe] for d in sc.drones], dtype=float),
        capacity_kg=np.array(
            [d.capacity_kg or airframes[i].max_payload_kg for i, d in enumerate(sc.drones)], dtype=float
        ),
    )


def make_controllers(world: WorldModel, rate_hz: float) -> dict:
    """One controller per airframe group: the compiled cascaded PID (held equal to the numpy law by
    tests/test_control_kernel.py), the numpy law where the kernel does not support the gains; the airframe's own
    gains preset where it has one (``seed``, ``quad_sim``), else the seed gains."""
    out = {}
    for name, idx in world.groups.items():
        af = world.airframes[idx[0]]
        gains = ControlGains.preset(af.name if af.name in ("seed", "quad_sim") else "seed").replace(
            rate_hz=rate_hz
        )
        try:
            out[name] = FastCascadedPID.for_airframe(af, gains)
        except SwarmInputError:
            out[name] = CascadedPID.for_airframe(af, gains)
    return out


def make_physics(world: WorldModel, kind: str = "drake"):
    """The physics path: ``"drake"`` (reference) or ``"fast"`` (compiled, batched; no camera rendering)."""
    if kind == "drake":
        from swarm.env.physics import SwarmPhysics

        return SwarmPhysics(world)
    if kind == "fast":
        if world.scenario.camera.enabled:
            raise SwarmInputError(
                "physics", "the fast path renders no camera frames", "use physics='drake' with the camera on"
            )
        from swarm.world.fleet_physics import FleetPhysics

        return FleetPhysics(world.airframes, world.start_poses, buildings=world.buildings, wind=world.wind)
    raise SwarmInputError(
        "physics", f"unknown value {kind!r}", f"use one of {', '.join(map(repr, PHYSICS_PATHS))}"
    )
