"""The delivery swarm as a PettingZoo ``ParallelEnv`` (user documentation: :mod:`swarm.delivery_v0`)."""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from swarm.agents.control import CascadedPID, ControlGains, Setpoint
from swarm.env import cargo as cg
from swarm.env.board import RequestBoard
from swarm.env.perception import SwarmPerception
from swarm.env.rewards import RewardWeights, step_rewards
from swarm.env.spaces import ACTION_MODES, ObservationLayout, action_bounds, action_space, observation_space
from swarm.errors import SwarmInputError
from swarm.scenario import Scenario, with_num_drones
from swarm.world import battery as bt
from swarm.world.airframe import Airframe

COLLISION_RADIUS_M = 0.3  # horizontal: half the rotor-tip width of the seed (0.6 m)
DISARM_SETPOINT_Z_M = 0.2  # waypoint mode: a landed drone with a setpoint this low stops its motors
COLLISION_HALF_HEIGHT_M = 0.12  # vertical: two drones collide when their hubs are within 0.24 m in z
AIRBORNE_Z_M = 0.35
LANDED_SPEED_M_S = 0.3
CRASH_IMPACT_SPEED_M_S = 2.5
CRASH_TILT_RAD = math.radians(100.0)


@dataclasses.dataclass
class DroneStatus:
    """Book-keeping of one drone (cargo, battery, events), outside the physics."""

    cargo: dict[str, int]
    capacity_kg: float
    soc: float
    alive: bool = True
    reason: str = ""
    energy_j: float = 0.0
    deliveries: int = 0
    pickups: int = 0
    at_station: str = ""
    loading_order: dict[str, int] | None = None
    battery_empty: bool = False
    rotor_failed: bool = False


