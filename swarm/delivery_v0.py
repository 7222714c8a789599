"""Delivery swarm environment, version 0: quadrotors picking up and delivering items for requests.

Several delivery quadrotors, each flying the Drake physics (one ``MultibodyPlant`` for the whole fleet, rotor
thrust, drag and gyroscopic torques, first-order motors, drag, gusty wind, ground and building contact; or the
compiled fast path held equal to it, ``physics="fast"``) under its own cascaded PID controller, fly on what
their own sensors tell them: an IMU-driven navigation filter (error-state Kalman filter INS corrected by
barometer, magnetometer, leg contact switches and camera landmarks) and the paper's SLAM (EKF-SLAM batched over
the fleet by default, or GTSAM iSAM2) on the same camera detections. They serve the requests of a city block:
the paper's PEAS and ODESA specification (section 3.1, Tables 1-2).

.. code-block:: python

    from swarm import delivery_v0

    env = delivery_v0.parallel_env(action_mode="velocity")
    observations, infos = env.reset(seed=42)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)
    env.close()

==================== =====================================================================================
Import               ``from swarm import delivery_v0``
Actions              continuous (``Box``, float32, shape (4,)); the mode is chosen at construction
Parallel API         yes (``parallel_env``); AEC through PettingZoo's conversion (``env``)
Manual control       no
Agents               ``drone_0`` ... ``drone_{N-1}`` (N from the scenario or ``num_drones``)
Observation shape    (24 + n_items + 6 * max_visible_requests + 6 * max_neighbors,) float32; a ``Dict``
                     with an ``image`` (H, W, 3) uint8 when the camera is enabled (and the scenario's
                     ``[camera] in_observations`` is true, the default)
State shape          ``env.state()``: every drone's true state, battery, cargo; the requests (float32)
Step                 ``env.dt_s`` simulated seconds (the scenario's ``rates.env_step_s``, default 0.1 s);
                     the controller runs at ``rates.control_hz`` (default 100 Hz) inside a step
==================== =====================================================================================

PEAS (paper Table 1)
--------------------
* **Performance measure** - "reach the destination quickly and correctly": the reward (below).
* **Environment** - roads, buildings and objects: the scenario's city block, stations, moving obstacles.
* **Actuators** - the four rotors (every action mode ends as four rotor speed commands).
* **Sensors** - camera and IMU, plus the landmark detector (SLAM) and the request board.

ODESA (paper Table 2)
---------------------
* **Partially observable** - a drone observes its own sensors and SLAM estimate, its cargo and battery, the open
  requests, and other drones only within ``sensors.communication_radius_m``; never the ground truth unless
  ``observe_truth=True`` (debugging).
* **Stochastic** - wind gusts, sensor noise, clutter, random request arrivals; all from the ``reset`` seed.
* **Sequential** - one continuing episode per mission.
* **Dynamic** - requests arrive during the episode (``arrival_s``, ``random_requests_per_min``); moving
  obstacles in the scenario.
* **Multi-agent** - N drones sharing the airspace and the request board.

Actions (``action_mode``)
-------------------------
============  ============================================================================================
``rotor``     four normalised rotor commands 0..1 (front, left, back, right), through the airframe's
              throttle map
``attitude``  collective thrust 0..1 of the maximum, roll and pitch -0.5..0.5 rad, yaw rate -2..2 rad/s
``velocity``  vx, vy -5..5 m/s, vz -2..2 m/s, yaw rate -1.5..1.5 rad/s (``velocity_frame`` ``world`` or
              ``body``), tracked by the cascaded controller
``waypoint``  x, y (m, inside the world), z 0..ceiling (m), yaw -pi..pi (rad): a position setpoint; one at
              0.2 m or lower is a landing: a drone that believes it has arrived (within 0.1 m) keeps
              descending until its legs touch, then stops its motors
============  ============================================================================================

Finite out-of-range actions are clipped (``info["clipped_actions"]`` counts the clipped entries); an action of
the wrong shape, with NaN or infinity, or for an agent that is not live raises ``ValueError`` naming the agent.
Agents missing from the action dict take the mode's default action (hold position; hover in the attitude and
rotor modes). Actions become controller setpoints once per env step (the attitude mode's yaw rate is
integrated into its yaw setpoint once per step).

Observation (flat float32 vector; ``env.unwrapped.layout.names()`` lists every entry)
--------------------------------------------------------------------------------------
* own (24), every field from the drone's own sensors and filter (never the truth, unless ``observe_truth``):
  x, y (m), yaw (rad) of the navigation solution (INS) and their standard deviations (its covariance); altitude
  (m, INS: barometer-aided); body velocity (m/s, INS velocity in the heading frame); roll, pitch (rad, INS);
  gyroscope (rad/s) and accelerometer (m/s^2) samples (the IMU); state of charge (battery monitor); load
  fraction of capacity (the drone's own cargo); episode time fraction; nearest station dx, dy (m, from the
  navigation solution to the map's stations); landed (leg contact switches closed and the velocity estimate
  below 0.3 m/s);
* cargo: count of each item kind aboard (items sorted by name);
* requests: the ``max_visible_requests`` nearest open requests: dx, dy (m), weight to deliver, weight to pick
  up (kg), servable now, valid;
* neighbours: the ``max_neighbors`` nearest drones within the communication radius, as they broadcast their
  own navigation solutions (relative to this drone's own), and moving obstacles within the detector range: dx,
  dy, dz (m), vx, vy (m/s), valid.

Rewards (per agent and step; :class:`swarm.env.rewards.RewardWeights`)
----------------------------------------------------------------------
``+10`` per delivery and per pickup completed, ``-0.1`` per simulated second, ``-0.02`` per kJ of electrical
energy, ``-50`` for a crash (building, ground impact faster than 2.5 m/s, flip, out of bounds, rotor failure),
``-50`` for a collision between drones (both), ``-50`` when the battery empties. Optional shaping
(``RewardWeights.progress_per_m``, default 0): that weight times the metres a drone came horizontally closer
to its current goal during the step (the nearest open request it can serve now, else the nearest station; 0
in a step where the goal changes).

Deliveries and pickups: within 1.5 m of the site horizontally, below 2.6 m and slower than 0.6 m/s, with the
items aboard (delivery) or the capacity free (pickup). Stations are supply trucks: arriving at one unloads and
loads the drone's loading order (``env.unwrapped.set_loading_order``; default: the nearest open deliveries that
fit); a drone landed at a station charges at the station's ``charge_power_w``. An optional solar panel charges
in flight (``battery.solar_panel_area_m2`` of the airframe, ``solar_irradiance_w_m2`` of the scenario).

Termination and truncation
--------------------------
An agent terminates when it crashes, collides, lands with an empty battery, or when every request is served
(all agents). Every agent is truncated at ``max_duration_s``. Terminated agents leave ``env.agents``.

Arguments
---------
========================== ==============================================================================
``scenario``               path to a scenario TOML or a :class:`swarm.scenario.Scenario` (default: the
                           embedded city block: 3 drones, 2 stations, 4 buildings, 5 requests)
``num_drones``             overrides the fleet size (extra drones park at the stations)
``action_mode``            ``rotor``, ``attitude``, ``velocity`` or ``waypoint`` (default)
``render_mode``            ``None``, ``human`` (meshcat live view) or ``rgb_array`` (top-down frames)
``max_duration_s``         episode time limit (default: the scenario's)
``velocity_frame``         ``world`` or ``body`` (velocity mode)
``observe_truth``          observe the true pose instead of the SLAM estimate (debugging)
``slam``                   ``ekf`` (default), ``isam2`` or ``none`` (odometry dead reckoning)
``association``            ``nn`` (default), ``jcbb`` or ``known``
``controller_feedback``    ``estimate`` (default: the controller flies on the INS: position, velocity,
                           attitude, bias-corrected gyro) or ``truth`` (control studies)
``camera``                 render each drone's forward camera into the observation (default: the scenario's;
                           wall-mounted requests need it: ``env.approach_facade(agent, request)`` hands a
                           drone over to its camera approach, :mod:`swarm.env.facade`)
``random_requests_per_min`` Poisson arrivals of extra requests (default 0)
``reward_weights``         :class:`swarm.env.rewards.RewardWeights`
``max_visible_requests``   request slots in the observation (default 5)
``max_neighbors``          neighbour slots in the observation (default 4)
``record``                 record a meshcat animation even without ``render_mode="human"``
``physics``                ``drake`` (default: the ``MultibodyPlant`` reference world; cameras render) or
                           ``fast`` (the compiled batched path, :mod:`swarm.world.fleet_physics`: same model,
                           held equal to Drake by tests; crashes by analytic rules; no camera frames)
``threads``                numba threads sharing the drones in the fast path's compiled control loop and in
                           the estimators' fused filter updates on either path (default 1; 0: every core numba
                           has, ``NUMBA_NUM_THREADS``); the flight is the same for any count. Keep 1 when
                           running one env per core (vectorised RL envs)
========================== ==============================================================================

Version history
---------------
* v0: initial release.
"""

from __future__ import annotations

from pettingzoo.utils import parallel_to_aec, wrappers

from swarm.env.delivery import DeliveryEnv

__all__ = ["env", "parallel_env", "raw_env"]


def parallel_env(**kwargs) -> DeliveryEnv:
    """The parallel environment (the native API)."""
    return DeliveryEnv(**kwargs)


def raw_env(**kwargs):
    """The AEC environment without wrappers."""
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs):
    """The AEC environment with PettingZoo's order-enforcing wrapper."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))
