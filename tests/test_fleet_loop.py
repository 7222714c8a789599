"""The fast path's fused control loop (swarm.env.fleet_loop) equals the env's per-period Python loop, and the
fast physics' broad phase equals checking every box.

On both worlds (the fast path's one compiled call per step; the Drake path's compiled controller and sensor
calls around each period's advance). The parity flights: four drones of both airframe presets (so both gain presets, packed per drone), seeded
gusts, one drone starting on a roof (box contact), one left on the ground (disarmed, then re-armed), one
losing a rotor mid-flight, the rest climbing, cruising and landing (ground contact, disarm); with the
controller on the INS estimate at 100 Hz, and on the truth at 50 Hz (two wind periods per controller period)
with a 40 Hz IMU (periods that hold the last sample). Tolerance 1e-9 (absolute, on states of order 1-1000): the
two paths do the same floating-point operations, so they agree to rounding.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from swarm.env.delivery import DeliveryEnv
from swarm.jit import max_threads
from swarm.scenario import Drone, Scenario
from swarm.world.airframe import Airframe
from swarm.world.fleet_physics import FleetPhysics
from swarm.world.plant import BoxObstacle, WindParams, gust_noise

SMALL = Path(__file__).parent / "scenarios" / "small.toml"
TOL = 1e-9


def _scenario(control_hz: float, imu_hz: float) -> Scenario:
    sc = Scenario.load(SMALL)
    sc = dataclasses.replace(sc, rates=dataclasses.replace(sc.rates, control_hz=control_hz, imu_hz=imu_hz))
    drones = (
        Drone(name="a", airframe="seed", start_m=(5.0, 3.0, 0.0)),
        Drone(name="b", airframe="quad_sim", start_m=(3.0, 5.0, 0.0)),
        Drone(name="c", airframe="seed", start_m=(10.0, 4.0, 0.0), rotor_failure_s=1.2),
        Drone(name="d", airframe="quad_sim", start_m=(20.0, 20.0, 10.2), yaw_deg=30.0),
    )
    return dataclasses.replace(sc, drones=drones, max_duration_s=10.0)


def _actions(k: int) -> dict[str, np.ndarray]:
    f = np.float32
    climb = 1.0 if k < 10 else (0.0 if k < 18 else -1.0)
    return {
        "drone_0": np.array([0.6 if 10 <= k < 18 else 0.0, 0.0, climb, 0.3], f),
        "drone_1": np.zeros(4, f) if k < 8 else np.array([0.0, 0.4, 0.8 if k < 20 else -1.0, 0.0], f),
        "drone_2": np.array([0.3, 0.3, 1.0, 0.0], f),
        "drone_3": np.zeros(4, f) if k < 12 else np.array([0.5, 0.0, 0.5, -0.2], f),
    }


def _snapshot(env: DeliveryEnv) -> np.ndarray:
    per, ins = env.perception, env.perception.ins
    rows = [env.true_states().array, env.rotor_speeds(), ins.position_m, ins.velocity_m_s, ins.quat_wxyz,
            per.imu.accel_bias, per.imu.gyro_bias, per.accel, per.gyro, per._q_prev, env.control.last_velocity,
            env.status.soc[:, None]]  # fmt: skip
    rows += [np.asarray(getattr(cs, f.name), float).reshape(len(idx), -1)
             for name, idx in env.world.groups.items() for cs in [env.control.cstate[name]] for f in dataclasses.fields(cs)]  # fmt: skip
    return np.concatenate([np.asarray(r, float).ravel() for r in rows] + [[env.time_s]])


def _flight(fused: bool, feedback: str, rates: tuple[float, float], steps: int = 34, physics: str = "fast",
            threads: int = 1):  # fmt: skip
    env = DeliveryEnv(
        _scenario(*rates),
        action_mode="velocity",
        physics=physics,
        controller_feedback=feedback,
        threads=threads,
    )
    env.control.fused = fused
    env.reset(seed=5)
    snaps, disarmed, rewards = [], [], []
    for k in range(steps):
        _, rew, *_ = env.step({a: v for a, v in _actions(k).items() if a in env.agents})
        snaps.append(_snapshot(env))
        disarmed.append(env.perception.landed_estimate(env.true_states().array).copy())
        rewards.append([rew.get(a, np.nan) for a in env.possible_agents])
    used = bool(env.control._kernel)
    return np.array(snaps), np.array(disarmed), np.array(rewards), env, used


# (controller feedback, (control_hz, imu_hz)): 100 Hz control on one wind period each with an IMU sample
# every period; 50 Hz control on two wind periods each with a 40 Hz IMU (some periods hold the last sample)
@pytest.mark.parametrize("feedback, rates", [("estimate", (100.0, 100.0)), ("truth", (50.0, 40.0))])
def test_fused_loop_equals_the_python_loop(feedback, rates):
    fused, landed_f, rew_f, env_f, used_f = _flight(True, feedback, rates)
    loop, landed_l, rew_l, env_l, used_l = _flight(False, feedback, rates)
    assert used_f and not used_l  # the two paths really are the two paths
    np.testing.assert_allclose(fused, loop, rtol=0.0, atol=TOL)
    np.testing.assert_array_equal(landed_f, landed_l)
    np.testing.assert_allclose(rew_f, rew_l, rtol=0.0, atol=TOL)
    assert [env_f.status.reason[i] for i in range(4)] == [env_l.status.reason[i] for i in range(4)]
    # the flight covers what the test promises: contact on a roof, a rotor failure, a disarm and a landing
    z = env_f.true_states().z
    assert z[3] > 9.9 or env_f.true_states().x[3] > 20.0  # drone d started on the tower's roof
    assert env_f.status.rotor_failed[2] and not env_f.status.rotor_failed[:2].any()
    assert landed_f[:8, 1].all() and not landed_f[12:18, 1].any()  # b rests (disarmed), then flies
    assert z[0] < 0.2 and env_f.true_states().speed[0] < 0.05  # a is back on the ground (truth: with truth
    # feedback and the 40 Hz IMU its own estimate may not know it)
    if rates[1] < rates[0]:  # the slower IMU: some periods hold the last sample
        slots = env_f.perception.begin_periods([env_f.time_s + 0.02 * k for k in (1, 2, 3, 4, 5)], 0.0).slot
        assert (slots < 0).any() and (slots >= 0).any()


@pytest.mark.skipif(max_threads() < 2, reason="numba has one thread here (NUMBA_NUM_THREADS)")
def test_the_fused_loop_gives_the_same_flight_on_any_number_of_threads():
    """The compiled loop shares its drones among numba's threads (a prange over drones, each writing its own
    rows), and so do the fused perception's filter updates (blocks of drones): two threads fly the parity
    flight (a roof, a rotor failure, a disarm, a landing; the controllers on the estimate) bit for bit as one,
    and the caller's thread count is restored after every step."""
    import numba

    before = numba.get_num_threads()
    one, landed_1, rew_1, _, used_1 = _flight(True, "estimate", (100.0, 100.0), threads=1)
    two, landed_2, rew_2, env_2, used_2 = _flight(True, "estimate", (100.0, 100.0), threads=2)
    assert used_1 and used_2 and env_2.control.threads == 2 and env_2.perception.chunks == 2
    np.testing.assert_array_equal(one, two)
    np.testing.assert_array_equal(landed_1, landed_2)
    np.testing.assert_array_equal(rew_1, rew_2)
    assert numba.get_num_threads() == before


