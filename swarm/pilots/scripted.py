"""The scripted swarm: a ground station that plans with the PDP planner and flies every drone by waypoints.

It sees only what the env publishes: the observations and the fleet broadcast
(:class:`swarm.env.broadcast.FleetBroadcast`: each drone's estimated position and velocity, charge, cargo,
and the request board), plus the city map of the scenario. Its one command back is each drone's loading order
at its next station stop (:attr:`ScriptedSwarm.loading_orders`, applied by the mission loop with
``env.set_loading_order``).

1. **Plan**: from the broadcast (estimated position, charge, cargo) and the open requests on the board, build a PDP instance (paper section 3.3) and solve it
   (:func:`swarm.planning.solve`, ``auto`` by default). Replan when a request arrives, a drone is lost, or a
   drone's charge falls below what its legs to the next station need (checked once a second).
2. **Route to waypoints**: each drone's route (sites in order) becomes waypoints at the drone's cruise layer
   (``cruise_altitude_m + layer_spacing_m * (i mod 3 - 1)``: 1.5, 1.8, 2.1 m by default) through the
   visibility graph around the buildings (:mod:`swarm.agents.navigation`).
3. **Fly** them in ``waypoint`` action mode with the cascaded controller; at a request site hover until the
   board shows it served; at a wall-mounted site (``wall_standoff_m > 0``) fly to its approach point (the
   standoff + 2 m out from the facade, at the point's height, facing the wall), hand the drone over to its
   onboard camera approach (:attr:`ScriptedSwarm.facade_commands`, applied with ``env.approach_facade``),
   and once served back off to the approach point; at a station hover until loaded with the items the route needs next, and land to
   charge when the next leg needs more charge than the battery holds.
4. **Separation**: altitude layers, plus a priority rule: when the predicted closest approach of two airborne
   drones (from their broadcast positions and velocities, over ``horizon_s``) is closer than ``separation_m``
   horizontally while they are within 0.6 m in height, the higher-index drone climbs 0.7 m above the other (and
   steps sideways when already close).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm.agents.facade_approach import wall_points
from swarm.agents.navigation import Footprint, Roadmap, waypoints_for_route
from swarm.env.broadcast import FleetBroadcast
from swarm.scenario import Scenario

#: Time model the planner is given (seconds): mean ground speed along the roadmap, climb rate, hover at a
#: request until served, loading at a station, roadmap length over the straight line.
CRUISE_SPEED_M_S = 3.5
CLIMB_RATE_M_S = 1.0
SERVICE_S = 2.0
#: A wall-mounted point: hand-over tolerances at the approach point, and when the ground station gives up.
HANDOVER_XY_M, HANDOVER_Z_M, HANDOVER_SPEED_M_S, HANDOVER_YAW_RAD = 0.3, 0.15, 0.3, math.radians(10.0)
WALL_STOP_TIMEOUT_S = 60.0
STATION_STOP_S = 3.0
PATH_FACTOR = 1.15


@dataclass
class _Pilot:
    """One drone's flight plan."""

    route: list[str] = field(default_factory=list)  # node names after the start
    waypoints: list[tuple[np.ndarray, int]] = field(default_factory=list)
    index: int = 0
    wait_s: float = 0.0
    charging: bool = False
    at_stop: bool = False
    charge_target: float = 0.0
    done: bool = False


def _footprints(sc: Scenario) -> list[Footprint]:
    return [
        Footprint(b.center_m, (b.size_m[0] / 2, b.size_m[1] / 2), math.radians(b.yaw_deg))
        for b in sc.buildings
    ]


