"""Sleep in the env's Drake bridge: light and deep sleep, and drones asleep on their legs with the rotors turning.

A resting drone's joint is locked so the contact solver costs nothing for it (``tests/test_env_physics.py``).
Here: a light sleeper is held clear of its contacts with its geometry kept, reports its exact resting pose and
wakes there; a long sleep goes deep; a drone near a wall sleeps deep at once; the legs' statics
(:func:`swarm.world.plant_kernels.legs_hold`) agree with a linear program solved by Drake's
``MathematicalProgram``; and a take-off with the rotors spinning up under armed sleep flies the trajectory of the
bridge without it to within the legs' sink.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.solvers import MathematicalProgram, Solve

from swarm.env.delivery import DeliveryEnv
from swarm.env.physics import (
    DEEP_SLEEP_AFTER_S,
    LIGHT_SLEEP_LIFT_M,
    SwarmPhysics,
)
from swarm.world.airframe import GRAVITY_M_S2
from swarm.world.plant import BoxObstacle
from swarm.world.plant_kernels import legs_hold


@pytest.fixture(scope="module")
def world():
    env = DeliveryEnv(None, num_drones=4, action_mode="velocity", physics="drake", slam="none")
    env.reset(seed=0)
    return env._physics.world


def _advance(ph, steps: int, cmd) -> None:
    t = ph.time_s
    for _ in range(steps):
        t = round(t + 0.01, 10)
        ph.advance(t, cmd)


def test_a_light_sleeper_is_held_clear_reports_its_rest_pose_and_goes_deep_after_a_long_sleep(world):
    ph = SwarmPhysics(world)
    ph.reset(seed=1)
    assert ph.asleep.all() and ph.lifted.all()  # on the pads: level, clear of everything, light
    rest = ph.states()
    plant, ctx = ph.swarm.plant, ph._plant_ctx
    z_plant = [plant.GetPositions(ctx, ph.swarm.model_instances[i])[6] for i in range(ph.n)]
    np.testing.assert_allclose(np.array(z_plant) - rest[:, 2], LIGHT_SLEEP_LIFT_M, atol=1e-12)
    # One drone flies (the fleet is stepped); the others sleep on, light, then deep at DEEP_SLEEP_AFTER_S.
    cmd = np.zeros((ph.n, 4))
    cmd[0] = 1.1 * ph.swarm.hover_rotor_speeds_rad_s[:4]
    _advance(ph, 50, cmd)
    assert not ph.asleep[0] and ph.asleep[1:].all() and ph.lifted[1:].all()
    np.testing.assert_array_equal(ph.states()[1:], rest[1:])
    _advance(ph, int(round(DEEP_SLEEP_AFTER_S / 0.01)), cmd)
    assert ph.asleep[1:].all() and not ph.lifted.any()  # deep now: geometry out, body at its rest pose
    np.testing.assert_array_equal(ph.states()[1:], rest[1:])
    z_plant = [plant.GetPositions(ctx, ph.swarm.model_instances[i])[6] for i in range(1, ph.n)]
    np.testing.assert_array_equal(z_plant, rest[1:, 2])


def test_waking_from_light_or_deep_sleep_gives_the_same_flight(world):
    """Light sleep only changes how the sleeper is kept: the same take-off from light and from deep sleep."""
    flights = []
    for deep in (False, True):
        ph = SwarmPhysics(world, armed_sleep=False)
        ph.reset(seed=2)
        if deep:
            ph._deepen(np.flatnonzero(ph.lifted))
        assert ph.asleep.all() and ph.lifted.all() != deep
        cmd = 1.1 * ph.swarm.hover_rotor_speeds_rad_s.reshape(-1, 4)
        states = []
        for _ in range(80):
            _advance(ph, 1, cmd)
            states.append(ph.states())
        assert ph.states()[:, 2].min() > 0.5
        flights.append(np.array(states))
    assert np.abs(flights[0] - flights[1]).max() < 1e-9  # the contact set's order is all that differs


def test_a_drone_next_to_a_wall_or_another_drone_sleeps_deep(world):
    from dataclasses import replace

    p = world.start_poses
    wall = BoxObstacle(center_m=(p[0, 0] + 0.4, p[0, 1], 1.0), size_m=(0.2, 2.0, 2.0))  # 0.3 m off drone 0
    poses = p.copy()
    poses[2, :2] = poses[3, :2] + [0.5, 0.0]  # drone 2 parked 0.5 m from drone 3
    near = replace(world, buildings=(*world.buildings, wall), start_poses=poses)
    ph = SwarmPhysics(near)
    ph.reset(seed=0)
    assert ph.asleep.all()
    np.testing.assert_array_equal(ph.lifted, [False, True, False, False])


def _lp_holds(wrench_b, thrust, yaw_torque, rotors, com, mass, tip_z, mu, load_margin, friction_margin):
    """The legs' statics as a linear program: leg forces f >= margin balancing force and roll/pitch moments."""
    w = mass * GRAVITY_M_S2
    tx, ty, _tz, fx, fy, fz = wrench_b
    load = w - thrust.sum() - fz
    prog = MathematicalProgram()
    f = prog.NewContinuousVariables(4, "f")
    x, y = rotors[:, 0], rotors[:, 1]
    prog.AddLinearEqualityConstraint(np.ones((1, 4)), [load], f)
    prog.AddLinearEqualityConstraint(x.reshape(1, 4), [w * com[0] - x @ thrust + ty - tip_z * fx], f)
    prog.AddLinearEqualityConstraint(y.reshape(1, 4), [w * com[1] - y @ thrust - tx - tip_z * fy], f)
    prog.AddBoundingBoxConstraint(load_margin * w / 4.0, np.inf, f)
    feasible = load > 0 and Solve(prog).is_success()
    r = np.hypot(x, y)
    friction_ok = load > 0 and (
        np.hypot(fx, fy) / load + abs(yaw_torque) * r.max() / (load * r.min() ** 2) <= friction_margin * mu
    )
    return bool(feasible and friction_ok)


