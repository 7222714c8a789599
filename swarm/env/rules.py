"""The delivery task's rules, apart from the env's plumbing (PettingZoo MPE's ``Scenario``).

Once per env step, after the physics, for the whole fleet: battery and charging (:mod:`~swarm.env.energy`),
station stops, deliveries and pickups (:mod:`~swarm.env.sites`), crashes and collisions
(:mod:`~swarm.env.safety`), then the rewards (:mod:`~swarm.env.rewards`). :class:`DeliveryRules` holds what the
rules read from the world once; the fleet's book-keeping (:class:`~swarm.env.fleet.FleetStatus`) and the request
board are the env's, updated in place. Drones whose cargo changes are returned so the env can give their
physics and controller the new payload.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from swarm.env import safety, sites
from swarm.env.energy import step_energy
from swarm.env.rewards import RewardWeights, step_rewards
from swarm.world.battery import FleetBattery
from swarm.world.camera_landmarks import Boxes
from swarm.world.state import FleetState


class DeliveryRules:
    """The rules of one world (see the module docstring); :meth:`reset` starts an episode."""

    def __init__(self, world, reward_weights: RewardWeights, dt_s: float) -> None:
        sc = world.scenario
        self.world, self.weights, self.dt_s = world, reward_weights, float(dt_s)
        self.item_weights = {k: world.item_weight(k) for k in world.items}
        self.boxes = Boxes.from_buildings(sc.buildings)
        self.rotor_failure_s = np.array([d.rotor_failure_s for d in sc.drones], dtype=float)
        self.progress = sites.GoalProgress(world.n)
        self.battery = FleetBattery.from_airframes(world.airframes)

    def reset(self, status, board, states: FleetState) -> list[int]:
        """An episode starts: the drones standing at a station load their orders."""
        self.progress = sites.GoalProgress(self.world.n)
        return sites.station_events(status, states, self.world, board, self.item_weights, first=True)

    def rotor_failures(self, status, time_s: float) -> None:
        """Scheduled rotor failures that are due."""
        status.rotor_failed |= (self.rotor_failure_s >= 0) & (time_s >= self.rotor_failure_s)

    def step(
        self,
        status,
        board,
        states: FleetState,
        rotor_speeds: np.ndarray,
        time_s: float,
        agents: list[str],
        set_payload: Callable[[int], None],
        lap: Callable[[str], None] = lambda stage: None,
        facade=None,
    ) -> np.ndarray:
        """One env step's consequences; returns the (N,) rewards.

        ``rotor_speeds`` is (control periods, N, 4), ``set_payload(i)`` re-applies drone ``i``'s cargo,
        ``lap(stage)`` books the time since the last lap to a stage of the env's clock, ``facade`` the env's
        :class:`~swarm.env.facade.FacadeApproaches` (wall-mounted requests are served on a drone's release).
        """
        st, w, sc = status, self.world, self.world.scenario
        before = st.counters()
        soc, energy = step_energy(self.battery, st, safety.landed(states), w.station_charge_w, rotor_speeds,
                                  self.dt_s, sc.solar_irradiance_w_m2)  # fmt: skip
        st.energy_j += np.where(st.alive, energy, 0.0)
        st.battery_empty |= (st.soc > 0.0) & (soc <= 0.0)
        st.soc = soc
        lap("energy")
        changed = sites.station_events(st, states, w, board, self.item_weights)
        walls = facade.wall_requests if facade is not None else frozenset()
        changed += sites.request_events(st, states, board, self.item_weights, agents, time_s, walls)
        if facade is not None:
            changed += facade.serve(st, board, states, self.item_weights, agents, time_s)
        for i in changed:
            set_payload(i)
        lap("sites")
        pos, rad, _ = sites.obstacle_arrays(sc, time_s)
        crashed, why = safety.first_crash(states, self.boxes, sc.world.size_m, sc.world.ceiling_m, pos, rad,
                                          st.rotor_failed, self.rotor_failure_s, time_s, st.alive)  # fmt: skip
        for i in np.flatnonzero(crashed):
            st.reason[i] = why[i]
        st.alive &= ~crashed
        collided = safety.collisions(states.position, np.ones(len(st.alive), dtype=bool))
        st.end(collided, "collision")
        st.end(st.battery_empty & (states.z < safety.AIRBORNE_Z_M) & (states.speed < 0.5), "battery_empty")
        lap("safety")
        energy_used, deliveries, pickups = (now - was for now, was in zip(st.counters()[:3], before[:3]))
        progress = self.progress.update(st, states, board, w) if self.weights.progress_per_m else None
        rew = step_rewards(self.weights, self.dt_s, deliveries, pickups, energy_used, crashed, collided,
                           st.battery_empty & ~before[3], progress)  # fmt: skip
        lap("rewards")
        return rew