class ScriptedSwarm:
    """Scripted delivery pilots for every drone of a scenario (the env in waypoint mode).

    Args:
        scenario: The city (map, stations, items, fleet) the ground station knows.
        dt_s: The env step (the pilots count waiting time in steps).
        solver: Planner backend (``auto``, ``highs``, ``heuristic``, ``drake-bnb``).
        time_limit_s: Planner time limit per (re)plan.
        separation_m: Horizontal separation the deconfliction rule keeps.
        horizon_s: How far ahead it predicts the closest approach.
        low_charge_margin: Replan when the charge exceeds the remaining route's need by less than this.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        dt_s: float = 0.1,
        solver: str = "auto",
        time_limit_s: float = 5.0,
        separation_m: float = 2.0,
        horizon_s: float = 3.0,
        low_charge_margin: float = 0.05,
    ) -> None:
        self.scenario = sc = scenario
        self.dt_s = float(dt_s)
        self.n = len(sc.drones)
        self.loading_orders: dict[str, dict[str, int]] = {}
        self.facade_commands: dict[str, str] = {}  # agent -> wall-mounted request to close on now
        self.wall_points = wall_points(sc)
        self.solver = solver
        self.time_limit_s = time_limit_s
        self.separation_m = separation_m
        self.horizon_s = horizon_s
        self.low_charge_margin = low_charge_margin
        self.roadmap = Roadmap.build(_footprints(sc), margin_m=2.0)
        self.layers = np.array(
            [sc.world.cruise_altitude_m + sc.world.layer_spacing_m * ((i % 3) - 1) for i in range(self.n)]
        )
        self.pilots = [_Pilot() for _ in range(self.n)]
        self.plans: list[Any] = []
        self.replans = 0
        self._known_requests: set[str] = set()
        self._alive: set[str] = set()
        self.planned_makespan_m: float | None = None
        self.planned_makespan_s: float | None = None
        self.planned_service_makespan_s: float | None = None
        self.cruise_speed_m_s = CRUISE_SPEED_M_S
        from swarm.world.airframe import Airframe

        energy = {
            name: Airframe.load(name).battery.energy_wh * 3600.0 for name in {d.airframe for d in sc.drones}
        }
        self._battery_j = [energy[d.airframe] for d in sc.drones]
        self.bc: FleetBroadcast | None = None
        self._yaw = np.array([math.radians(d.yaw_deg) for d in sc.drones])

    @classmethod
    def for_env(cls, env, **kwargs) -> ScriptedSwarm:
        """A ground station for ``env`` (its scenario and step; the env must fly in waypoint mode)."""
        if env.action_mode != "waypoint":
            raise ValueError("ScriptedSwarm flies in waypoint mode: make the env with action_mode='waypoint'")
        return cls(env.scenario, dt_s=env.dt_s, **kwargs)

    # ----- planning ----------------------------------------------------------------------------------
    def instance(self):
        """The PDP instance of the current situation (alive drones, open requests), in seconds."""
        from swarm.planning import Instance, Timing

        bc, sc = self.bc, self.scenario
        drones = [
            dict(name=agent, position_m=bc.position_m[i], capacity_kg=bc.capacity_kg[i], max_range_m=bc.max_range_m[i],
                 soc=max(float(bc.soc[i]), 1e-3), cargo=bc.cargo[i], battery_energy_j=self._battery_j[i],
                 airborne=bool(bc.position_m[i, 2] > 0.5))
            for i, agent in enumerate(bc.agents)
            if bc.alive[i] and bc.active[i]
        ]  # fmt: skip
        return Instance.from_fleet(
            drones=drones,
            stations=[dict(name=s.name, position_m=s.position_m[:2], charge_power_w=s.charge_power_w) for s in sc.stations],
            requests=[dict(name=q.name, position_m=q.position_m, items=q.items) for q in bc.open_requests()],
            item_weights_kg={k: v.weight_kg for k, v in sc.items.items()},
            timing=Timing(cruise_speed_m_s=self.cruise_speed_m_s, climb_rate_m_s=CLIMB_RATE_M_S,
                          cruise_altitude_m=float(sc.world.cruise_altitude_m), service_s=SERVICE_S,
                          station_stop_s=STATION_STOP_S, path_factor=PATH_FACTOR),
            name=sc.name,
        )  # fmt: skip

    def plan(self) -> None:
        """(Re)plan every alive drone's route."""
        from swarm.planning import solve

        bc = self.bc
        inst = self.instance()
        if not inst.drones:
            return
        plan = solve(inst, solver=self.solver, time_limit_s=self.time_limit_s)
        self.plans.append(plan)
        if self.planned_makespan_m is None and plan.makespan is not None:
            self.planned_makespan_m = float(plan.makespan)
        from swarm.planning import plan_makespan_s, route_seconds

        span = plan_makespan_s(plan, inst)
        if span is not None:  # mission time at which this plan expects its last drone down at its station
            self.planned_makespan_s = bc.time_s + float(span)
        requests = {q.name for q in inst.requests}
        served_by = {}
        for agent, route in plan.routes.items():  # each route up to its last request
            last = max((k for k, v in enumerate(route) if v in requests), default=-1)
            if last > 0:
                served_by[agent] = tuple(route[: last + 1])
        if served_by:  # when this plan expects the last request served (what the mission's makespan measures)
            self.planned_service_makespan_s = bc.time_s + max(route_seconds(inst, served_by).values())
        positions = {n: np.asarray(p, dtype=float) for n, p in self._site_positions().items()}
        stations = {s.name: s for s in self.scenario.stations}
        for i, agent in enumerate(bc.agents):
            if agent not in plan.routes:
                continue
            route = list(plan.routes[agent][1:])
            start = bc.position_m[i, :2]
            if all(n in stations for n in route) and np.hypot(*(start - positions[route[-1]])) < 6.0:
                self.pilots[i] = _Pilot(route=route, done=True)  # parked at its station already: stay down
                continue
            # station stops go to the drone's own spot: on the pad ring when it may load or charge there, on
            # its own outer spot at the end of its route (so drones never converge on one point)
            sites = [start] + [
                self._pad_spot(i, stations[n], charging=k < len(route) - 1)[:2]
                if n in stations
                else positions[n]
                for k, n in enumerate(route)
            ]
            wps = waypoints_for_route(self.roadmap, sites, float(self.layers[i]))
            if bc.position_m[i, 2] < 0.5 * self.layers[i]:  # on the ground: climb first
                wps.insert(0, (np.array([start[0], start[1], self.layers[i]]), -1))
            self.pilots[i] = _Pilot(route=route, waypoints=wps)
        self.replans += 1
        self._known_requests = {r.name for r in bc.requests}
        self._alive = self._active_agents()

    def _active_agents(self) -> set[str]:
        bc = self.bc
        return {a for a, on in zip(bc.agents, bc.active) if on}

    def _site_positions(self) -> dict[str, np.ndarray]:
        out = {s.name: np.asarray(s.position_m[:2], dtype=float) for s in self.scenario.stations}
        for r in self.bc.requests:
            w = self.wall_points.get(r.name)
            out[r.name] = np.asarray(r.position_m, dtype=float) if w is None else w.approach_point()[:2]
        return out

    def _needs_replan(self) -> bool:
        bc = self.bc
        if {r.name for r in bc.requests} - self._known_requests:
            return True
        if self._alive - self._active_agents():
            return True
        self._low_check = getattr(self, "_low_check", 0) + 1
        recent = bc.time_s - getattr(self, "_low_replan_s", -1e9) < 10.0
        if self._low_check % 10 == 0 and not recent and self._battery_low():
            self._low_replan_s = bc.time_s  # once a second at most, and 10 s apart: no replanning storms
            return True
        return False

    def _battery_low(self) -> bool:
        bc = self.bc
        positions = self._site_positions()
        for i in range(self.n):
            pilot = self.pilots[i]
            if not bc.active[i] or pilot.done or pilot.charging or not pilot.waypoints:
                continue
            if pilot.waypoints[pilot.index][1] <= 0:
                continue
            if bc.soc[i] < self._charge_needed(i, pilot, positions):
                return True
        return False

    # ----- acting ------------------------------------------------------------------------------------
    def actions(self, observations, broadcast: FleetBroadcast) -> dict[str, np.ndarray]:
        """Waypoint actions for every live agent, from the broadcast (the observations are not needed)."""
        self.bc = bc = broadcast
        self.loading_orders = {}
        self.facade_commands = {}
        if not self.plans or self._needs_replan():
            self.plan()
        stations = {s.name: s for s in self.scenario.stations}
        positions = self._site_positions()
        acts: dict[str, np.ndarray] = {}
        for i, agent in enumerate(bc.agents):
            if not bc.active[i]:
                continue
            pilot = self.pilots[i]
            pos = bc.position_m[i]
            if pilot.done or not pilot.waypoints:
                target = self._park(i, pos, stations)
                acts[agent] = np.array([*target, bc.yaw_rad[i]], dtype=np.float32)
                continue
            wp, tag = pilot.waypoints[pilot.index]
            target = wp.copy()
            site = pilot.route[tag - 1] if tag > 0 else None
            reached = np.hypot(*(pos[:2] - wp[:2])) < 0.7 and abs(pos[2] - wp[2]) < 0.4
            if site is not None and site in stations and np.hypot(*(pos[:2] - wp[:2])) < 0.7:
                pilot.at_stop = True  # stays set while it lands on its pad spot beside the station
            if site is not None and (pilot.at_stop or np.hypot(*(pos[:2] - wp[:2])) < 0.7):
                if site in stations:
                    reached = self._station_stop(i, pilot, site, stations, positions, target)
                elif site in self.wall_points:
                    pilot.at_stop = True
                    reached = self._wall_stop(i, pilot, site, target)
                else:
                    req = bc.request(site)
                    pilot.wait_s += self.dt_s
                    reached = (not req.open) or pilot.wait_s > 15.0
            if reached:
                pilot.index += 1
                pilot.wait_s = 0.0
                pilot.charging = False
                pilot.at_stop = False
                if pilot.index >= len(pilot.waypoints):
                    pilot.done = True
            target = self._separate(i, target)
            acts[agent] = np.array(
                [target[0], target[1], target[2], self._heading(i, pos, target)], dtype=np.float32
            )
        return acts

    def _heading(self, i: int, pos: np.ndarray, target: np.ndarray) -> float:
        """Face the direction of travel (the forward camera sees what the drone flies into); hold it near the target."""
        d = target[:2] - pos[:2]
        if np.hypot(*d) > 1.5:
            self._yaw[i] = math.atan2(d[1], d[0])
        return float(self._yaw[i])

    def _wall_stop(self, i: int, pilot: _Pilot, site: str, target: np.ndarray) -> bool:
        """At a wall-mounted site: down to the approach point facing the wall, hand over, back off once served."""
        bc, w = self.bc, self.wall_points[site]
        pilot.wait_s += self.dt_s
        approach = w.approach_point()
        target[:] = approach
        self._yaw[i] = w.yaw_rad
        pos = bc.position_m[i]
        off = np.hypot(*(pos[:2] - approach[:2]))
        if not bc.request(site).open:
            return off < 0.5  # served: back at the approach point, go on
        if pilot.wait_s > WALL_STOP_TIMEOUT_S:
            return True
        yaw_err = abs((bc.yaw_rad[i] - w.yaw_rad + math.pi) % (2 * math.pi) - math.pi)
        if (off < HANDOVER_XY_M and abs(pos[2] - approach[2]) < HANDOVER_Z_M and yaw_err < HANDOVER_YAW_RAD
                and np.linalg.norm(bc.velocity_m_s[i]) < HANDOVER_SPEED_M_S):  # fmt: skip
            self.facade_commands[bc.agents[i]] = site  # (again after an aborted or missed approach: a retry)
        return False

    def _station_stop(self, i, pilot: _Pilot, site, stations, positions, target: np.ndarray) -> bool:
        """At a station on the route: load what the next legs need; land and charge if the battery is short."""
        bc = self.bc
        need = self._charge_needed(i, pilot, positions)
        self.loading_orders[bc.agents[i]] = self._order_after(pilot, positions)
        last = pilot.index == len(pilot.waypoints) - 1
        if last:
            target[:] = self._pad_spot(i, stations[site], charging=False)
            return False  # final stop: land and stay
        if pilot.charging or bc.soc[i] < need + self.low_charge_margin:
            pilot.charging = True
            pilot.charge_target = min(0.98, need + 2 * self.low_charge_margin)
            target[:] = self._pad_spot(i, stations[site], charging=True)
            return bc.soc[i] >= pilot.charge_target and bc.at_station[i] == site
        return bc.at_station[i] == site

    def _pad_spot(self, i: int, station, *, charging: bool) -> np.ndarray:
        """Where drone ``i`` lands at ``station``.

        Charging needs the pad: the centre and six spots 1 m around it (within the 1.5 m charging radius), by
        drone index. Otherwise every drone has its own spot on rings 2.5 m, 4 m, ... out (six, then more, per
        ring), so drones ending their routes at the same station never land on each other.
        """
        if charging:
            k = i % 7
            r, ang = (0.0, 0.0) if k == 0 else (1.0, 2 * math.pi * (k - 1) / 6)
        else:
            ring, k = 0, i
            while k >= 6 * (ring + 1):
                k -= 6 * (ring + 1)
                ring += 1
            r, ang = 2.5 + 1.5 * ring, 2 * math.pi * k / (6 * (ring + 1)) + 0.3 * ring
        x = station.position_m[0] + r * math.cos(ang)
        y = station.position_m[1] + r * math.sin(ang)
        sx, sy = self.scenario.world.size_m
        return np.array([min(max(x, 0.5), sx - 0.5), min(max(y, 0.5), sy - 0.5), 0.12])

    def _park(self, i, position, stations) -> np.ndarray:
        """A drone with nothing to do: stays down where it is, or lands on its own spot at the nearest station."""
        p = np.array(position, dtype=float)
        if p[2] < 0.5 or not stations:
            return np.array([p[0], p[1], 0.0])
        nearest = min(
            stations.values(), key=lambda s: math.hypot(s.position_m[0] - p[0], s.position_m[1] - p[1])
        )
        spot = self._pad_spot(i, nearest, charging=False)
        if math.hypot(spot[0] - p[0], spot[1] - p[1]) > 1.0:  # fly over it first
            spot[2] = self.layers[i]
        return spot

    def _order_after(self, pilot: _Pilot, positions) -> dict[str, int]:
        """Items the route delivers between this station and the next one."""
        stations = {s.name for s in self.scenario.stations}
        current_site_idx = pilot.waypoints[pilot.index][1]
        order: dict[str, int] = {}
        for name in pilot.route[current_site_idx:]:
            if name in stations:
                break
            for item, n in self.bc.request(name).items.items():
                if n > 0:
                    order[item] = order.get(item, 0) + n
        return order

    def _charge_needed(self, i: int, pilot: _Pilot, positions) -> float:
        """Charge the legs up to the next station need (flown path length over the range)."""
        stations = {s.name for s in self.scenario.stations}
        k = pilot.waypoints[pilot.index][1]
        here = positions[pilot.route[k - 1]]
        length = 0.0
        for name in pilot.route[k:]:
            nxt = positions[name]
            length += self.roadmap.path_length(here, nxt)
            here = nxt
            if name in stations:
                break
        return length / float(self.bc.max_range_m[i])

    def _separate(self, i: int, target: np.ndarray) -> np.ndarray:
        """Deconflict with higher-priority (lower-index) drones and moving obstacles: predict the closest approach over the next
        ``horizon_s`` from the broadcast positions and velocities; if it comes within ``separation_m``
        horizontally while the two are within 0.6 m in height, climb 0.7 m above the other drone and, when
        already close, also step sideways away from it."""
        bc = self.bc
        p, v = bc.position_m[i], bc.velocity_m_s[i]
        if p[2] < 0.5:
            return target
        out = target.copy()
        # higher-priority drones (vectorised), then the moving obstacles
        up = np.flatnonzero(bc.alive[:i] & (bc.position_m[:i, 2] >= 0.5))
        pos_o = [bc.position_m[up]]
        vel_o = [bc.velocity_m_s[up]]
        rad_o = [np.zeros(len(up))]
        if bc.obstacles:
            a = np.array([q for q, _ in bc.obstacles]).reshape(-1, 3)
            b = np.array([q for q, _ in bc.obstacles_soon]).reshape(-1, 3)
            pos_o.append(a)
            vel_o.append((b - a) / 0.1)
            rad_o.append(np.array([r for _, r in bc.obstacles]))
        pos_o, vel_o, rad_o = np.concatenate(pos_o), np.concatenate(vel_o), np.concatenate(rad_o)
        if len(pos_o) == 0:
            return out
        rel = pos_o - p
        vrel = vel_o - v
        speed2 = np.einsum("ij,ij->i", vrel[:, :2], vrel[:, :2])
        t_cpa = np.where(
            speed2 < 1e-9, 0.0, -np.einsum("ij,ij->i", rel[:, :2], vrel[:, :2]) / np.maximum(speed2, 1e-9)
        )
        t_cpa = np.clip(t_cpa, 0.0, self.horizon_s)
        cpa = rel[:, :2] + t_cpa[:, None] * vrel[:, :2]
        conflict = (np.hypot(cpa[:, 0], cpa[:, 1]) < self.separation_m + rad_o) & (
            np.abs(rel[:, 2]) < 0.6 + rad_o
        )
        for j in np.flatnonzero(conflict):  # in priority order, as before
            out[2] = max(out[2], pos_o[j, 2] + 0.7 + rad_o[j])
            d = np.hypot(*rel[j, :2])
            if d < self.separation_m + rad_o[j]:
                away = -rel[j, :2] / max(d, 1e-3)
                out[:2] = p[:2] + 1.5 * away
        return out