class DeliveryEnv(ParallelEnv):
    """See :mod:`swarm.delivery_v0` for the documentation of arguments, spaces and rewards."""

    metadata = {
        "render_modes": ["human", "rgb_array"],
        "name": "delivery_v0",
        "is_parallelizable": True,
        "render_fps": 10,
    }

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
    ) -> None:
        self._init_kwargs = dict(
            scenario=scenario, num_drones=num_drones, action_mode=action_mode, render_mode=render_mode,
            max_duration_s=max_duration_s, velocity_frame=velocity_frame, observe_truth=observe_truth,
            slam=slam, association=association, controller_feedback=controller_feedback, camera=camera,
            random_requests_per_min=random_requests_per_min, reward_weights=reward_weights,
            max_visible_requests=max_visible_requests, max_neighbors=max_neighbors, record=record,
        )  # fmt: skip
        _choice("action_mode", action_mode, ACTION_MODES)
        _choice("render_mode", render_mode, (None, "human", "rgb_array"))
        _choice("velocity_frame", velocity_frame, ("world", "body"))
        _choice("slam", slam, ("ekf", "isam2", "none"))
        _choice("association", association, ("known", "nn", "jcbb"))
        _choice("controller_feedback", controller_feedback, ("estimate", "truth"))
        sc = with_num_drones(Scenario.load(scenario), num_drones)
        if max_duration_s is not None:
            if not max_duration_s > 0:
                raise SwarmInputError(
                    "max_duration_s", f"{max_duration_s} is not a duration", "give seconds > 0"
                )
            sc = dataclasses.replace(sc, max_duration_s=float(max_duration_s))
        if camera is not None:
            sc = dataclasses.replace(sc, camera=dataclasses.replace(sc.camera, enabled=bool(camera)))
        if random_requests_per_min < 0:
            raise SwarmInputError("random_requests_per_min", "must not be negative", "give a rate >= 0")
        self.scenario = sc
        self.action_mode = action_mode
        self.render_mode = render_mode
        self.velocity_frame = velocity_frame
        self.observe_truth = observe_truth
        self.slam_kind = slam
        self.association = association
        self.controller_feedback = controller_feedback
        self.random_requests_per_min = random_requests_per_min
        self.reward_weights = reward_weights or RewardWeights()
        self.record = record or render_mode == "human"
        self.possible_agents = [f"drone_{i}" for i in range(len(sc.drones))]
        self.agents: list[str] = []
        self.n = len(self.possible_agents)
        self.dt_s = float(sc.rates.env_step_s)
        self.control_dt_s = 1.0 / sc.rates.control_hz
        self._substeps = int(round(self.dt_s / self.control_dt_s))
        airframes: dict[str, Airframe] = {}
        for d in sc.drones:
            if d.airframe not in airframes:
                airframes[d.airframe] = Airframe.load(d.airframe)
        self.airframes = [airframes[d.airframe] for d in sc.drones]
        self._groups: dict[str, np.ndarray] = {
            name: np.array([i for i, d in enumerate(sc.drones) if d.airframe == name]) for name in airframes
        }
        self._controllers = {}
        for name, af in airframes.items():
            gains = (
                ControlGains.preset(af.name)
                if af.name in ("seed", "quad_sim")
                else ControlGains.preset("seed")
            )
            gains = dataclasses.replace(gains, rate_hz=sc.rates.control_hz)
            self._controllers[name] = CascadedPID.for_airframe(af, gains)
        ranges = {name: max_range_m(af) for name, af in airframes.items()}
        self._max_range = [d.max_range_m or ranges[d.airframe] for d in sc.drones]
        self.items = tuple(sorted(sc.items))
        self.item_weights = {k: v.weight_kg for k, v in sc.items.items()}
        self._charge_power = {s.name: s.charge_power_w for s in sc.stations}
        self.layout = ObservationLayout(self.items, max_visible_requests, max_neighbors)
        cam = (sc.camera.height_px, sc.camera.width_px) if sc.camera.enabled else None
        self._obs_space = observation_space(self.layout, cam)
        self._act_space = action_space(action_mode, sc)
        self._act_low, self._act_high = (b.astype(np.float32) for b in action_bounds(action_mode, sc))
        # request slots of state(): the scenario's requests, plus room for three times the expected random ones
        expected = random_requests_per_min * sc.max_duration_s / 60.0
        self._state_request_slots = len(sc.requests) + (
            int(3 * expected + 10) if random_requests_per_min > 0 else 0
        )
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(self._state_size(),), dtype=np.float32)
        self.np_random: np.random.Generator | None = None
        self.np_random_seed: int | None = None
        self._physics = None
        self._renderer = None
        self.time_s = 0.0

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
        sc = self.scenario
        self.time_s = 0.0
        self.agents = list(self.possible_agents)
        self._physics = self._build_physics() if self._physics is None else self._physics
        self._physics.reset(int(rng_physics.integers(2**31 - 1)))
        states = self._physics.states()
        start_poses = np.column_stack([states[:, 0], states[:, 1], states[:, 5]])
        self.perception = SwarmPerception(
            sc, start_poses, rng_sensors, slam=self.slam_kind, association=self.association
        )
        self.board = RequestBoard.from_scenario(
            sc, rng_board, random_rate_per_min=self.random_requests_per_min
        )
        self.board.advance(0.0)
        self.status = [
            DroneStatus(
                cargo={k: v for k, v in d.load.items() if v},
                capacity_kg=d.capacity_kg or self.airframes[i].max_payload_kg,
                soc=d.charge,
            )
            for i, d in enumerate(sc.drones)
        ]
        self._mass_kg = np.array([af.mass_kg for af in self.airframes])
        for i in range(self.n):
            self._set_payload(i)
        self._cstate = {
            name: ctrl.initial_state(len(self._groups[name])) for name, ctrl in self._controllers.items()
        }
        self._yaw_sp = start_poses[:, 2].copy()
        self._last_velocity = states[:, 6:9].copy()
        self._accel = np.zeros((self.n, 3))
        self._hold = np.column_stack([states[:, 0:3], states[:, 5]])
        self._prev_goal_dist = np.full(self.n, np.nan)
        self._prev_goal: list[str] = [""] * self.n
        self._infos_extra: dict[str, Any] = {}
        for i in range(self.n):
            self._update_station(i, states[i])
        if self._renderer is not None:
            self._renderer.reset(self)
        scene = self._scene(states)
        obs = {a: self._observe(i, states, scene) for i, a in enumerate(self.agents)}
        infos = {a: self._info(i) for i, a in enumerate(self.agents)}
        return obs, infos

    def step(self, actions: dict[str, np.ndarray]):
        if self._physics is None or not self.agents:
            raise RuntimeError("call reset() before step() (and again after every agent is done)")
        clipped = np.zeros(self.n, dtype=int)
        acts = np.zeros((self.n, 4), dtype=np.float64)
        active = np.array([self.status[i].alive for i in range(self.n)])
        for i, agent in enumerate(self.possible_agents):
            if agent not in self.agents:
                continue
            if agent not in actions:
                acts[i] = self._default_action(i)
                continue
            a = np.asarray(actions[agent], dtype=np.float64).reshape(-1)
            if a.shape != (4,):
                raise ValueError(f"action for {agent} must have shape (4,), got {a.shape}")
            if np.any(np.isnan(a)):
                raise ValueError(
                    f"action for {agent} contains NaN: {a.tolist()}; give finite numbers within the action space"
                )
            c = np.clip(a, self._act_low, self._act_high)
            clipped[i] = int(np.count_nonzero(c != a))
            acts[i] = c
        energy_before = np.array([s.energy_j for s in self.status])
        deliveries_before = np.array([s.deliveries for s in self.status])
        pickups_before = np.array([s.pickups for s in self.status])
        empty_before = np.array([s.battery_empty for s in self.status])
        for _ in range(self._substeps):
            self._control_period(acts, active)
        states = self._physics.states()
        self.board.advance(self.time_s)
        alive = np.array([st.alive for st in self.status])
        self.perception.slam_update_all(states[:, [0, 1, 5]], alive)
        self._site_events(states)
        crashed, collided = self._safety(states)
        emptied = np.array([s.battery_empty for s in self.status]) & ~empty_before
        deliveries = np.array([s.deliveries for s in self.status]) - deliveries_before
        pickups = np.array([s.pickups for s in self.status]) - pickups_before
        energy = np.array([s.energy_j for s in self.status]) - energy_before
        progress = self._goal_progress(states) if self.reward_weights.progress_per_m else None
        rew = step_rewards(
            self.reward_weights, self.dt_s, deliveries, pickups, energy, crashed, collided, emptied, progress
        )
        all_served = self.board.all_served()
        timeout = self.time_s >= self.scenario.max_duration_s - 1e-9
        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        scene = self._scene(states)
        for i, agent in enumerate(self.possible_agents):
            if agent not in self.agents:
                continue
            st = self.status[i]
            if (
                st.alive
                and st.battery_empty
                and states[i, 2] < AIRBORNE_Z_M
                and np.linalg.norm(states[i, 6:9]) < 0.5
            ):
                st.alive, st.reason = False, "battery_empty"
            terminated = (not st.alive) or all_served
            if all_served and st.alive:
                st.reason = "all_requests_served"
            obs[agent] = self._observe(i, states, scene)
            rewards[agent] = float(rew[i])
            terms[agent] = bool(terminated)
            truncs[agent] = bool(timeout and not terminated)
            infos[agent] = self._info(i, clipped=int(clipped[i]))
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        if self.render_mode == "human":
            self.render()
        elif self._renderer is not None:
            self._renderer.update(self)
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
        if self.render_mode == "rgb_array":
            return self._renderer.rgb_array(self)
        return None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def state(self) -> np.ndarray:
        """Global state for centralised critics: every drone's true state, battery, cargo; the requests."""
        if self._physics is None:
            return np.zeros(self.state_space.shape, dtype=np.float32)
        states = self._physics.states()
        parts = []
        for i in range(self.n):
            st = self.status[i]
            parts.append(states[i])
            parts.append([st.soc, float(st.alive), self._cargo_kg(i)])
            parts.append([st.cargo.get(k, 0) for k in self.items])
        slots = np.zeros((self._state_request_slots, 4))
        for k, r in enumerate(self.board.requests[: self._state_request_slots]):
            slots[k] = [
                r.position_m[0],
                r.position_m[1],
                float(r.arrival_s <= self.time_s),
                float(not r.open),
            ]
        parts.append(slots)
        parts.append([self.time_s / self.scenario.max_duration_s])
        return np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts]).astype(np.float32)

    def __reduce__(self):
        """Pickles as its constructor arguments (a fresh env: call reset() after loading)."""
        return (_rebuild, (self._init_kwargs,))

    def moving_obstacles(self, time_s: float | None = None) -> list[tuple[np.ndarray, float]]:
        """(position, radius) of each moving obstacle at ``time_s`` (default now): back and forth on a segment."""
        t = self.time_s if time_s is None else time_s
        out = []
        for m in self.scenario.moving_obstacles:
            a, b = np.asarray(m.start_m, dtype=float), np.asarray(m.end_m, dtype=float)
            length = float(np.linalg.norm(b - a))
            if length == 0.0:
                out.append((a, m.radius_m))
                continue
            phase = (t * m.speed_m_s / length) % 2.0
            frac = phase if phase <= 1.0 else 2.0 - phase
            out.append((a + frac * (b - a), m.radius_m))
        return out

    # ----- helpers used by scripted policies (what the drones broadcast to the ground station) -------
    def fleet_report(self) -> list[dict[str, Any]]:
        """Per drone: estimated pose, state of charge, cargo, capacity, alive, landed/station (no truth)."""
        out = []
        states = self._physics.states()
        for i in range(self.n):
            st = self.status[i]
            pose = self.perception.pose_estimate(i)
            out.append(
                {
                    "agent": self.possible_agents[i],
                    "position_m": np.array([pose[0], pose[1], self.perception.altitude_m[i]]),
                    "yaw_rad": float(pose[2]),
                    "velocity_m_s": states[i, 6:9].copy(),  # odometry (visual-inertial) velocity
                    "soc": st.soc,
                    "cargo": dict(st.cargo),
                    "capacity_kg": st.capacity_kg,
                    "alive": st.alive,
                    "at_station": st.at_station,
                    "max_range_m": self.max_range_m(i),
                }
            )
        return out

    def set_loading_order(self, agent: str, items: dict[str, int] | None) -> None:
        """What ``agent`` loads at its next station stop (``None``: the greedy default)."""
        i = self.possible_agents.index(agent)
        self.status[i].loading_order = None if items is None else dict(items)

    def max_range_m(self, i: int) -> float:
        """Range on a full battery (see :func:`max_range_m`), unless the scenario states it."""
        return self._max_range[i]

    # ----- internals ---------------------------------------------------------------------------------
    def _build_physics(self):
        from swarm.env.physics import SwarmPhysics

        return SwarmPhysics(self.scenario, self.airframes)

    def _state_size(self) -> int:
        """Length of :meth:`state`: per drone 12 state + 3 (charge, alive, load) + item counts, 4 per request slot."""
        return self.n * (12 + 3 + len(self.items)) + 4 * self._state_request_slots + 1

    def _set_payload(self, i: int) -> None:
        """The physics and the controller's feed-forward both carry the current cargo."""
        payload = self._cargo_kg(i)
        self._physics.set_payload_mass(i, payload)
        self._mass_kg[i] = self.airframes[i].mass_kg + payload

    def _cargo_kg(self, i: int) -> float:
        return cg.cargo_weight_kg(self.status[i].cargo, self.item_weights)

    def _default_action(self, i: int) -> np.ndarray:
        """Hold position (terminated agents and agents with no action this step)."""
        if self.action_mode == "waypoint":
            return self._hold[i].copy()
        if self.action_mode == "velocity":
            return np.zeros(4)
        if self.action_mode == "attitude":
            af = self.airframes[i]
            return np.array([1.0 / af.thrust_to_weight(self._cargo_kg(i)), 0.0, 0.0, 0.0])
        af = self.airframes[i]
        return np.full(
            4, float(af.propulsion.throttle_for_speed(af.hover_rotor_speed_rad_s(self._cargo_kg(i))))
        )

    def _setpoints(self, idx: np.ndarray, acts: np.ndarray, states: np.ndarray) -> Setpoint:
        a = acts[idx]
        mode = self.action_mode
        if mode == "waypoint":
            return Setpoint.position(a[:, :3], a[:, 3])
        if mode == "velocity":
            return Setpoint.velocity(a[:, :3], a[:, 3], body_frame=self.velocity_frame == "body")
        if mode == "attitude":
            max_thrust = np.array([4 * self.airframes[i].propulsion.max_thrust_per_rotor_n for i in idx])
            self._yaw_sp[idx] = np.arctan2(
                np.sin(self._yaw_sp[idx] + a[:, 3] * self.control_dt_s),
                np.cos(self._yaw_sp[idx] + a[:, 3] * self.control_dt_s),
            )
            att = np.column_stack([a[:, 1], a[:, 2], self._yaw_sp[idx]])
            return Setpoint.attitude(att, thrust_n=a[:, 0] * max_thrust)
        w = np.stack([self.airframes[i].propulsion.speed_for_throttle(a[k]) for k, i in enumerate(idx)])
        return Setpoint.rotor_speeds(w)

    def _feedback_states(self, states: np.ndarray) -> np.ndarray:
        if self.controller_feedback == "truth":
            return states
        per = self.perception
        fb = states.copy()
        fb[:, 0:2] = per.nav_pose[:, 0:2]  # SLAM position, dead-reckoned between updates
        fb[:, 2] = per.altitude_m  # barometer + accelerometer
        fb[:, 3:5] = per.roll_pitch  # AHRS
        fb[:, 5] = per.heading_rad
        return fb

    def _control_period(self, acts: np.ndarray, active: np.ndarray) -> None:
        states = self._physics.states()
        fb = self._feedback_states(states)
        cmd = np.zeros((self.n, 4))
        for name, idx in self._groups.items():
            sp = self._setpoints(idx, acts, states)
            mass = self._mass_kg[idx]
            self._cstate[name], cmd[idx] = self._controllers[name].step(
                self._cstate[name], fb[idx], sp, mass_kg=mass
            )
        # landed and asked to stay down: disarm (motors off, integrators reset), as flight stacks do
        disarm = self._disarm_mask(states, acts)
        if np.any(disarm):
            cmd[disarm] = 0.0
            for name, idx in self._groups.items():
                hit = disarm[idx]
                if np.any(hit):
                    self._cstate[name] = _reset_rows(self._cstate[name], hit)
        # batteries, failures, terminated drones
        for i in range(self.n):
            st = self.status[i]
            if not st.alive or st.soc <= 0.0:
                cmd[i] = 0.0
            fail_t = self.scenario.drones[i].rotor_failure_s
            if fail_t >= 0 and self.time_s >= fail_t:
                cmd[i, 0] = 0.0
                st.rotor_failed = True
        t_next = self.time_s + self.control_dt_s
        self._physics.advance(t_next, cmd)
        self.time_s = t_next
        new_states = self._physics.states()
        w = self._physics.rotor_speeds()
        self._accel = (new_states[:, 6:9] - self._last_velocity) / self.control_dt_s
        self._last_velocity = new_states[:, 6:9].copy()
        soc = np.array([st.soc for st in self.status])
        alive = np.array([st.alive for st in self.status])
        speed = np.linalg.norm(new_states[:, 6:9], axis=1)
        landed = (new_states[:, 2] < AIRBORNE_Z_M) & (speed < LANDED_SPEED_M_S)
        charge = np.array(
            [
                self._charge_power[st.at_station] if (st.at_station and landed[i]) else 0.0
                for i, st in enumerate(self.status)
            ]
        )
        power = np.zeros(self.n)
        new_soc = np.zeros(self.n)
        for idx in self._groups.values():
            af = self.airframes[idx[0]]
            power[idx] = np.where(soc[idx] > 0, bt.electrical_power_w(af, w[idx]), 0.0)
            sun = bt.solar_power_w(af.battery, self.scenario.solar_irradiance_w_m2)
            new_soc[idx] = bt.soc_step(
                af.battery, soc[idx], power[idx], self.control_dt_s, charge_power_w=charge[idx] + sun
            )
        for i, st in enumerate(self.status):
            if st.alive:
                st.energy_j += float(power[i]) * self.control_dt_s
            if st.soc > 0.0 and new_soc[i] <= 0.0:
                st.battery_empty = True
            st.soc = float(new_soc[i])
        self.perception.integrate_all(new_states, self._accel, self.control_dt_s, self.time_s, alive)

    def _disarm_mask(self, states: np.ndarray, acts: np.ndarray) -> np.ndarray:
        """Drones resting on the ground whose setpoint keeps them there (waypoint z or velocity vz)."""
        if self.action_mode not in ("waypoint", "velocity"):
            return np.zeros(self.n, dtype=bool)
        landed = (states[:, 2] < AIRBORNE_Z_M) & (np.linalg.norm(states[:, 6:9], axis=1) < LANDED_SPEED_M_S)
        if self.action_mode == "waypoint":
            stay = acts[:, 2] <= DISARM_SETPOINT_Z_M
        else:
            stay = (acts[:, 2] <= 0.0) & (np.hypot(acts[:, 0], acts[:, 1]) < 0.1)
        return landed & stay

    def _station(self, name: str):
        for s in self.scenario.stations:
            if s.name == name:
                return s
        raise KeyError(name)

    def _update_station(self, i: int, state: np.ndarray) -> None:
        st = self.status[i]
        rules = cg.SiteRules()
        here = ""
        for s in self.scenario.stations:
            if cg.at_site(state[0:3], state[6:9], np.asarray(s.position_m[:2]), rules):
                here = s.name
                break
        if here and here != st.at_station:  # arrival: unload, then load the order
            s = self._station(here)
            order = st.loading_order
            if order is None:
                deliveries = [(r.position_m, r.items) for r in self.board.open_requests() if not r.is_pickup]
                order = cg.greedy_loading_order(
                    np.asarray(s.position_m[:2]), deliveries, self.item_weights, st.capacity_kg, s.supplies
                )
            st.cargo = cg.load_at_station(order, self.item_weights, st.capacity_kg, s.supplies)
            self._set_payload(i)
        st.at_station = here

    def _site_events(self, states: np.ndarray) -> None:
        rules = cg.SiteRules()
        for i in range(self.n):
            st = self.status[i]
            if not st.alive:
                continue
            self._update_station(i, states[i])
            for r in self.board.open_requests():
                if not cg.at_site(states[i, 0:3], states[i, 6:9], r.position_m, rules):
                    continue
                if not cg.can_serve(st.cargo, r.items, self.item_weights, st.capacity_kg):
                    continue
                st.cargo = cg.apply_request(st.cargo, r.items)
                self.board.serve(r.name, self.possible_agents[i], self.time_s)
                if r.is_pickup:
                    st.pickups += 1
                else:
                    st.deliveries += 1
                self._set_payload(i)

    def _goal_progress(self, states: np.ndarray) -> np.ndarray:
        """Metres each drone came horizontally closer to its current goal this step (reward shaping).

        The goal is the nearest open request the drone can serve now, else the nearest station. A step in
        which the goal changes (a request served, cargo loaded) or the drone is dead gives 0.
        """
        out = np.zeros(self.n)
        for i in range(self.n):
            xy = states[i, 0:2]
            best, best_d = "", math.inf
            if self.status[i].alive:
                st = self.status[i]
                for r in self.board.open_requests():
                    if cg.can_serve(st.cargo, r.items, self.item_weights, st.capacity_kg):
                        d = float(np.hypot(*(xy - np.asarray(r.position_m))))
                        if d < best_d:
                            best, best_d = f"request:{r.name}", d
                if not best:
                    for s in self.scenario.stations:
                        d = float(np.hypot(*(xy - np.asarray(s.position_m[:2]))))
                        if d < best_d:
                            best, best_d = f"station:{s.name}", d
            if best and best == self._prev_goal[i]:
                out[i] = self._prev_goal_dist[i] - best_d
            self._prev_goal[i] = best
            self._prev_goal_dist[i] = best_d if best else np.nan
        return out

    def _safety(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        crashed = np.zeros(self.n, dtype=bool)
        collided = np.zeros(self.n, dtype=bool)
        sx, sy = self.scenario.world.size_m
        for i in range(self.n):
            st = self.status[i]
            if not st.alive:
                continue
            x, y, z = states[i, 0:3]
            speed = float(np.linalg.norm(states[i, 6:9]))
            reason = ""
            if any(b.contains(x, y, z, COLLISION_RADIUS_M) for b in self.scenario.buildings):
                reason = "crash_building"
            elif any(
                np.linalg.norm(states[i, 0:3] - p) < r + COLLISION_RADIUS_M
                for p, r in self.moving_obstacles()
            ):
                reason = "crash_obstacle"
            elif not (-1.0 <= x <= sx + 1.0 and -1.0 <= y <= sy + 1.0) or z > self.scenario.world.ceiling_m:
                reason = "out_of_bounds"
            elif z < AIRBORNE_Z_M and speed > CRASH_IMPACT_SPEED_M_S:
                reason = "crash_ground"
            elif (
                abs(states[i, 3]) > CRASH_TILT_RAD
                or abs(states[i, 4]) > math.radians(85)
                and z < AIRBORNE_Z_M
            ):
                reason = "crash_flipped"
            elif (
                st.rotor_failed
                and z < AIRBORNE_Z_M
                and self.time_s > self.scenario.drones[i].rotor_failure_s + 0.5
            ):
                reason = "rotor_failure"
            if reason:
                crashed[i] = True
                st.alive, st.reason = False, reason
        pos = states[:, 0:3]
        airborne = pos[:, 2] > AIRBORNE_Z_M
        for i in range(self.n):
            for j in range(i + 1, self.n):
                if not (airborne[i] or airborne[j]):
                    continue
                horizontal = np.hypot(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1])
                if (
                    horizontal < 2 * COLLISION_RADIUS_M
                    and abs(pos[i, 2] - pos[j, 2]) < 2 * COLLISION_HALF_HEIGHT_M
                ):
                    for k in (i, j):
                        collided[k] = True
                        if self.status[k].alive:
                            self.status[k].alive, self.status[k].reason = False, "collision"
        return crashed, collided

    def _scene(self, states: np.ndarray) -> dict[str, np.ndarray]:
        """What every observation of this instant shares: broadcast positions, the alive mask, obstacles."""
        per = self.perception
        if self.observe_truth:
            where = states[:, 0:3]
        else:  # what every drone broadcasts: its navigation solution (and its odometry velocity)
            where = np.column_stack([per.nav_pose[:, 0], per.nav_pose[:, 1], per.altitude_m])
        now, soon = self.moving_obstacles(), self.moving_obstacles(self.time_s + 0.1)
        p_now = np.array([p for p, _ in now]).reshape(-1, 3)
        p_soon = np.array([q for q, _ in soon]).reshape(-1, 3)
        return {
            "where": where,
            "alive": np.array([st.alive for st in self.status]),
            "obstacles": p_now,
            "obstacle_velocity": (p_soon - p_now) / 0.1,
        }

    def _observe(self, i: int, states: np.ndarray, scene: dict[str, np.ndarray]):
        lay = self.layout
        st = self.status[i]
        per = self.perception
        truth = states[i]
        if self.observe_truth:
            x, y, yaw = truth[0], truth[1], truth[5]
            alt, rp = truth[2], truth[3:5]
        else:
            x, y, yaw = per.nav_pose[i]
            alt, rp = per.altitude_m[i], per.roll_pitch[i]
        std = self.perception.pose_std(i)
        c, s = math.cos(yaw), math.sin(yaw)
        v = truth[6:9]  # odometry measures the body velocity (its noise enters the SLAM; here the mean)
        vb = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])
        accel, gyro = per.accel[i], per.gyro[i]
        stations = self.scenario.stations
        if stations:
            sp = min(
                (np.asarray(s_.position_m[:2]) for s_ in stations), key=lambda p: np.hypot(p[0] - x, p[1] - y)
            )
            sdx, sdy = sp[0] - x, sp[1] - y
        else:
            sdx = sdy = 0.0
        landed = float(truth[2] < AIRBORNE_Z_M and np.linalg.norm(truth[6:9]) < LANDED_SPEED_M_S)
        own = [
            x, y, yaw, *np.nan_to_num(std, nan=0.0), alt, *vb, *rp, *gyro, *accel, st.soc,
            self._cargo_kg(i) / max(st.capacity_kg, 1e-9), self.time_s / self.scenario.max_duration_s, sdx, sdy, landed,
        ]  # fmt: skip
        cargo = [st.cargo.get(k, 0) for k in self.items]
        reqs = np.zeros((lay.max_requests, len(lay.REQUEST)))
        open_r = sorted(
            self.board.open_requests(), key=lambda r: np.hypot(r.position_m[0] - x, r.position_m[1] - y)
        )
        for k, r in enumerate(open_r[: lay.max_requests]):
            deliver = sum(n * self.item_weights[it] for it, n in r.items.items() if n > 0)
            pickup = sum(-n * self.item_weights[it] for it, n in r.items.items() if n < 0)
            servable = cg.can_serve(st.cargo, r.items, self.item_weights, st.capacity_kg)
            reqs[k] = [r.position_m[0] - x, r.position_m[1] - y, deliver, pickup, float(servable), 1.0]
        nbrs = np.zeros((lay.max_neighbors, len(lay.NEIGHBOR)))
        radius = self.scenario.sensors.communication_radius_m
        sense = self.scenario.sensors.detector_range_m
        me = np.array([x, y, alt])
        rel_d = scene["where"] - me
        dist_d = np.linalg.norm(rel_d, axis=1)
        keep = scene["alive"] & (dist_d <= radius)
        keep[i] = False
        # moving obstacles seen by the camera/detector are reported like neighbours
        rel_o = scene["obstacles"] - me
        dist_o = np.linalg.norm(rel_o, axis=1)
        seen = dist_o <= sense
        rels = [rel_d[keep], rel_o[seen]]
        dists = [dist_d[keep], dist_o[seen]]
        vels = [states[keep, 6:9], scene["obstacle_velocity"][seen]]
        rel_all, dist_all, vel_all = np.concatenate(rels), np.concatenate(dists), np.concatenate(vels)
        order = np.argsort(dist_all, kind="stable")[: lay.max_neighbors]
        for k, j in enumerate(order):
            nbrs[k] = [rel_all[j, 0], rel_all[j, 1], rel_all[j, 2], vel_all[j, 0], vel_all[j, 1], 1.0]
        vec = np.concatenate([np.asarray(own, dtype=np.float64), cargo, reqs.ravel(), nbrs.ravel()]).astype(
            np.float32
        )
        if self.scenario.camera.enabled:
            return {"vector": vec, "image": self._physics.camera_image(i)}
        return vec

    def _info(self, i: int, clipped: int = 0) -> dict[str, Any]:
        st = self.status[i]
        return {
            "time_s": self.time_s,
            "soc": st.soc,
            "cargo": dict(st.cargo),
            "deliveries": st.deliveries,
            "pickups": st.pickups,
            "energy_j": st.energy_j,
            "alive": st.alive,
            "reason": st.reason,
            "clipped_actions": clipped,
            "at_station": st.at_station,
        }


def _reset_rows(cstate, rows: np.ndarray):
    """The controller state with the rows of disarmed drones re-initialised."""
    fresh = type(cstate).zeros(len(rows))
    fields = {}
    for f in dataclasses.fields(cstate):
        old, new = np.asarray(getattr(cstate, f.name)), np.asarray(getattr(fresh, f.name))
        fields[f.name] = np.where(rows.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)
    return type(cstate)(**fields)


def max_range_m(airframe: Airframe, cruise_speed_m_s: float = 4.0, reserve: float = 0.7) -> float:
    """Range on a full battery: hover endurance at the design payload times a cruise speed, with a reserve."""
    return reserve * bt.hover_endurance_s(airframe, airframe.design_payload_kg, dt_s=2.0) * cruise_speed_m_s


def _rebuild(kwargs: dict[str, Any]) -> DeliveryEnv:
    return DeliveryEnv(**kwargs)


def _choice(name: str, value: Any, allowed: tuple) -> None:
    if value not in allowed:
        raise SwarmInputError(
            name, f"unknown value {value!r}", f"use one of {', '.join(repr(a) for a in allowed)}"
        )
