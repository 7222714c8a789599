"""The delivery swarm as a PettingZoo ``ParallelEnv`` (user documentation: :mod:`swarm.delivery_v0`).

This module only wires the stages, once per env step for the whole fleet:
action mode -> setpoints (:mod:`~swarm.env.actions`) -> controller (vectorised cascaded PID, at the control
rate) -> physics (Drake or the fast path, :mod:`~swarm.env.builder`) -> sensors and estimators
(:mod:`~swarm.env.perception`) -> energy (:mod:`~swarm.env.energy`) -> sites (:mod:`~swarm.env.sites`) ->
safety (:mod:`~swarm.env.safety`) -> observations (:mod:`~swarm.env.observations`) -> rewards
(:mod:`~swarm.env.rewards`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from swarm.agents.control import CascadedPID, ControlGains
from swarm.env import safety, sites
from swarm.env.actions import ActionContext, make_action_mode, take
from swarm.env.board import RequestBoard
from swarm.env.broadcast import FleetBroadcast, RequestReport
from swarm.env.builder import build_world, make_physics
from swarm.env.clock import StageClock
from swarm.env.energy import step_energy
from swarm.env.facade import FacadeApproaches
from swarm.env.fleet import FleetStatus
from swarm.env.observations import OpenRequests, build_observations, servable
from swarm.env.perception import FleetPerception
from swarm.env.rewards import RewardWeights, step_rewards
from swarm.env.spaces import ObservationLayout, action_space, observation_space
from swarm.env.validate import check_actions, check_env_args
from swarm.scenario import Scenario, with_num_drones
from swarm.world.state import FleetState


class DeliveryEnv(ParallelEnv):
    """See :mod:`swarm.delivery_v0` for the documentation of arguments, spaces and rewards."""

    metadata = {"render_modes": ["human", "rgb_array"], "name": "delivery_v0", "is_parallelizable": True,
                "render_fps": 10}  # fmt: skip

    def __init__(
        self,
        scenario: str | Scenario | None = None,
        *,
        num_drones: int | None = None,
        action_mode: str = "waypoint",
        render_mode: str | None = None,
        max_duration_s: float | None = None,
        velocity_frame: str = "world",
        observe_truth: bool = False,
        slam: str = "ekf",
        association: str = "nn",
        controller_feedback: str = "estimate",
        camera: bool | None = None,
        random_requests_per_min: float = 0.0,
        reward_weights: RewardWeights | None = None,
        max_visible_requests: int = 5,
        max_neighbors: int = 4,
        record: bool = False,
        physics: str = "drake",
    ) -> None:
        self._init_kwargs = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        check_env_args(**self._init_kwargs)
        sc = with_num_drones(Scenario.load(scenario), num_drones)
        if max_duration_s is not None:
            sc = dataclasses.replace(sc, max_duration_s=float(max_duration_s))
        if camera is not None:
            sc = dataclasses.replace(sc, camera=dataclasses.replace(sc.camera, enabled=bool(camera)))
        self.scenario, self.render_mode, self.physics_kind = sc, render_mode, physics
        self.action_mode, self.mode = action_mode, make_action_mode(action_mode, velocity_frame)
        self.observe_truth, self.slam_kind, self.association = observe_truth, slam, association
        self.controller_feedback, self.random_requests_per_min = controller_feedback, random_requests_per_min
        self.reward_weights = reward_weights or RewardWeights()
        self.record = record or render_mode == "human"
        self.world = build_world(sc)
        self.possible_agents = [f"drone_{i}" for i in range(len(sc.drones))]
        self.agents: list[str] = []
        self.n = len(self.possible_agents)
        self.dt_s = float(sc.rates.env_step_s)
        self.control_dt_s = 1.0 / sc.rates.control_hz
        self._substeps = int(round(self.dt_s / self.control_dt_s))
        self._controllers = {}
        for name, idx in self.world.groups.items():
            af = self.world.airframes[idx[0]]
            gains = ControlGains.preset(af.name if af.name in ("seed", "quad_sim") else "seed")
            self._controllers[name] = _controller(af, gains.replace(rate_hz=sc.rates.control_hz))
        self.items = self.world.items
        self.item_weights = {k: self.world.item_weight(k) for k in self.items}
        self.layout = ObservationLayout(self.items, max_visible_requests, max_neighbors)
        cam = (
            (sc.camera.height_px, sc.camera.width_px)
            if sc.camera.enabled and sc.camera.in_observations
            else None
        )
        self._obs_space = observation_space(self.layout, cam)
        self._act_space = action_space(self.mode, sc)
        self._act_low, self._act_high = (
            self._act_space.low.astype(np.float64),
            self._act_space.high.astype(np.float64),
        )
        self._boxes = safety.BoxArrays.from_scenario(sc)
        self._rotor_failure_s = np.array([d.rotor_failure_s for d in sc.drones], dtype=float)
        expected = random_requests_per_min * sc.max_duration_s / 60.0  # request slots of state()
        self._state_request_slots = len(sc.requests) + (
            int(3 * expected + 10) if random_requests_per_min > 0 else 0
        )
        size = self.n * (12 + 3 + len(self.items)) + 4 * self._state_request_slots + 1
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)
        self.np_random: np.random.Generator | None = None
        self.np_random_seed: int | None = None
        self._physics = self._renderer = None
        self.time_s = 0.0
        self.stage_clock = StageClock()

    # ----- PettingZoo API ----------------------------------------------------------------------------
    @functools.cache  # noqa: B019 - one space object per agent, as PettingZoo expects
    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None or self.np_random is None:
            self.np_random_seed = self.scenario.seed if seed is None else int(seed)
            self.np_random = np.random.default_rng(self.np_random_seed)
        rng_physics, rng_board, rng_sensors = self.np_random.spawn(3)
        sc, w = self.scenario, self.world
        self.time_s = 0.0
        self.agents = list(self.possible_agents)
        self._physics = self._physics or make_physics(w, self.physics_kind)
        self._physics.reset(int(rng_physics.integers(2**31 - 1)))
        states = FleetState(self._physics.states())
        self.perception = FleetPerception(
            w, states.array, rng_sensors, slam=self.slam_kind, association=self.association
        )
        self.board = RequestBoard.from_scenario(
            sc, rng_board, random_rate_per_min=self.random_requests_per_min
        )
        self.board.advance(0.0)
        self.status = FleetStatus.start(sc, w.capacity_kg, self.item_weights)
        self._mass_kg = np.array([af.mass_kg for af in w.airframes])
        self._ctx = ActionContext(
            hold=np.column_stack([states.position, states.yaw]), yaw_setpoint=states.yaw.copy(),
            hover_throttle=np.zeros(self.n), hover_thrust_fraction=np.zeros(self.n), max_thrust_n=np.zeros(self.n),
            speed_for_throttle=self._speed_for_throttle, dt_s=self.dt_s,
        )  # fmt: skip
        for i in range(self.n):
            self._set_payload(i)
        self._cstate = {name: c.initial_state(len(w.groups[name])) for name, c in self._controllers.items()}
        self._last_velocity = states.velocity.copy()
        self._progress = sites.GoalProgress(self.n)
        self.facade = FacadeApproaches(sc, self._physics.camera if sc.camera.enabled else None)
        sites.station_events(self, states, first=True)
        if self._renderer is not None:
            self._renderer.reset(self)
        return self._observations(states), {a: self._info(i) for i, a in enumerate(self.agents)}

    def step(self, actions: dict[str, np.ndarray]):
        if self._physics is None or not self.agents:
            raise RuntimeError("call reset() before step() (and again after every agent is done)")
        clock = self.stage_clock
        clock.start()
        st = self.status
        live = np.isin(self.possible_agents, self.agents)
        acts, clipped, given = check_actions(
            actions, self.agents, self.possible_agents, self._act_low, self._act_high
        )
        acts[~given] = self.mode.default_actions(self._ctx)[~given]
        before = st.counters()
        states = FleetState(self._physics.states())
        acts = self.facade.steer(self, acts, states)  # drones closing on a facade fly on their camera
        sp = self.mode.setpoints(acts, self._ctx)  # once per env step
        sp_groups = {name: take(sp, idx) for name, idx in self.world.groups.items()}
        # landed (as the drone itself knows: contact switches, velocity estimate) and asked to stay down: disarm
        disarm = self.mode.disarm(acts, self.perception.landed_estimate(states.array))
        for name, idx in self.world.groups.items():
            if disarm[idx].any():
                self._cstate[name] = _reset_rows(self._cstate[name], disarm[idx])
        off = disarm | ~st.alive | (st.soc <= 0.0)
        st.rotor_failed |= (self._rotor_failure_s >= 0) & (self.time_s >= self._rotor_failure_s)
        clock.lap("actions")
        speeds = np.zeros((self._substeps, self.n, 4))
        for k in range(self._substeps):
            speeds[k] = self._control_period(sp_groups, off, st.rotor_failed)
        states = FleetState(self._physics.states())
        charge = np.where(
            (st.at_station >= 0) & safety.landed(states), self.world.station_charge_w[st.at_station], 0.0
        )
        soc, energy = step_energy(
            self.world, st.soc, speeds, self.dt_s, charge, self.scenario.solar_irradiance_w_m2
        )
        st.energy_j += np.where(st.alive, energy, 0.0)
        st.battery_empty |= (st.soc > 0.0) & (soc <= 0.0)
        st.soc = soc
        clock.lap("energy")
        self.board.advance(self.time_s)
        self.perception.step_update(states.array, st.alive, self.time_s)
        clock.lap("estimators")
        sites.station_events(self, states)
        sites.request_events(self, states)
        self.facade.serve(self, states)
        clock.lap("sites")
        crashed, reasons = safety.first_reason(self._crash_rules(states), st.alive)
        for i in np.flatnonzero(crashed):
            st.reason[i] = reasons[i]
        st.alive &= ~crashed
        collided = safety.collisions(states.position, np.ones(self.n, dtype=bool))
        st.end(collided, "collision")
        st.end(st.battery_empty & (states.z < safety.AIRBORNE_Z_M) & (states.speed < 0.5), "battery_empty")
        clock.lap("safety")
        energy_used, deliveries, pickups = (now - was for now, was in zip(st.counters()[:3], before[:3]))
        progress = self._progress.update(self, states) if self.reward_weights.progress_per_m else None
        rew = step_rewards(self.reward_weights, self.dt_s, deliveries, pickups, energy_used, crashed, collided,
                           st.battery_empty & ~before[3], progress)  # fmt: skip
        clock.lap("rewards")
        all_served = self.board.all_served()
        if all_served:
            for i in np.flatnonzero(st.alive):
                st.reason[i] = "all_requests_served"
        timeout = self.time_s >= self.scenario.max_duration_s - 1e-9
        obs = self._observations(states)
        clock.lap("observations")
        rewards, terms, truncs, infos = {}, {}, {}, {}
        for i, agent in enumerate(self.possible_agents):
            if not live[i]:
                continue
            terminated = (not st.alive[i]) or all_served
            rewards[agent], terms[agent] = float(rew[i]), bool(terminated)
            truncs[agent] = bool(timeout and not terminated)
            infos[agent] = self._info(i, clipped=int(clipped[i]))
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        clock.lap("plumbing")
        if self.render_mode == "human":
            self.render()
        elif self._renderer is not None:
            self._renderer.update(self)
        clock.lap("render")
        return obs, rewards, terms, truncs, infos

    def render(self):
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn(
                "render() called without a render_mode; pass render_mode='human' or 'rgb_array'"
            )
            return None
        if self._renderer is None:
            from swarm.env.render import SwarmRenderer

            self._renderer = SwarmRenderer(self, meshcat=self.render_mode == "human" or self.record)
            if self._physics is not None:
                self._renderer.reset(self)
        self._renderer.update(self)
        return self._renderer.rgb_array(self) if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def state(self) -> np.ndarray:
        """Global state for centralised critics: every drone's true state, battery, cargo; the requests."""
        if self._physics is None:
            return np.zeros(self.state_space.shape, dtype=np.float32)
        st = self.status
        per_drone = np.column_stack(
            [self._physics.states(), st.soc, st.alive.astype(float), st.cargo_kg, st.cargo_counts]
        )
        slots = np.zeros((self._state_request_slots, 4))
        for k, r in enumerate(self.board.requests[: self._state_request_slots]):
            slots[k] = [
                r.position_m[0],
                r.position_m[1],
                float(r.arrival_s <= self.time_s),
                float(not r.open),
            ]
        parts = [per_drone.ravel(), slots.ravel(), [self.time_s / self.scenario.max_duration_s]]
        return np.concatenate(parts).astype(np.float32)

    def __reduce__(self):
        """Pickles as its constructor arguments (a fresh env: call reset() after loading)."""
        return (_rebuild, (self._init_kwargs,))

    # ----- what the fleet publishes, and the ground station's commands --------------------------------
    def moving_obstacles(self, time_s: float | None = None) -> list[tuple[np.ndarray, float]]:
        """(position, radius) of each moving obstacle at ``time_s`` (default now): back and forth on a segment."""
        return sites.moving_obstacles(self.scenario, self.time_s if time_s is None else time_s)

    def broadcast(self) -> FleetBroadcast:
        """What the drones report to the ground station (their own estimates, no truth) and the board."""
        st, per = self.status, self.perception
        return FleetBroadcast(
            time_s=self.time_s, agents=tuple(self.possible_agents), active=np.isin(self.possible_agents, self.agents),
            position_m=per.position_estimate(), yaw_rad=per.nav_pose[:, 2].copy(),
            velocity_m_s=per.velocity_estimate(), soc=st.soc.copy(),
            cargo=tuple(dict(c) for c in st.cargo), capacity_kg=st.capacity_kg.copy(), alive=st.alive.copy(),
            at_station=tuple(self.scenario.stations[k].name if k >= 0 else "" for k in st.at_station),
            max_range_m=self.world.max_range_m.copy(),
            requests=tuple(RequestReport(r.name, np.asarray(r.position_m, float).copy(), dict(r.items), r.arrival_s, r.open)
                           for r in self.board.visible()),
            obstacles=tuple((p.copy(), float(r)) for p, r in self.moving_obstacles()),
            obstacles_soon=tuple((p.copy(), float(r)) for p, r in self.moving_obstacles(self.time_s + 0.1)),
        )  # fmt: skip

    def approach_facade(self, agent: str, request: str) -> None:
        """Hand ``agent`` over to its onboard final approach to the wall-mounted ``request`` (see
        :mod:`swarm.env.facade`); it must be at the approach point, facing the wall, in waypoint mode."""
        from swarm.errors import SwarmInputError

        if self.action_mode != "waypoint":
            raise SwarmInputError(
                "action_mode", "the facade approach flies waypoints", "use action_mode='waypoint'"
            )
        i = self.possible_agents.index(agent)
        self.facade.command(i, agent, request, self.time_s, self.perception.position_estimate()[i, :2])

    def set_loading_order(self, agent: str, items: dict[str, int] | None) -> None:
        """What ``agent`` loads at its next station stop (``None``: the greedy default)."""
        self.status.loading_order[self.possible_agents.index(agent)] = None if items is None else dict(items)

    def max_range_m(self, i: int) -> float:
        """Range on a full battery (:func:`swarm.env.builder.max_range_m`), unless the scenario states it."""
        return float(self.world.max_range_m[i])

    @property
    def renderer(self):
        """The live view / recorder (``None`` until rendering starts)."""
        return self._renderer

    def broadcast_pose(self) -> np.ndarray:
        """(N, 3) every drone's estimated x, y, yaw (what it broadcasts)."""
        return self.perception.nav_pose.copy()

    def rotor_speeds(self) -> np.ndarray:
        """(N, 4) actual rotor speeds (rad/s) of the physics."""
        return self._physics.rotor_speeds()

    def true_states(self) -> FleetState:
        """The physics' true states (for logs, plots and tests; never part of an observation)."""
        return FleetState(self._physics.states())

    # ----- internals ---------------------------------------------------------------------------------
    def _control_period(self, sp_groups, off: np.ndarray, rotor_failed: np.ndarray) -> np.ndarray:
        """One controller period for the whole fleet; returns the actual rotor speeds at its end."""
        clock = self.stage_clock
        states = self._physics.states()
        clock.lap("physics")
        fb = states if self.controller_feedback == "truth" else self.perception.feedback(states)
        cmd = np.zeros((self.n, 4))
        for name, idx in self.world.groups.items():
            self._cstate[name], cmd[idx] = self._controllers[name].step(
                self._cstate[name], fb[idx], sp_groups[name], mass_kg=self._mass_kg[idx]
            )
        cmd[off] = 0.0
        cmd[rotor_failed, 0] = 0.0
        clock.lap("controller")
        self.time_s = t_next = self.time_s + self.control_dt_s
        self._physics.advance(t_next, cmd)
        new = self._physics.states()
        speeds = self._physics.rotor_speeds()
        clock.lap("physics")
        accel = (new[:, 6:9] - self._last_velocity) / self.control_dt_s
        self._last_velocity = new[:, 6:9].copy()
        self.perception.integrate(new, accel, self.control_dt_s, self.time_s, self.status.alive)
        clock.lap("sensors")
        return speeds

    def _crash_rules(self, states: FleetState):
        sc = self.scenario
        obs = self.moving_obstacles()
        pos = np.array([p for p, _ in obs]).reshape(-1, 3)
        rad = np.array([r for _, r in obs], dtype=float)
        return safety.crash_reasons(states, self._boxes, sc.world.size_m, sc.world.ceiling_m, pos, rad,
                                    self.status.rotor_failed, self._rotor_failure_s, self.time_s)  # fmt: skip

    def _observations(self, states: FleetState):
        st, per, sc = self.status, self.perception, self.scenario
        nav = per.nav_view(states.array) if not self.observe_truth else per.truth_view(states.array)
        open_r = self.board.open_requests()
        req = OpenRequests.from_board(open_r, self.items, self.world.item_weights_kg)
        can = servable(st.cargo_counts, st.capacity_kg, req, self.world.item_weights_kg)
        where = states.position if self.observe_truth else per.position_estimate()
        vel = states.velocity if self.observe_truth else nav.velocity_m_s
        now, soon = self.moving_obstacles(), self.moving_obstacles(self.time_s + 0.1)
        p_now = np.array([p for p, _ in now]).reshape(-1, 3)
        p_soon = np.array([q for q, _ in soon]).reshape(-1, 3)
        mat = build_observations(
            self.layout, nav, st.soc, st.cargo_kg / np.maximum(st.capacity_kg, 1e-9), st.cargo_counts, can, req,
            self.world.station_xy, where, vel, st.alive, p_now, (p_soon - p_now) / 0.1,
            self.time_s / sc.max_duration_s, sc.sensors.communication_radius_m, sc.sensors.detector_range_m,
        )  # fmt: skip
        agents = self.agents
        idx = [self.possible_agents.index(a) for a in agents]
        if sc.camera.enabled and sc.camera.in_observations:
            return {
                a: {"vector": mat[i], "image": self._physics.camera_image(i)} for a, i in zip(agents, idx)
            }
        return {a: mat[i] for a, i in zip(agents, idx)}

    def _info(self, i: int, clipped: int = 0) -> dict[str, Any]:
        st = self.status
        k = st.at_station[i]
        return {"time_s": self.time_s, "soc": float(st.soc[i]), "cargo": dict(st.cargo[i]),
                "deliveries": int(st.deliveries[i]), "pickups": int(st.pickups[i]), "energy_j": float(st.energy_j[i]),
                "alive": bool(st.alive[i]), "reason": st.reason[i], "clipped_actions": clipped,
                "at_station": self.scenario.stations[k].name if k >= 0 else ""}  # fmt: skip

    def _set_payload(self, i: int) -> None:
        """The physics and the controller's feed-forward both carry the current cargo."""
        self._physics.set_payload_mass(i, float(self.status.cargo_kg[i]))
        self._mass_kg[i] = self.world.airframes[i].mass_kg + float(self.status.cargo_kg[i])
        # hover throttle and thrust fraction with this cargo (the default actions of two modes)
        af, payload = self.world.airframes[i], float(self.status.cargo_kg[i])
        self._ctx.max_thrust_n[i] = 4 * af.propulsion.max_thrust_per_rotor_n
        self._ctx.hover_thrust_fraction[i] = 1.0 / af.thrust_to_weight(payload)
        self._ctx.hover_throttle[i] = float(
            af.propulsion.throttle_for_speed(af.hover_rotor_speed_rad_s(payload))
        )

    def _speed_for_throttle(self, throttle: np.ndarray) -> np.ndarray:
        out = np.zeros_like(throttle, dtype=float)
        for idx in self.world.groups.values():
            out[idx] = self.world.airframes[idx[0]].propulsion.speed_for_throttle(throttle[idx])
        return out


def _controller(airframe, gains):
    """The compiled cascaded PID (held equal to the numpy law by tests/test_control_kernel.py); the numpy
    law where the kernel does not support the gains."""
    from swarm.agents.control_kernel import FastCascadedPID
    from swarm.errors import SwarmInputError

    try:
        return FastCascadedPID.for_airframe(airframe, gains)
    except SwarmInputError:
        return CascadedPID.for_airframe(airframe, gains)


def _reset_rows(cstate, rows: np.ndarray):
    """The controller state with the rows of disarmed drones re-initialised."""
    fresh = type(cstate).zeros(len(rows))
    fields = {}
    for f in dataclasses.fields(cstate):
        old, new = np.asarray(getattr(cstate, f.name)), np.asarray(getattr(fresh, f.name))
        fields[f.name] = np.where(rows.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)
    return type(cstate)(**fields)


def _rebuild(kwargs: dict[str, Any]) -> DeliveryEnv:
    return DeliveryEnv(**kwargs)
