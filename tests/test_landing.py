"""Landing in waypoint mode: a setpoint at the ground descends until the legs touch, whatever the height estimate.

A drone whose altitude estimate reads low (a barometer bias) and that flies to a landing setpoint by that estimate
alone stops short of the ground and hovers there: before the rule below, a drone of ``swarm demo`` hovered
10-15 cm over its pad for 10 s while its horizontal estimate drifted 1 m. The final descent (``LAND_FINAL_M``)
holds the height setpoint ``LAND_STEP_M`` under the drone's own estimate until touch-down, as PX4's land mode
descends until its land detector fires.
"""

from __future__ import annotations

import numpy as np

from swarm.env.actions import (
    DISARM_SETPOINT_Z_M,
    LAND_FINAL_M,
    LAND_OVER_M,
    LAND_STEP_M,
    ActionContext,
    WaypointMode,
)
from swarm.env.delivery import DeliveryEnv


def _ctx(position_m):
    n = len(position_m)
    ctx = ActionContext.start(np.zeros((n, 3)), np.zeros(n), lambda t: t, 0.1)
    ctx.position_m = np.asarray(position_m, dtype=float)
    return ctx


def test_a_landing_setpoint_turns_into_a_descent_once_the_drone_believes_it_has_arrived():
    mode = WaypointMode()
    actions = np.array(
        [
            [1.0, 2.0, 0.0, 0.3],
            [1.0, 2.0, 0.0, 0.0],
            [1.0, 2.0, 1.5, 0.0],
            [3.0, 4.0, 0.1, 0.0],
            [3.0, 4.0, 0.1, 0.0],
        ]
    )
    at = [[1.05, 2.0, 0.08], [1.0, 2.0, 0.5], [1.0, 2.0, 1.55], [3.0, 4.1, 0.15], [3.3, 4.0, 0.15]]
    sp = mode.setpoints(actions, _ctx(at))
    # landing, arrived over its spot by its estimate, not down: LAND_STEP_M under where it believes it is
    np.testing.assert_allclose(sp.position_m[0], [1.0, 2.0, 0.08 - LAND_STEP_M])
    np.testing.assert_allclose(sp.position_m[1], [1.0, 2.0, 0.0])  # still 0.5 m up: the setpoint as given
    np.testing.assert_allclose(sp.position_m[2], [1.0, 2.0, 1.5])  # not a landing
    np.testing.assert_allclose(sp.position_m[3], [3.0, 4.0, 0.15 - LAND_STEP_M])
    np.testing.assert_allclose(sp.position_m[4], [3.0, 4.0, 0.1])  # 0.3 m beside: it gets there first
    assert 0.05 < LAND_FINAL_M < 0.5 and 0.1 < LAND_OVER_M < 0.3 and DISARM_SETPOINT_Z_M >= 0.1
    np.testing.assert_allclose(sp.yaw_rad, actions[:, 3])


def test_a_landing_setpoint_above_the_resting_height_still_lands_and_stops_the_motors():
    """A landing setpoint (at or under DISARM_SETPOINT_Z_M) the drone would reach in the air, as a height
    estimate that reads low makes it: flown to by the position loop alone it hovers there, legs clear of the
    ground, until its height error creeps. Here on the true state, the setpoint 9 cm above the resting height."""
    env = DeliveryEnv(None, num_drones=1, action_mode="waypoint", physics="drake", slam="none",
                      controller_feedback="truth")  # fmt: skip
    env.reset(seed=0)
    agent = env.agents[0]
    start = env.true_states().array[0, :3].copy()
    rest_z = start[2]
    up = np.array([start[0], start[1], 1.5, 0.0], dtype=np.float32)
    for _ in range(40):  # climb to 1.5 m and settle
        env.step({agent: up})
    assert env.true_states().array[0, 2] > 1.2
    down = np.array([start[0], start[1], DISARM_SETPOINT_Z_M, 0.0], dtype=np.float32)
    assert DISARM_SETPOINT_Z_M - rest_z > 0.05  # in the air, were it held there
    landed_at = None
    for k in range(100):
        env.step({agent: down})
        if landed_at is None and env._physics.rotor_speeds().max() < 1.0:
            landed_at = k
    # on its legs with the motors stopped within 4 s (measured 2.4 s; by the position loop alone 6.1 s: it settles
    # at the setpoint and sinks only as its height error creeps)
    assert landed_at is not None and landed_at < 40
    assert abs(env.true_states().array[0, 2] - rest_z) < 0.01 and env._physics.asleep[0]
