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
   visibility graph around the buildings (:mod:`swarm.agents.navigation`); a drone replanned within the
   graph's 2 m margin of a building first moves straight out of it (:meth:`ScriptedSwarm.route_waypoints`).
   Every target stays :data:`WORLD_EDGE_M` inside the world.
3. **Fly** them in ``waypoint`` action mode with the cascaded controller; at a request site hover until the
   board shows it served; at a wall-mounted site (``wall_standoff_m > 0``) fly to its approach point (the
   standoff + 2 m out from the facade, at the point's height, facing the wall), hand the drone over to its
   onboard camera approach (:attr:`ScriptedSwarm.facade_commands`, applied with ``env.approach_facade``),
   and once served back off to the approach point; at a station hover until loaded with the items the route needs next, and land to
   charge when the next leg needs more charge than the battery holds.
4. **Separation**: altitude layers, plus a priority rule: when the predicted closest approach of two airborne
   drones (from their broadcast positions and velocities, over ``horizon_s``) is closer than ``separation_m``
   horizontally while the heights they pass through (to the heights the ground station sent them to) come
   within 0.6 m, the drone of lower priority stops its horizontal motion and gets clear without crossing the
   other's height: 0.7 m over it unless the other is above, then 0.5 m under it when there is room
   (:data:`GIVE_WAY_FLOOR_M`), else it steps aside at its height, until the conflict is gone (priority: a drone
   cleared for a lift-off or a descent, rule 5, before the others, from the ground up; then the lower index).
5. **Lift-off and landing clearance** (a vertiport's rule, for packed station parks): drones climb out and
   descend vertically over their own spot, and the ground station clears one vertical movement at a time
   within ``clearance_m`` horizontally: a drone lifts off only when no other drone within that radius (now or
   at its predicted closest approach) is in the air up to 1.5 m above its cruise layer or moving vertically,
   and descends only when none is below it; lower-index drones first; the others wait on the ground or hover
   over their spot. A stop at a station on the way (loading, charging) claims one of its
   :data:`PADS` pads (1.2 m out, inside the site and charging radius, 2.1 m apart) and frees it on leaving;
   with every pad taken the drone waits on the ground, or hovers over its own outer spot at its layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm.agents.facade_approach import wall_points
from swarm.agents.navigation import Footprint, Roadmap, visible, waypoints_for_route
from swarm.env.broadcast import FleetBroadcast
from swarm.geometry import wrap_angle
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
#: A drone that gives way holds (stopped, climbed clear) this long after the conflict is gone, and a conflict
#: only ends once the closest approach clears the separation by this margin (no chattering between the two).
GIVE_WAY_HOLD_S = 1.0
GIVE_WAY_MARGIN_M = 0.5
#: The heading setpoint turns at most this fast (a sudden half turn at speed and full load saturates the motors).
YAW_RATE_RAD_S = 1.5
#: Pads per station (loading and charging), on a 1.2 m circle around it.
PADS = 3
#: Every target stays this far inside the world's edges (a drone drifting past the edge by 1 m is out of bounds).
WORLD_EDGE_M = 3.0
#: A drone giving way passes this far over another's highest or under its lowest (the drones' collision cylinders
#: are 0.24 m tall), never below GIVE_WAY_FLOOR_M; it counts the other as above it from ABOVE_M higher up.
GIVE_WAY_OVER_M, GIVE_WAY_UNDER_M, GIVE_WAY_FLOOR_M, ABOVE_M = 0.7, 0.5, 0.9, 0.25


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


def closest_approach_xy(rel: np.ndarray, vrel: np.ndarray, horizon_s: float) -> np.ndarray:
    """(M, 2) horizontal offsets at the closest approach within ``[0, horizon_s]`` of points ``rel`` (M, 2) away
    moving at ``vrel`` (M, 2) relative to the observer (now, for points at rest relative to it)."""
    speed2 = np.einsum("ij,ij->i", vrel, vrel)
    t = np.where(speed2 < 1e-9, 0.0, -np.einsum("ij,ij->i", rel, vrel) / np.maximum(speed2, 1e-9))
    return rel + np.clip(t, 0.0, horizon_s)[:, None] * vrel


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
        clearance_m: Radius within which lift-offs and descents are cleared one at a time.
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
        clearance_m: float = 2.5,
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
        self.clearance_m = float(clearance_m)
        self._give_way_until_s = np.full(self.n, -np.inf)  # giving way to another drone until then
        self._give_way_z = np.zeros(self.n)  # at this height (above or below the others, or held)
        self._give_way_dir = np.zeros(self.n, dtype=int)  # +1 over the others, -1 under them, 0 aside
        self._give_way_xy = np.zeros((self.n, 2))  # stopped over this point
        self._target_z = np.full(self.n, np.nan)  # each drone's target height of the last step
        self._spots: dict[str, list[np.ndarray]] = {}  # each station's landing spots, in order
        self._spot_rings: dict[str, int] = {}  # rings of them laid out so far
        self._vertical = np.zeros(
            self.n, dtype=int
        )  # cleared vertical movement: 1 climbing out, 2 descending
        self._climb_xy = np.zeros((self.n, 2))  # the spot a drone climbs out over
        self._climb_z = np.zeros(self.n)  # and the height it climbs to
        self._pads: dict[str, dict[int, int]] = {s.name: {} for s in sc.stations}  # pad -> charging drone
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
        for name, pads in self._pads.items():  # a pad stays taken while its drone is down at that station
            for k in [
                k for k, i in pads.items() if not (bc.at_station[i] == name and bc.position_m[i, 2] < 0.3)
            ]:
                del pads[k]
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
            sites = [
                self._pad_spot(i, stations[n], charging=k < len(route) - 1)[:2]
                if n in stations
                else positions[n]
                for k, n in enumerate(route)
            ]
            wps = self.route_waypoints(i, bc.position_m[i], sites)
            self.pilots[i] = _Pilot(route=route, waypoints=wps)
        self.replans += 1
        self._known_requests = {r.name for r in bc.requests}
        self._alive = self._active_agents()

    def route_waypoints(self, i: int, position_m: np.ndarray, sites_xy: list) -> list[tuple[np.ndarray, int]]:
        """Drone ``i``'s waypoints (x, y, z; site tag) from ``position_m`` through ``sites_xy`` at its layer.

        On the ground it climbs over its spot first. Within the roadmap's margin of a building (a corner cut,
        a stop to give way) it first moves straight out of that margin: from inside a grown footprint no
        roadmap node is visible and the path would be the straight line to the next site, through buildings.
        """
        start = np.asarray(position_m[:2], dtype=float)
        layer = float(self.layers[i])
        exit_xy = self._out_of_margin(start)
        wps = waypoints_for_route(self.roadmap, [exit_xy, *sites_xy], layer)
        if np.hypot(*(exit_xy - start)) > 1e-9:
            wps.insert(0, (np.array([exit_xy[0], exit_xy[1], layer]), -1))
        if position_m[2] < 0.5 * layer:  # on the ground: climb first
            wps.insert(0, (np.array([start[0], start[1], layer]), -1))
        return wps

    def _aside(self, xy: np.ndarray, away: np.ndarray) -> np.ndarray:
        """A point 2.5 m from ``xy`` along ``away`` (or across it, either side) whose straight way there keeps
        1 m clear of every building and ends outside their roadmap margin; ``xy`` itself if none does (a
        step aside next to a corner must not cut it)."""
        n = float(np.hypot(*away))
        if n < 1e-9:
            return np.array(xy, dtype=float)
        u = away / n
        rm = self.roadmap
        for d in (u, np.array([-u[1], u[0]]), np.array([u[1], -u[0]])):
            q = xy + 2.5 * d
            if visible(xy, q, rm.footprints, 1.0) and not any(
                fp.contains(q, rm.margin_m) for fp in rm.footprints
            ):
                return q
        return np.array(xy, dtype=float)

    def _out_of_margin(self, xy: np.ndarray) -> np.ndarray:
        """The nearest point to ``xy`` outside every building footprint grown by the roadmap's margin (``xy``
        itself when it is outside already): pushed out across the nearest face, as far as the roadmap's corner
        nodes lie (so every node the building does not hide is visible from it)."""
        out = np.array(xy, dtype=float)
        rm = self.roadmap
        clear = rm.margin_m * 1.05 + 0.05
        for _ in range(3):  # (a push out of one footprint into another's margin: again from there)
            inside = [fp for fp in rm.footprints if fp.contains(out, rm.margin_m)]
            if not inside:
                break
            for fp in inside:
                c, s = math.cos(fp.yaw_rad), math.sin(fp.yaw_rad)
                d = out - np.asarray(fp.center)
                local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
                room = np.asarray(fp.half_size) + clear - np.abs(local)
                k = int(np.argmin(room))
                local[k] = math.copysign(fp.half_size[k] + clear, local[k] if local[k] != 0.0 else 1.0)
                out = np.asarray(fp.center) + np.array(
                    [c * local[0] - s * local[1], s * local[0] + c * local[1]]
                )
        return out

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
        cleared: list[np.ndarray] = []  # spots cleared for a vertical movement this step
        for i, agent in enumerate(bc.agents):
            if not bc.active[i]:
                continue
            pilot = self.pilots[i]
            pos = bc.position_m[i]
            if pilot.done or not pilot.waypoints:
                target = self._commit(i, self._vertical_rules(i, pos, self._park(i, pos, stations), cleared))
                acts[agent] = np.array([*target, bc.yaw_rad[i]], dtype=np.float32)
                continue
            wp, tag = pilot.waypoints[pilot.index]
            site = pilot.route[tag - 1] if tag > 0 else None
            if site in stations and pilot.index < len(pilot.waypoints) - 1:  # a stop on the way: a pad for it
                wp = self._stop_spot(i, pilot, site, stations, wp)
                if wp is None:  # every pad taken: wait down, or hold over its own outer spot
                    hold = self._pad_spot(i, stations[site], charging=False)
                    hold[2] = 0.0 if pos[2] < 0.3 else self.layers[i]
                    target = self._commit(
                        i,
                        self._separate(
                            i,
                            self._vertical_rules(
                                i, pos, np.array([pos[0], pos[1], 0.0]) if pos[2] < 0.3 else hold, cleared
                            ),
                        ),
                    )
                    acts[agent] = np.array([*target[:3], self._heading(i, pos, target)], dtype=np.float32)
                    continue
            target = wp.copy()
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
                if site in stations:
                    self._release_pad(i)
                pilot.charging = False
                pilot.at_stop = False
                if pilot.index >= len(pilot.waypoints):
                    pilot.done = True
            target = self._commit(i, self._separate(i, self._vertical_rules(i, pos, target, cleared)))
            acts[agent] = np.array(
                [target[0], target[1], target[2], self._heading(i, pos, target)], dtype=np.float32
            )
        return acts

    def _commit(self, i: int, target: np.ndarray) -> np.ndarray:
        """Drone ``i``'s target of this step, kept :data:`WORLD_EDGE_M` inside the world and remembered (the
        heights it is headed for are what the others' give-way rule reads)."""
        sx, sy = self.scenario.world.size_m
        out = np.array(target, dtype=float)
        out[0] = min(max(out[0], WORLD_EDGE_M), sx - WORLD_EDGE_M)
        out[1] = min(max(out[1], WORLD_EDGE_M), sy - WORLD_EDGE_M)
        self._target_z[i] = out[2]
        return out

    def _heading(self, i: int, pos: np.ndarray, target: np.ndarray) -> float:
        """Face the direction of travel (the forward camera sees what the drone flies into), turning at most
        :data:`YAW_RATE_RAD_S`; hold the heading near the target and while giving way (stopping)."""
        d = target[:2] - pos[:2]
        if np.hypot(*d) > 1.5 and self._give_way_until_s[i] <= self.bc.time_s:
            turn = wrap_angle(math.atan2(d[1], d[0]) - self._yaw[i])
            step = YAW_RATE_RAD_S * self.dt_s
            self._yaw[i] = wrap_angle(self._yaw[i] + min(max(turn, -step), step))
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
        yaw_err = abs(wrap_angle(bc.yaw_rad[i] - w.yaw_rad))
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
            pad = self._claim_pad(i, site)
            target[:] = self._pad_spot(i, stations[site], charging=pad is not None, pad=pad)
            return pad is not None and bc.soc[i] >= pilot.charge_target and bc.at_station[i] == site
        return bc.at_station[i] == site

    def _stop_spot(self, i: int, pilot: _Pilot, site: str, stations, wp: np.ndarray) -> np.ndarray | None:
        """Where drone ``i`` makes its stop at station ``site``: where it is when it is there already, else over
        its claimed pad at its layer; ``None`` while every pad is taken."""
        bc = self.bc
        if bc.at_station[i] == site and not pilot.charging:
            return np.array([bc.position_m[i, 0], bc.position_m[i, 1], wp[2]])
        pad = self._claim_pad(i, site)
        if pad is None:
            return None
        spot = self._pad_spot(i, stations[site], charging=True, pad=pad)
        return np.array([spot[0], spot[1], wp[2]])

    def _claim_pad(self, i: int, station: str) -> int | None:
        """The charging pad drone ``i`` holds at ``station`` (a free one is claimed), ``None`` if all are taken."""
        pads = self._pads[station]
        for k, owner in pads.items():
            if owner == i:
                return k
        free = [k for k in range(PADS) if k not in pads]
        if not free:
            return None
        pads[free[0]] = i
        return free[0]

    def _release_pad(self, i: int) -> None:
        for pads in self._pads.values():
            for k in [k for k, owner in pads.items() if owner == i]:
                del pads[k]

    def _pad_spot(self, i: int, station, *, charging: bool, pad: int | None = None) -> np.ndarray:
        """Where drone ``i`` lands at ``station``.

        Loading and charging need a pad: pad ``pad`` of :data:`PADS` on a 1.2 m circle (inside the 1.5 m site
        and charging radius, 2.1 m apart; by drone index when not given). Otherwise every drone has its own
        spot, the ``i``-th of the station's spots on rings 2.5 m, 4 m, ... out (six, then more, per ring) that
        lie :data:`WORLD_EDGE_M` inside the world and outside the buildings' roadmap margin, so drones ending
        their routes at the same station never land on each other.
        """
        if charging:
            k = i % PADS if pad is None else pad
            r, ang = 1.2, 2 * math.pi * k / PADS + math.pi / 2
            x = station.position_m[0] + r * math.cos(ang)
            y = station.position_m[1] + r * math.sin(ang)
            return np.array([x, y, 0.12])
        spots = self._spots.setdefault(station.name, [])
        ring = len(spots) and self._spot_rings[station.name]
        while len(spots) <= i:
            for k in range(6 * (ring + 1)):
                r, ang = 2.5 + 1.5 * ring, 2 * math.pi * k / (6 * (ring + 1)) + 0.3 * ring
                xy = np.asarray(station.position_m[:2], dtype=float) + r * np.array(
                    [math.cos(ang), math.sin(ang)]
                )
                if self._spot_ok(xy):
                    spots.append(xy)
            ring += 1
            self._spot_rings[station.name] = ring
        return np.array([spots[i][0], spots[i][1], 0.12])

    def _spot_ok(self, xy: np.ndarray) -> bool:
        sx, sy = self.scenario.world.size_m
        e = WORLD_EDGE_M
        rm = self.roadmap
        inside = e <= xy[0] <= sx - e and e <= xy[1] <= sy - e
        return inside and not any(fp.contains(xy, rm.margin_m) for fp in rm.footprints)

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

    def _vertical_rules(self, i: int, pos: np.ndarray, target: np.ndarray, cleared: list) -> np.ndarray:
        """Lift-off and landing clearance (module docstring, rule 5): vertical over the drone's own spot, one
        movement at a time within ``clearance_m``; ``cleared`` collects this step's cleared spots."""
        out = np.array(target, dtype=float)
        low_now, low_target = pos[2] < 0.3, out[2] < 0.3
        far = float(np.hypot(*(out[:2] - pos[:2])))
        phase = self._vertical[i]
        if low_now and low_target and far < 0.5:  # down and staying down
            self._vertical[i] = 0
            return out
        if phase == 1 and not low_now:  # climbing out over the spot it lifted from
            if pos[2] < self._climb_z[i] - 0.3:
                return np.array([self._climb_xy[i, 0], self._climb_xy[i, 1], self._climb_z[i]])
            self._vertical[i] = phase = 0
        if not low_now and not low_target:
            return out
        if (
            not low_now and low_target and far >= 0.5
        ):  # landing elsewhere: fly over the spot at the layer first
            self._vertical[i] = 0
            return np.array([out[0], out[1], max(pos[2], self.layers[i])])
        if phase == 0:  # a lift-off (low_now) or a descent (low_target) over this spot asks for clearance
            if not self._clear(i, pos, self.layers[i] + 1.5 if low_now else pos[2] - 0.2, cleared):
                return np.array([pos[0], pos[1], 0.0 if low_now else pos[2]])  # wait down, or hover over it
            cleared.append(pos[:2].copy())
            self._vertical[i] = phase = 1 if low_now else 2
            self._climb_xy[i] = pos[:2]
            self._climb_z[i] = self.layers[i] if low_target else max(out[2], 0.5)
        if phase == 1:
            return np.array([self._climb_xy[i, 0], self._climb_xy[i, 1], self._climb_z[i]])
        if low_now:  # landed: the descent is over
            self._vertical[i] = 0
        return out

    def _clear(self, i: int, pos: np.ndarray, top_m: float, cleared: list) -> bool:
        """No other drone within ``clearance_m`` is in the air below ``top_m`` or moving vertically, and no spot
        cleared this step (for a lower-index drone) is that close."""
        bc = self.bc
        if any(np.hypot(*(c - pos[:2])) < self.clearance_m for c in cleared):
            return False
        others = bc.active & bc.alive
        others[i] = False
        # closest approach to this spot over the horizon, from the broadcast positions and velocities
        cpa = closest_approach_xy(bc.position_m[:, :2] - pos[:2], bc.velocity_m_s[:, :2], self.horizon_s)
        near = others & (np.hypot(*cpa.T) < self.clearance_m)
        in_air = (bc.position_m[:, 2] > 0.3) & (bc.position_m[:, 2] < top_m)
        return not (near & (in_air | (self._vertical > 0))).any()

    def _separate(self, i: int, target: np.ndarray) -> np.ndarray:
        """Give way to higher-priority drones (in a cleared vertical movement, then lower index) and moving
        obstacles: predict the closest approach over the next ``horizon_s`` from the broadcast positions and
        velocities; if it comes within ``separation_m`` horizontally while the heights the two pass through
        (the other's up to its target height or its climb-out height, this drone's up to its target) come within
        0.6 m, stop over the point where the conflict was seen and get clear vertically without crossing the
        other's height: :data:`GIVE_WAY_OVER_M` over the other's highest unless it is above, then
        :data:`GIVE_WAY_UNDER_M` under its lowest (never below :data:`GIVE_WAY_FLOOR_M`), else hold the height
        and step 2.5 m aside, away from the closest approach."""
        bc = self.bc
        p, v = bc.position_m[i], bc.velocity_m_s[i]
        if p[2] < 0.5:
            return target
        out = target.copy()
        # higher-priority drones (vectorised), then the moving obstacles: a drone cleared for a vertical movement
        # goes before every other, then lower index first
        rank = np.where(self._vertical > 0, 0, self.n) + np.arange(self.n)
        # (a drone cleared to lift off counts from the ground up: it climbs into this drone's heights)
        flying = (bc.position_m[:, 2] >= 0.5) | (self._vertical > 0)
        up = np.flatnonzero(bc.alive & bc.active & flying & (rank < rank[i]))
        pos_o = [bc.position_m[up]]
        vel_o = [bc.velocity_m_s[up]]
        rad_o = [np.zeros(len(up))]
        # the heights each other drone passes through over the horizon: to its climb-out height in a cleared
        # climb, else to the height the ground station sent it to (along its vertical speed before it had one)
        z_o, vz_o = bc.position_m[up, 2], bc.velocity_m_s[up, 2]
        headed = np.where(np.isnan(self._target_z[up]), z_o + vz_o * self.horizon_s, self._target_z[up])
        z_end = np.where(self._vertical[up] == 1, self._climb_z[up], headed)
        lo_o, hi_o = [np.minimum(z_o, z_end)], [np.maximum(z_o, z_end)]
        if bc.obstacles:
            a = np.array([q for q, _ in bc.obstacles]).reshape(-1, 3)
            b = np.array([q for q, _ in bc.obstacles_soon]).reshape(-1, 3)
            pos_o.append(a)
            vel_o.append((b - a) / 0.1)
            rad_o.append(np.array([r for _, r in bc.obstacles]))
            lo_o.append(a[:, 2])
            hi_o.append(a[:, 2])
        pos_o, vel_o, rad_o = np.concatenate(pos_o), np.concatenate(vel_o), np.concatenate(rad_o)
        lo_o, hi_o = np.concatenate(lo_o), np.concatenate(hi_o)
        if len(pos_o) == 0:
            return out
        rel = pos_o - p
        vrel = vel_o - v
        cpa = closest_approach_xy(rel[:, :2], vrel[:, :2], self.horizon_s)
        giving_way = self._give_way_until_s[i] > bc.time_s
        margin = GIVE_WAY_MARGIN_M if giving_way else 0.0  # hysteresis: a conflict ends with a margin
        # vertically: the heights the two pass through (this drone: between where it is and its target) come
        # within 0.6 m of each other
        lo, hi = min(p[2], out[2]), max(p[2], out[2])
        gap = np.maximum(lo_o - hi, lo - hi_o)  # > 0: the two height ranges are that far apart
        conflict = (np.hypot(cpa[:, 0], cpa[:, 1]) < self.separation_m + rad_o + margin) & (
            gap < 0.6 + rad_o + margin
        )
        if not conflict.any() and not giving_way:
            return out
        # give way: stop the horizontal motion and get clear vertically without crossing the other's height
        # (over it when it is below, under it when it is above and there is room, else aside at this height);
        # hold that for GIVE_WAY_HOLD_S after the conflict
        if conflict.any():
            drones = conflict & (np.arange(len(conflict)) < len(up))
            above = bool(np.any(pos_o[drones, 2] > p[2] + ABOVE_M))
            over_z = float(np.max(hi_o[conflict] + GIVE_WAY_OVER_M + rad_o[conflict]))
            under_z = float(np.min(lo_o[conflict] - GIVE_WAY_UNDER_M - rad_o[conflict]))
            way = 1 if not above else (-1 if under_z >= GIVE_WAY_FLOOR_M else 0)
            same = giving_way and self._give_way_dir[i] == way
            if way == 1:
                self._give_way_z[i] = max(over_z, self._give_way_z[i]) if same else over_z
            elif way == -1:
                self._give_way_z[i] = min(under_z, self._give_way_z[i]) if same else under_z
            elif not same:  # aside, at this height, away from the others' closest approach (chosen once)
                self._give_way_z[i] = p[2]
                away = np.zeros(2)
                for j in np.flatnonzero(drones):
                    u = vrel[j, :2] / max(np.hypot(*vrel[j, :2]), 1e-9)
                    a = -cpa[j] if np.hypot(*cpa[j]) > 1e-3 else np.array([-u[1], u[0]])
                    away += a / np.hypot(*a)
                self._give_way_xy[i] = self._aside(p[:2], away)
            if way != 0 and not same:  # stop where the conflict was seen (braking to it, not drifting on)
                self._give_way_xy[i] = p[:2]
            self._give_way_dir[i] = way
            self._give_way_until_s[i] = bc.time_s + GIVE_WAY_HOLD_S
        out[:2] = self._give_way_xy[i]
        if self._give_way_dir[i] == 1:
            out[2] = max(out[2], self._give_way_z[i])
        elif self._give_way_dir[i] == -1:
            out[2] = min(out[2], self._give_way_z[i])
        else:
            out[2] = self._give_way_z[i]
        for j in np.flatnonzero(conflict):
            d = np.hypot(*rel[j, :2])
            # a moving obstacle gives no way: step aside, across its motion relative to the drone
            if j >= len(up) and d < self.separation_m + rad_o[j]:
                u = vrel[j, :2] / max(np.hypot(*vrel[j, :2]), 1e-9)
                away = -rel[j, :2] - (-rel[j, :2] @ u) * u
                if np.hypot(*away) < 1e-3:  # head-on: either side
                    away = np.array([-u[1], u[0]])
                out[:2] = p[:2] + 1.5 * away / np.hypot(*away)
        return out