def test_the_legs_statics_agree_with_a_linear_program(world):
    ph = SwarmPhysics(world)
    p = ph.swarm.actuation
    rng = np.random.default_rng(7)
    hover_w2 = ph.swarm.hover_rotor_speeds_rad_s.reshape(-1, 4)[0] ** 2
    n_cases, agree, held = 300, 0, 0
    for _ in range(n_cases):
        yaw = rng.uniform(-np.pi, np.pi)
        rows = np.zeros((1, 12))
        rows[0, 5] = yaw
        w2 = hover_w2 * rng.uniform(0.0, 1.0, 4) * rng.choice([0.3, 0.8, 1.0])
        force = np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, [2.0, 2.0, 0.5])]) * rng.choice([0, 1])
        holds = np.zeros(1, dtype=bool)
        legs_hold(rows, w2, force, np.zeros(1, dtype=np.int64), p.thrust_coefficient[:1], p.yaw_moment_per_w2[:1],
                  p.rotor_positions_m[:1], p.com_m[:1], ph._mass_kg[:1], ph._tip_m[:1], ph._leg_pinv[:1],
                  ph._leg_null[:1], ph._leg_r_min[:1], ph._leg_r_max[:1], GRAVITY_M_S2, ph._friction, 0.1, 0.5,
                  0.05, holds)  # fmt: skip
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])  # world to body
        wrench_b = np.concatenate([rot @ force[:3], rot @ force[3:]])
        thrust = p.thrust_coefficient[0] * w2
        yaw_torque = p.yaw_moment_per_w2[0] @ w2 + wrench_b[2]
        ref = _lp_holds(wrench_b, thrust, yaw_torque, p.rotor_positions_m[0], p.com_m[0], ph._mass_kg[0],
                        ph._tip_m[0], ph._friction, 0.1, 0.5)  # fmt: skip
        agree += bool(holds[0]) == ref
        held += ref
    assert agree == n_cases
    assert 0.2 * n_cases < held < 0.8 * n_cases  # the cases cover both sides of the boundary
    tilted = np.zeros((1, 12))
    tilted[0, 3] = 0.1
    holds = np.ones(1, dtype=bool)
    legs_hold(tilted, np.zeros(4), np.zeros(6), np.zeros(1, dtype=np.int64), p.thrust_coefficient[:1],
              p.yaw_moment_per_w2[:1], p.rotor_positions_m[:1], p.com_m[:1], ph._mass_kg[:1], ph._tip_m[:1],
              ph._leg_pinv[:1], ph._leg_null[:1], ph._leg_r_min[:1], ph._leg_r_max[:1], GRAVITY_M_S2, ph._friction,
              0.1, 0.5, 0.05, holds)  # fmt: skip
    assert not holds[0]  # tilted: its legs are not its support


def test_armed_sleep_takes_off_like_the_bridge_without_it(world):
    """The rotors spin up on the pads (a ramp to 1.1x hover over 0.3 s, one drone yawing): with armed sleep the
    drones stay asleep while their legs hold and wake at the equilibrium of the load left on them; the flight
    is the one without armed sleep to within a few millimetres: the woken drone starts at rest at the
    equilibrium, where the awake one was still rising as its legs unloaded (a few mm/s, carried through the
    open-loop climb)."""
    runs = {}
    for armed in (True, False):
        ph = SwarmPhysics(world, armed_sleep=armed)
        ph.reset(seed=3)
        hover = ph.swarm.hover_rotor_speeds_rad_s.reshape(-1, 4)
        yaw = np.array([1.0, -1.0, 1.0, -1.0])
        states, asleep = [], []
        for k in range(150):
            ramp = min(1.0, (k + 1) / 30.0)
            cmd = 1.1 * hover * ramp
            cmd[1] *= 1.0 + 0.02 * yaw
            _advance(ph, 1, cmd)
            states.append(ph.states())
            asleep.append(ph.asleep.copy())
        runs[armed] = (np.array(states), np.array(asleep))
    (s_on, a_on), (s_off, a_off) = runs[True], runs[False]
    assert (
        a_on[:10].all() and not a_off[:10].any()
    )  # asleep through the first 0.1 s of the spin-up only with it
    assert a_on.sum() >= 4 * 15 and not a_on[-1].any()  # then all woke and flew
    assert s_on[-1, :, 2].min() > 0.5
    # Measured: 5.5 mm (after the 1.4 m climb) and 7.0 mm/s (5.1 mm and 7.0 mm/s with a 0.1 leg-load margin).
    assert np.abs(s_on[:, :, :3] - s_off[:, :, :3]).max() < 1e-2  # m
    assert np.abs(s_on[:, :, 6:9] - s_off[:, :, 6:9]).max() < 1e-2  # m/s