@pytest.mark.parametrize("feedback, rates", [("estimate", (100.0, 100.0)), ("truth", (50.0, 40.0))])
def test_fused_calls_on_the_drake_world_equal_the_python_loop(feedback, rates):
    """On the Drake path the compiled controller and sensor calls around each period's advance are the
    per-period Python loop: the same flight (gusts, a roof, a rotor failure, a disarm) to rounding."""
    fused, landed_f, rew_f, env_f, used_f = _flight(True, feedback, rates, steps=24, physics="drake")
    loop, landed_l, rew_l, env_l, used_l = _flight(False, feedback, rates, steps=24, physics="drake")
    assert used_f and not used_l and env_f.control._kernel.external
    np.testing.assert_allclose(fused, loop, rtol=0.0, atol=TOL)
    np.testing.assert_array_equal(landed_f, landed_l)
    np.testing.assert_allclose(rew_f, rew_l, rtol=0.0, atol=TOL)
    assert env_f.status.rotor_failed[2] and landed_f[:8, 1].all() and not landed_f[12:18, 1].any()


def test_gust_samples_are_the_per_period_gust_noise_across_a_block():
    af = Airframe.preset("seed")
    fp = FleetPhysics([af] * 2, [(0, 0, 1, 0), (3, 0, 1, 0)], wind=WindParams(gust_std_m_s=(0.3, 0.3, 0.1)))
    fp.reset(9)
    first = fp.gust_samples(1000)
    second = fp.gust_samples(100)  # crosses the block boundary at sample 1024
    expected = np.stack([gust_noise(9, k, 2) for k in range(1, 1101)])
    np.testing.assert_array_equal(np.concatenate([first, second]), expected)


def _wall_flight(reach_m: float | None) -> np.ndarray:
    """A drone tilted at full thrust into a yawed building's wall, another on a roof, a third in the open."""
    af = Airframe.preset("seed")
    boxes = [BoxObstacle((0.0, 0.0, 2.0), (4.0, 4.0, 4.0)), BoxObstacle((8.0, 0.0, 1.5), (3.0, 2.0, 3.0), 0.4),
             BoxObstacle((30.0, 30.0, 5.0), (4.0, 4.0, 10.0))]  # fmt: skip
    poses = [(4.5, 0.2, 1.0, 0.0), (0.0, 0.0, 4.3, 0.3), (-10.0, -10.0, 0.2, 0.0)]
    fp = FleetPhysics([af] * 3, poses, buildings=boxes)
    fp.reset(0)
    if reach_m is not None:  # the broad phase's bound: huge (every box a candidate) or nil (always outrun)
        fp.reach_m = np.full(3, reach_m)
        fp.accel_max_m_s2 = np.zeros(3) if reach_m == 0.0 else np.full(3, 1e9)
    fp.set_drone_state(0, (4.5, 0.2, 1.0), (0.0, 0.5, 0.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    w_max = af.propulsion.max_rotor_speed_rad_s
    cmd = np.array([[w_max] * 4, [0.0] * 4, [0.0] * 4])
    out = []
    for k in range(1, 6):
        fp.advance(0.2 * k, cmd)  # long calls: the drone outruns a nil bound within one call
        out.append(fp.states())
    return np.array(out)


def test_broad_phase_equals_checking_every_box():
    every, nil, default = _wall_flight(1e9), _wall_flight(0.0), _wall_flight(None)
    assert every[-1, 0, 0] < 6.6  # the wall of the yawed box stopped drone 0 (free flight: beyond 8 m)
    assert every[-1, 1, 2] > 4.0  # drone 1 rests on the roof
    np.testing.assert_array_equal(default, every)
    np.testing.assert_array_equal(nil, every)
