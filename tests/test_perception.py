"""The env's perception: each drone flies on what its IMU, barometer, magnetometer and camera tell it.

Seeded flights on the fast physics path with the controller on the estimate (the default): a climb, then a
square at 1.5 m/s with turns (velocity mode), 3 drones.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm.env.delivery import DeliveryEnv
from swarm.scenario import Scenario


def _fly(seconds: float, *, seed: int = 3, **sensors):
    sc = Scenario.default()
    sc = dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, **sensors), requests=sc.requests[:1])
    env = DeliveryEnv(sc, action_mode="velocity", physics="fast", max_duration_s=seconds + 1.0)
    env.reset(seed=seed)
    errs = []
    while env.agents and env.time_s < seconds - 1e-9:
        t = env.time_s
        leg = int(t // 4.0) % 4
        v = [(1.5, 0.0), (0.0, 1.5), (-1.5, 0.0), (0.0, -1.5)][leg] if t > 2.0 else (0.0, 0.0)
        a = np.array([v[0], v[1], 1.0 if t < 2.0 else 0.0, 0.3 if t > 2.0 else 0.0], dtype=np.float32)
        env.step({ag: a for ag in env.agents})
        truth = env.true_states().array
        errs.append(np.linalg.norm(env.perception.ins.position_m[:, :2] - truth[:, :2], axis=1))
    return env, np.array(errs)


@pytest.fixture(scope="module")
def nominal():
    return _fly(16.0)


def test_the_fleet_flies_on_a_consistent_estimate(nominal):
    env, errs = nominal
    assert all(r == "" for r in env.status.reason), env.status.reason  # airborne, no crash
    s = env.perception.errors.summary()
    nees = float(np.mean(s["nees_mean"]))
    assert 0.5 <= nees <= 2.0, s["nees_mean"]
    assert np.max(s["position_rmse_m"]) < 1.0 and np.max(s["attitude_rmse_deg"]) < 1.0


def test_imu_noise_drives_velocity_and_attitude_errors(nominal):
    env, _ = nominal
    noisy, _ = _fly(16.0, imu_noise_scale=30.0)
    a, b = env.perception.errors.summary(), noisy.perception.errors.summary()
    assert np.mean(b["velocity_rmse_m_s"]) > 1.5 * np.mean(a["velocity_rmse_m_s"])
    assert np.mean(b["attitude_rmse_deg"]) > 1.5 * np.mean(a["attitude_rmse_deg"])


def test_without_landmarks_the_position_drifts_while_the_drones_stay_up(nominal):
    _, with_lm = nominal
    env, errs = _fly(16.0, landmarks=False)
    assert all(r == "" for r in env.status.reason), env.status.reason
    assert (env.true_states().z > 1.0).all()  # still flying on IMU, barometer and magnetometer
    early, late = errs[20:40].mean(), errs[-20:].mean()
    assert late > 2.0 * early  # the horizontal error grows with time
    assert late > 2.0 * with_lm[-20:].mean()


def test_observations_carry_the_estimate_not_the_truth(nominal):
    env, _ = nominal
    lay = env.layout.OWN
    obs = env._observations(env.true_states())["drone_0"]
    est = env.perception.nav_pose[0]
    truth = env.true_states().array[0]
    np.testing.assert_allclose(obs[[lay.index("x_est_m"), lay.index("y_est_m")]], est[:2], atol=1e-4)
    assert abs(obs[lay.index("x_est_m")] - truth[0]) > 1e-6
    assert obs[lay.index("altitude_m")] == pytest.approx(env.perception.ins.position_m[0, 2], abs=1e-4)


def test_the_compiled_nav_view_equals_the_estimate_read_out_piece_by_piece():
    """Drones on the pads and in the air: the view the observations are built from is the INS's pose, sigmas,
    attitude and the landed belief, exactly."""
    from swarm.agents.estimation import ins as nav

    env = DeliveryEnv(None, num_drones=6, action_mode="velocity", physics="fast")
    env.reset(seed=2)
    up = {a: np.array([0.5, 0.0, 1.0, 0.2], dtype=np.float32) for a in env.agents[:4]}
    for _ in range(15):
        env.step(up)
    per, states = env.perception, env.true_states().array
    view = per.nav_view(states)
    rpy = nav.euler_rpy(per.ins)
    np.testing.assert_array_equal(view.pose, per.nav_pose)
    np.testing.assert_array_equal(view.pose_std, per.pose_std_all())
    np.testing.assert_array_equal(view.roll_pitch, rpy[:, :2])
    np.testing.assert_array_equal(view.altitude_m, per.ins.position_m[:, 2])
    np.testing.assert_array_equal(view.velocity_m_s, per.ins.velocity_m_s)
    np.testing.assert_array_equal(view.landed, per.landed_estimate(states))
    assert view.landed[4:].all() and not view.landed[:4].any()  # two parked, four flying


def test_the_fused_perception_step_flies_the_same_flight_as_its_calls_one_by_one():
    """The aids, the camera's scan and clutter, the INS's two camera passes and the log's sums in their few
    fused compiled calls (the default) against the same compiled calls made one by one (``fused = False``):
    the same flight bit for bit (estimates, maps, true states, observations), the log's sums to rounding."""
    envs = []
    for fused in (True, False):
        env = DeliveryEnv(None, num_drones=8, action_mode="velocity", physics="fast")
        env.reset(seed=4)
        env.perception.fused = fused
        envs.append(env)
    rng = np.random.default_rng(0)
    for k in range(45):  # six fly about (climb, then random velocities and turns), two stay on their pads
        acts = {a: np.array([*rng.uniform(-1.0, 1.0, 2), 1.0 if k < 10 else rng.uniform(-0.3, 0.3),
                             rng.uniform(-0.5, 0.5)], dtype=np.float32) for a in envs[0].agents[:6]}  # fmt: skip
        outs = [env.step(acts) for env in envs]
        for a in outs[0][0]:
            np.testing.assert_array_equal(outs[0][0][a], outs[1][0][a])
    fused, ref = (env.perception for env in envs)
    for f in ("position_m", "velocity_m_s", "quat_wxyz", "accel_bias_m_s2", "gyro_bias_rad_s", "baro_bias_m",
              "mag_offset_rad", "cov"):  # fmt: skip
        np.testing.assert_array_equal(getattr(fused.ins, f), getattr(ref.ins, f), err_msg=f)
    np.testing.assert_array_equal(fused.slams.mu, ref.slams.mu)
    np.testing.assert_array_equal(fused.slams.P, ref.slams.P)
    np.testing.assert_array_equal(envs[0].true_states().array, envs[1].true_states().array)
    for f in ("sq_pos", "sq_vel", "sq_att", "nees_sum", "count"):
        np.testing.assert_allclose(getattr(fused.errors, f), getattr(ref.errors, f), rtol=1e-12, err_msg=f)
    # the flight exercised what the fused calls do: maps built, drones at rest and flying, camera fixes
    assert (fused.slams.count > 0).sum() >= 3
    assert fused.landed_estimate(envs[0].true_states().array)[6:].all()
    assert (envs[0].true_states().array[:6, 2] > 1.0).all()
    assert np.linalg.norm(fused.ins.position_m[:6] - envs[0].true_states().array[:6, :3], axis=1).max() < 0.5
