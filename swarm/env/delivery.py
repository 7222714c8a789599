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

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from swarm.env import sites
from swarm.env.actions import ActionContext, make_action_mode
from swarm.env.board import RequestBoard
from swarm.env.broadcast import FleetBroadcast
from swarm.env.builder import build_world, make_physics
from swarm.env.clock import StageClock
from swarm.env.control_loop import FleetControl
from swarm.env.facade import FacadeApproaches
from swarm.env.fleet import FleetStatus, global_state, global_state_size, request_slots
from swarm.env.observations import fleet_observations
from swarm.env.perception import FleetPerception
from swarm.env.rewards import RewardWeights
from swarm.env.rules import DeliveryRules
from swarm.env.spaces import ObservationLayout, action_space, observation_space
from swarm.env.validate import agent_row, check_actions, check_env_args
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
        threads: int = 1,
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
        self._row = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.n = len(self.possible_agents)
        self.dt_s = float(sc.rates.env_step_s)
        self.control_dt_s = 1.0 / sc.rates.control_hz
        self._substeps = int(round(self.dt_s / self.control_dt_s))
        truth = controller_feedback == "truth"
        self.control = FleetControl(self.world, sc.rates.control_hz, self._substeps, truth, threads)
        self.items = self.world.items
        self.layout = ObservationLayout(self.items, max_visible_requests, max_neighbors)
        cam = (sc.camera.height_px, sc.camera.width_px) if sc.camera.enabled and sc.camera.in_observations else None  # fmt: skip
        self._obs_space = observation_space(self.layout, cam)
        self._act_space = action_space(self.mode, sc)
        self._act_low, self._act_high = self._act_space.low.astype(float), self._act_space.high.astype(float)
        self.rules = DeliveryRules(self.world, self.reward_weights, self.dt_s)
        self._state_request_slots = request_slots(
            len(sc.requests), random_requests_per_min, sc.max_duration_s
        )
        size = global_state_size(self.n, len(self.items), self._state_request_slots)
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
        self.perception = FleetPerception(w, states.array, rng_sensors, slam=self.slam_kind,
                                          association=self.association, threads=self.control.threads)  # fmt: skip
        self.board = RequestBoard.from_scenario(
            sc, rng_board, random_rate_per_min=self.random_requests_per_min
        )
        self.board.advance(0.0)
        self.status = FleetStatus.start(sc, w.capacity_kg, self.rules.item_weights)
        self._mass_kg = np.array([af.mass_kg for af in w.airframes])
        self._ctx = ActionContext.start(states.position, states.yaw, w.speed_for_throttle, self.dt_s)
        for i in range(self.n):
            self._set_payload(i)
        self.control.reset(states.velocity)
        self.facade = FacadeApproaches(sc, self._physics.camera if sc.camera.enabled else None)
        for i in self.rules.reset(self.status, self.board, states):
            self._set_payload(i)
        if self._renderer is not None:
            self._renderer.reset(self)
        names = w.station_names
        return self._observations(states), {
            a: self.status.info(i, 0.0, names) for i, a in enumerate(self.agents)
        }

    def step(self, actions: dict[str, np.ndarray]):
        if self._physics is None or not self.agents:
            raise RuntimeError("call reset() before step() (and again after every agent is done)")
        clock = self.stage_clock
        clock.start()
        st = self.status
        live = np.ones(len(self.possible_agents), dtype=bool)  # usually every agent is still in the episode
        if len(self.agents) < len(self.possible_agents):
            live = np.isin(self.possible_agents, self.agents)
        acts, clipped, given = check_actions(
            actions, self.agents, self.possible_agents, self._act_low, self._act_high
        )
        acts[~given] = self.mode.default_actions(self._ctx)[~given]
        states = FleetState(self._physics.states())
        if self.facade.active:  # drones closing on a facade fly on their camera
            acts = self.facade.steer(acts, states, self.perception.feedback(states.array), st.alive, self.time_s,
                                     self._physics.camera_image)  # fmt: skip
        self._ctx.position_m = self.control.position(states.array, self.perception)  # the controllers' own
        sp = self.mode.setpoints(acts, self._ctx)  # once per env step
        disarm = self.mode.disarm(acts, self.perception.landed_estimate(states.array))  # as the drone knows
        self.control.disarm(disarm)
        off = disarm | ~st.alive | (st.soc <= 0.0)
        self.rules.rotor_failures(st, self.time_s)
        clock.lap("actions")
        speeds, self.time_s = self.control.run(self._physics, self.perception, sp, self._mass_kg, off,
                                               st.rotor_failed, st.alive, self.time_s, clock)  # fmt: skip
        states = FleetState(self._physics.states())
        self.board.advance(self.time_s)
        self.perception.step_update(states.array, st.alive, self.time_s)
        clock.lap("estimators")
        rew = self.rules.step(st, self.board, states, speeds, self.time_s, self.possible_agents,
                              self._set_payload, clock.lap, self.facade)  # fmt: skip
        obs = self._observations(states)
        clock.lap("observations")
        rewards, terms, truncs, infos = st.outcomes(
            self.possible_agents, live, rew, self.board.all_served(),
            self.time_s >= self.scenario.max_duration_s - 1e-9, clipped, self.time_s, self.world.station_names,
        )  # fmt: skip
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
        return global_state(self._physics.states(), self.status, self.board.requests, self.time_s,
                            self.scenario.max_duration_s, self._state_request_slots)  # fmt: skip

    def __reduce__(self):
        """Pickles as its constructor arguments (a fresh env: call reset() after loading)."""
        return (_rebuild, (self._init_kwargs,))

    # ----- what the fleet publishes, and the ground station's commands --------------------------------
    def moving_obstacles(self, time_s: float | None = None) -> list[tuple[np.ndarray, float]]:
        """(position, radius) of each moving obstacle at ``time_s`` (default now): back and forth on a segment."""
        return sites.moving_obstacles(self.scenario, self.time_s if time_s is None else time_s)

    def broadcast(self) -> FleetBroadcast:
        """What the drones report to the ground station (their own estimates, no truth) and the board."""
        per = self.perception
        return FleetBroadcast.publish(
            self.time_s, self.possible_agents, np.isin(self.possible_agents, self.agents), per.position_estimate(),
            per.nav_pose[:, 2], per.velocity_estimate(), self.status, self.world.station_names,
            self.world.max_range_m, self.board.visible(), self.moving_obstacles(),
            self.moving_obstacles(self.time_s + 0.1),
        )  # fmt: skip

    def approach_facade(self, agent: str, request: str) -> None:
        """Hand ``agent`` over to its onboard final approach to the wall-mounted ``request`` (see
        :mod:`swarm.env.facade`); it must be at the approach point, facing the wall, in waypoint mode."""
        i = agent_row(self._row, agent)
        self.facade.command(
            i, agent, request, self.time_s, self.perception.position_estimate()[i, :2], self.action_mode
        )

    def set_loading_order(self, agent: str, items: dict[str, int] | None) -> None:
        """What ``agent`` loads at its next station stop (``None``: the greedy default)."""
        self.status.loading_order[agent_row(self._row, agent)] = None if items is None else dict(items)

    @property
    def renderer(self):
        """The live view / recorder (``None`` until rendering starts)."""
        return self._renderer

    def camera_frames(self) -> tuple[int, float]:
        """Camera frames the physics rendered since reset, and the wall time they took (s)."""
        return self._physics.frames_rendered, self._physics.render_wall_s

    def rotor_speeds(self) -> np.ndarray:
        """(N, 4) actual rotor speeds (rad/s) of the physics."""
        return self._physics.rotor_speeds()

    def true_states(self) -> FleetState:
        """The physics' true states (for logs, plots and tests; never part of an observation)."""
        return FleetState(self._physics.states())

    # ----- internals ---------------------------------------------------------------------------------
    def _observations(self, states: FleetState):
        per, truth = self.perception, self.observe_truth
        nav = per.truth_view(states.array) if truth else per.nav_view(states.array)
        where = states.position if truth else per.position_estimate()
        mat = fleet_observations(self.layout, self.status, nav, self.board, self.world, where,
                                 states.velocity if truth else nav.velocity_m_s, self.time_s)  # fmt: skip
        agents = self.agents
        idx = [self._row[a] for a in agents]
        if self.scenario.camera.enabled and self.scenario.camera.in_observations:
            return {
                a: {"vector": mat[i], "image": self._physics.camera_image(i)} for a, i in zip(agents, idx)
            }
        return {a: mat[i] for a, i in zip(agents, idx)}

    def _set_payload(self, i: int) -> None:
        """The physics and the controller's feed-forward both carry the current cargo."""
        payload = float(self.status.cargo_kg[i])
        self._physics.set_payload_mass(i, payload)
        self._mass_kg[i] = self.world.airframes[i].mass_kg + payload
        self._ctx.set_cargo(i, self.world.airframes[i], payload)


def _rebuild(kwargs: dict[str, Any]) -> DeliveryEnv:
    return DeliveryEnv(**kwargs)
